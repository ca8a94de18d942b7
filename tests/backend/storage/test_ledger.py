import datetime as dt

import pytest
from sqlalchemy import select

from backend.storage import ledger
from backend.storage.db import transaction
from backend.storage.ledger import Claim, FrameRef, claim_frames, compact, unclaim
from backend.storage.models import FrameLedgerRange
from backend.storage.vehicles_store import vehicle_pk

T0 = dt.datetime(2026, 11, 2, 6, 0, tzinfo=dt.UTC)


def ref(seq: int, content: bytes = b"a", boot: str = "boot-1") -> FrameRef:
    return FrameRef(boot, seq, 1_700_000_000_000_000_000 + seq * 10**9, content.ljust(16, b"\0"))


def test_first_copy_wins_across_sessions(factory) -> None:
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168001", "mbv1", T0)
        assert claim_frames(session, pk, [ref(0), ref(1), ref(2)], T0) == [Claim.ACCEPTED] * 3
    # A "restart": a new session sees the same frames again, one with other content.
    with transaction(factory) as session:
        assert vehicle_pk(session, "chiltern", "168001", "mbv1", T0) == pk
        outcome = claim_frames(session, pk, [ref(1), ref(2, b"different"), ref(3)], T0)
    assert outcome == [Claim.DUPLICATE, Claim.CONFLICT, Claim.ACCEPTED]


def test_repeats_inside_one_batch(factory) -> None:
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168002", "mbv1", T0)
        outcome = claim_frames(session, pk, [ref(5), ref(5), ref(5, b"other"), ref(6)], T0)
    assert outcome == [Claim.ACCEPTED, Claim.DUPLICATE, Claim.CONFLICT, Claim.ACCEPTED]


def test_new_boot_starts_a_new_sequence(factory) -> None:
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168003", "mbv1", T0)
        claim_frames(session, pk, [ref(0)], T0)
        assert claim_frames(session, pk, [ref(0, boot="boot-2")], T0) == [Claim.ACCEPTED]


def test_vehicles_are_separate(factory) -> None:
    with transaction(factory) as session:
        a = vehicle_pk(session, "chiltern", "A", "mbv1", T0)
        b = vehicle_pk(session, "chiltern", "B", "mbv1", T0)
        assert claim_frames(session, a, [ref(0)], T0) == [Claim.ACCEPTED]
        assert claim_frames(session, b, [ref(0)], T0) == [Claim.ACCEPTED]


def test_compaction_keeps_duplicates_detectable(factory) -> None:
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168004", "mbv1", T0)
        claim_frames(session, pk, [ref(s) for s in (0, 1, 2, 3, 7, 8)], T0)
    with transaction(factory) as session:
        assert compact(session, T0 + dt.timedelta(days=40)) == 6
    with transaction(factory) as session:
        outcome = claim_frames(session, pk, [ref(2), ref(8, b"x"), ref(5), ref(9)], T0 + dt.timedelta(days=41))
    # Old frames are still duplicates (content no longer comparable); the gap frames are new.
    assert outcome == [Claim.DUPLICATE, Claim.DUPLICATE, Claim.ACCEPTED, Claim.ACCEPTED]


def test_chunked_compaction_merges_ranges(factory) -> None:
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168005", "mbv1", T0)
        claim_frames(session, pk, [ref(s) for s in range(7)], T0)
    folded = []
    while True:
        with transaction(factory) as session:
            folded.append(compact(session, T0 + dt.timedelta(days=40), limit=2))
        if folded[-1] == 0:
            break
    assert folded == [2, 2, 2, 1, 0]
    with factory() as session:
        rows = session.execute(select(FrameLedgerRange.boot_id, FrameLedgerRange.seq_first, FrameLedgerRange.seq_last)).all()
    assert [tuple(r) for r in rows] == [("boot-1", 0, 6)]  # one row per run, not one per chunk
    with transaction(factory) as session:
        assert claim_frames(session, pk, [ref(6), ref(7)], T0 + dt.timedelta(days=41)) == [Claim.DUPLICATE, Claim.ACCEPTED]


def test_unclaimed_frames_are_new_again(factory) -> None:
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168006", "mbv1", T0)
        claim_frames(session, pk, [ref(0), ref(1), ref(2)], T0)
        unclaim(session, pk, [ref(0), ref(2)], [])
    with transaction(factory) as session:
        assert claim_frames(session, pk, [ref(0), ref(1), ref(2)], T0) == [Claim.ACCEPTED, Claim.DUPLICATE, Claim.ACCEPTED]


def test_entries_are_deleted_by_primary_key_probes(factory) -> None:
    with factory() as session:
        if session.bind.dialect.name != "sqlite":
            pytest.skip("a query plan of SQLite's; PostgreSQL scans a table this small whatever the statement")
        sql = str(ledger._statements(session)[1].forget.compile(dialect=session.bind.dialect))
        plan = " ".join(str(row[-1]) for row in session.connection().exec_driver_sql(f"EXPLAIN QUERY PLAN {sql}", (1, "boot-1", 0)))
    assert "SEARCH frame_ledger USING" in plan and "SCAN" not in plan, plan
