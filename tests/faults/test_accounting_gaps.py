"""A rejected frame that carries its vehicle's boot and seq is accounted once: rejected, not also missing.

A frame rejected for its content (NaN samples, say) after its identity was checked gets a ledger
entry marked rejected (``sink.REJECTED_DIGEST``) and counts in its boot's ``frames_seen``, so the
seq gap it would leave is not counted in ``frames_missing``: published = stored + rejected +
missing (+ duplicates and conflicts of resends).
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest
from sqlalchemy import select

from backend.codec import Frame, Rejection, decode_frame, encode_frame, frame_key
from backend.storage.ledger import REJECTED_DIGEST
from backend.storage.models import FrameLedgerEntry, Vehicle
from estimator.vehicles import VEHICLE_CLASSES

from ..backend.ingest.conftest import sink_on
from ..backend.ingest.test_live_ingest import frame


def _nan_frame(seq: int) -> Rejection:
    wire = msgpack.unpackb(encode_frame(frame(seq)), raw=False)
    samples = np.frombuffer(wire["data"], dtype="<f4").copy()
    samples[0] = np.nan  # the encoder refuses this; a faulty unit may still send it
    payload = msgpack.packb({**wire, "data": samples.tobytes()}, use_bin_type=True)
    rejection = decode_frame(payload, key=frame_key("chiltern", "168001"), vehicle_classes=VEHICLE_CLASSES, now_ns=time.time_ns())
    assert isinstance(rejection, Rejection) and rejection.seq == seq
    return rejection


def test_a_rejected_frame_with_a_seq_is_not_also_counted_missing(database_url: str) -> None:
    rejection = _nan_frame(2)
    good: list[Frame] = [frame(s) for s in (0, 1, 3, 4)]
    for sink, sessions in sink_on(database_url):
        sink.process(good, [rejection])
        with sessions() as session:
            vehicle = session.scalars(select(Vehicle)).one()
        published = 5
        assert (vehicle.frames_accepted, vehicle.frames_rejected) == (4, 1)
        assert vehicle.frames_accepted + vehicle.frames_rejected + vehicle.frames_missing == published
        assert vehicle.frames_missing == 0


def test_resends_of_a_rejected_seq_count_once_each(database_url: str) -> None:
    """The rejected copy again is rejected again; a valid copy after it is stored; each put counts once."""
    for sink, sessions in sink_on(database_url):
        sink.process([frame(0), frame(1)], [_nan_frame(3)])  # seq 2 is lost; seq 3 rejected (in a later batch: a late rejection)
        sink.process([frame(4)], [_nan_frame(3)])
        three = frame(3)
        sink.process([three])  # a clean copy of seq 3, after its rejected one
        with sessions() as session:
            vehicle = session.scalars(select(Vehicle)).one()
        puts = 6  # seq 2 was never put
        assert (vehicle.frames_accepted, vehicle.frames_rejected, vehicle.frames_conflict) == (4, 2, 0)
        assert vehicle.frames_accepted + vehicle.frames_rejected == puts
        assert vehicle.frames_missing == 1  # seq 2, and only it
        with sessions() as session:
            ledger = session.execute(select(FrameLedgerEntry.seq, FrameLedgerEntry.digest).order_by(FrameLedgerEntry.seq)).all()
        assert [seq for seq, _ in ledger] == [0, 1, 3, 4] and REJECTED_DIGEST not in {d for _, d in ledger}
        sink.process([three])  # the valid copy again: now a plain duplicate
        with sessions() as session:
            vehicle = session.scalars(select(Vehicle)).one()
        assert (vehicle.frames_accepted, vehicle.frames_duplicate, vehicle.frames_conflict, vehicle.frames_missing) == (4, 1, 0, 1)
