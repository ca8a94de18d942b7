"""A ``boot_id`` of 128 characters (the wire format's longest) is stored wherever boots are kept (migration 0005)."""

from __future__ import annotations

import dataclasses
import datetime as dt
import time

import msgpack
import pytest
from sqlalchemy import exc as sa_exc
from sqlalchemy import inspect, select, text

from backend.codec import Frame, Rejection, decode_frame, encode_frame, frame_key
from backend.storage import migrate
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.ledger import FrameRef, claim_frames, compact
from backend.storage.models import FrameLedgerEntry, FrameLedgerRange, Vehicle, VehicleBoot
from backend.storage.vehicles_store import vehicle_pk
from estimator.vehicles import VEHICLE_CLASSES

from ..ingest.conftest import sink_on
from ..ingest.test_live_ingest import frame

LONGEST = "b" * 127 + "z"  # 128 printable characters
BOOT_TABLES = ("vehicle_boots", "frame_ledger", "frame_ledger_ranges")
T0 = dt.datetime(2026, 11, 2, 6, 0, tzinfo=dt.UTC)


def _over_the_wire(f: Frame) -> Frame:
    decoded = decode_frame(encode_frame(f), key=frame_key(f.fleet, f.vehicle_id), vehicle_classes=VEHICLE_CLASSES,
                           now_ns=time.time_ns())
    assert isinstance(decoded, Frame), decoded
    return decoded


def _boot_id_lengths(url: str) -> dict[str, int | None]:
    engine = make_engine(url)
    try:
        inspector = inspect(engine)
        return {t: next(c["type"].length for c in inspector.get_columns(t) if c["name"] == "boot_id") for t in BOOT_TABLES}
    finally:
        engine.dispose()


def test_the_codec_takes_128_characters_and_no_more() -> None:
    assert _over_the_wire(dataclasses.replace(frame(0), boot_id=LONGEST)).boot_id == LONGEST
    wire = msgpack.unpackb(encode_frame(frame(0)), raw=False)
    too_long = msgpack.packb({**wire, "boot_id": LONGEST + "b"}, use_bin_type=True)  # the encoder would refuse it
    rejection = decode_frame(too_long, key=frame_key("chiltern", "168001"), vehicle_classes=VEHICLE_CLASSES, now_ns=time.time_ns())
    assert isinstance(rejection, Rejection) and rejection.reason == "bad_id", rejection


def test_a_128_character_boot_id_is_stored_through_the_ingest_sink(database_url: str) -> None:
    frames = [_over_the_wire(dataclasses.replace(frame(seq), boot_id=LONGEST)) for seq in range(3)]
    for sink, sessions in sink_on(database_url):
        result = sink.process(frames)
        assert (result.accepted, result.duplicate, result.conflict, sum(result.rejected.values()), result.failed) == (3, 0, 0, 0, {})
        assert sink.process(frames[:1]).duplicate == 1  # found again by its full boot_id
        with sessions() as session:
            vehicle = session.scalars(select(Vehicle)).one()
            ledger = session.execute(select(FrameLedgerEntry.boot_id, FrameLedgerEntry.seq).order_by(FrameLedgerEntry.seq)).all()
            boots = session.execute(select(VehicleBoot.boot_id, VehicleBoot.max_seq, VehicleBoot.frames_seen)).all()
        assert (vehicle.frames_accepted, vehicle.frames_duplicate, vehicle.frames_missing) == (3, 1, 0)
        assert [tuple(r) for r in ledger] == [(LONGEST, 0), (LONGEST, 1), (LONGEST, 2)]
        assert [tuple(r) for r in boots] == [(LONGEST, 2, 3)]
        with transaction(sessions) as session:  # the compacted ledger keeps the boot too
            assert compact(session, dt.datetime.now(dt.UTC) + dt.timedelta(days=1)) == 3
        with sessions() as session:
            ranges = session.execute(select(FrameLedgerRange.boot_id, FrameLedgerRange.seq_first, FrameLedgerRange.seq_last)).all()
        assert [tuple(r) for r in ranges] == [(LONGEST, 0, 2)]
        assert sink.process(frames[1:2]).duplicate == 1  # and a resend is still recognised from the range


def test_migration_0005_widens_every_boot_id_and_downgrades_only_when_they_fit(database_url: str) -> None:
    migrate.upgrade(database_url, "0004")
    assert _boot_id_lengths(database_url) == dict.fromkeys(BOOT_TABLES, 64)
    engine = make_engine(database_url)
    sessions = session_factory(engine)
    old = "a" * 64
    try:
        with transaction(sessions) as session:
            pk = vehicle_pk(session, "chiltern", "168001", "mbv1", T0)
            claim_frames(session, pk, [FrameRef(old, 0, 0, bytes(16))], T0)
        if engine.dialect.name == "postgresql":  # the fault this migration mends (SQLite never enforced the length)
            with pytest.raises(sa_exc.DataError), transaction(sessions) as session:
                claim_frames(session, pk, [FrameRef(LONGEST, 0, 0, bytes(16))], T0)
        engine.dispose()

        migrate.upgrade(database_url)
        assert _boot_id_lengths(database_url) == dict.fromkeys(BOOT_TABLES, 128)
        with transaction(sessions) as session:
            claim_frames(session, pk, [FrameRef(LONGEST, 0, 0, bytes(16))], T0)
            session.execute(text("INSERT INTO vehicle_boots (vehicle_pk, boot_id, first_seen_at, max_seq, frames_seen) "
                                 "VALUES (:pk, :boot, :at, 0, 1)"), {"pk": pk, "boot": LONGEST, "at": T0})
        with sessions() as session:
            assert sorted(session.scalars(select(FrameLedgerEntry.boot_id))) == [old, LONGEST]  # the old row survived the copy
        engine.dispose()

        with pytest.raises(RuntimeError, match="longer than 64 characters"):
            migrate.downgrade(database_url, "0004")
        assert _boot_id_lengths(database_url) == dict.fromkeys(BOOT_TABLES, 128)
        with engine.begin() as connection:
            for table in ("vehicle_boots", "frame_ledger"):
                connection.execute(text(f"DELETE FROM {table} WHERE boot_id = :boot"), {"boot": LONGEST})
        engine.dispose()
        migrate.downgrade(database_url, "0004")
        assert _boot_id_lengths(database_url) == dict.fromkeys(BOOT_TABLES, 64)
        with sessions() as session:
            assert list(session.scalars(select(FrameLedgerEntry.boot_id))) == [old]
        engine.dispose()
        migrate.upgrade(database_url)
        assert _boot_id_lengths(database_url) == dict.fromkeys(BOOT_TABLES, 128)
    finally:
        engine.dispose()
