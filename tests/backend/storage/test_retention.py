"""Retention: exactly the old raw estimates go, old ledger entries fold into ranges, nothing else moves."""

import datetime as dt

import pytest
from sqlalchemy import func, select, text

from backend.storage import migrate, partitions
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.ledger import Claim, FrameRef, claim_frames
from backend.storage.models import Estimate, FrameLedgerEntry, FrameLedgerRange, Line, Pass, Segment, SegmentDayRollup
from backend.storage.retention import prune
from backend.storage.vehicles_store import vehicle_pk

from ..cli.runner import run_adhesion

NOW = dt.datetime(2026, 12, 1, 12, 0, tzinfo=dt.UTC)
DAYS = 35
CUTOFF = NOW - dt.timedelta(days=DAYS)


def _estimate(pk: int, when: dt.datetime, pass_id: int | None = None, segment_id: str | None = None) -> Estimate:
    return Estimate(time=when, vehicle_pk=pk, segment_id=segment_id, pass_id=pass_id, speed_mps=30.0, mu=0.2, confidence=0.5,
                    band="medium", calibration_id="test")


def _old_pass(session, pk: int) -> int:
    session.add(Line(line_id="TST", name="test", from_m=0.0, to_m=1000.0, length_m=1000.0, geometry={}, vertex_chainage_m=[], imported_at=NOW,
                     content_hash="x"))
    session.add(Segment(segment_id="TST:0000000-0000200", line_id="TST", from_m=0.0, to_m=200.0, geometry={}))
    session.flush()
    old = CUTOFF - dt.timedelta(days=3)
    row = Pass(vehicle_pk=pk, segment_id="TST:0000000-0000200", direction="increasing", entered_at=old, left_at=old, local_day=old.date(),
               n_obs=1, mu_median=0.2, mu_min=0.2, confidence=0.5, speed_mps=30.0, calibration_id="test")
    session.add(row)
    session.add(SegmentDayRollup(segment_id="TST:0000000-0000200", local_day=old.date(), direction="increasing", n_obs=1, n_passes=1,
                                 n_vehicles=1, mu_min=0.2, mu_p10=0.2, mu_median=0.2, low_hours=0, mu_hist=b"", updated_at=old))
    session.flush()
    return row.id


def test_prune_deletes_exactly_the_old_estimates(factory) -> None:
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168001", "mbv1", NOW)
        pass_id = _old_pass(session, pk)
        old_times = [CUTOFF - dt.timedelta(seconds=1), CUTOFF - dt.timedelta(days=10), CUTOFF - dt.timedelta(days=300)]
        old_times += [CUTOFF - dt.timedelta(days=3, seconds=s) for s in range(4)]
        new_times = [CUTOFF, CUTOFF + dt.timedelta(seconds=1), NOW - dt.timedelta(hours=1)]
        session.add_all([_estimate(pk, t) for t in old_times[:3] + new_times])
        session.add_all([_estimate(pk, t, pass_id, "TST:0000000-0000200") for t in old_times[3:]])
    with factory() as session:
        dry = prune(factory, raw_retention_days=DAYS, now=NOW, dry_run=True)
        assert dry.estimates_deleted == len(old_times)
        assert session.scalar(select(func.count()).select_from(Estimate)) == len(old_times) + len(new_times)  # dry run kept all
    report = prune(factory, raw_retention_days=DAYS, now=NOW, chunk_rows=2)  # four chunks of two, one short
    assert report.estimates_deleted == len(old_times)
    with factory() as session:
        kept = sorted(t.replace(tzinfo=dt.UTC) if t.tzinfo is None else t for t in session.scalars(select(Estimate.time)))
        assert kept == sorted(new_times)
        # The pass those estimates referred to and its rollup are permanent statistics: untouched.
        assert session.scalar(select(func.count()).select_from(Pass)) == 1
        assert session.scalar(select(func.count()).select_from(SegmentDayRollup)) == 1
    assert prune(factory, raw_retention_days=DAYS, now=NOW).estimates_deleted == 0


def ref(seq: int, content: bytes = b"a", boot: str = "boot-1") -> FrameRef:
    return FrameRef(boot, seq, 1_700_000_000_000_000_000 + seq * 10**9, content.ljust(16, b"\0"))


def test_prune_compacts_the_ledger_and_duplicates_stay_detected(factory, database_url: str) -> None:
    old, recent = CUTOFF - dt.timedelta(days=1), NOW - dt.timedelta(hours=1)
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168002", "mbv1", NOW)
        claim_frames(session, pk, [ref(s) for s in range(0, 10)], old)
        claim_frames(session, pk, [ref(s) for s in (12, 13)], old)
        claim_frames(session, pk, [ref(s, boot="boot-2") for s in range(0, 5)], old)
        claim_frames(session, pk, [ref(s) for s in range(14, 17)], recent)
    assert prune(factory, raw_retention_days=DAYS, now=NOW, dry_run=True).ledger_entries_folded == 17
    report = prune(factory, raw_retention_days=DAYS, now=NOW, chunk_rows=3)  # runs cut by chunks are merged again
    assert report.ledger_entries_folded == 17
    with factory() as session:
        ranges = sorted(session.execute(select(FrameLedgerRange.boot_id, FrameLedgerRange.seq_first, FrameLedgerRange.seq_last)).all())
        assert ranges == [("boot-1", 0, 9), ("boot-1", 12, 13), ("boot-2", 0, 4)]
        entries = sorted(session.scalars(select(FrameLedgerEntry.seq)))
        assert entries == [14, 15, 16]
    # A restart: a fresh engine, the same frames again.
    engine = make_engine(database_url)
    try:
        with transaction(session_factory(engine)) as session:
            outcome = claim_frames(session, pk, [ref(0), ref(9, b"x"), ref(11), ref(13), ref(15, b"y"), ref(16), ref(3, boot="boot-2"), ref(17)], NOW)
    finally:
        engine.dispose()
    assert outcome == [Claim.DUPLICATE, Claim.DUPLICATE, Claim.ACCEPTED, Claim.DUPLICATE, Claim.CONFLICT, Claim.DUPLICATE,
                       Claim.DUPLICATE, Claim.ACCEPTED]
    with factory() as session:
        # The compacted seqs left no per-frame entry behind after being claimed again.
        assert sorted(session.scalars(select(FrameLedgerEntry.seq).where(FrameLedgerEntry.boot_id == "boot-1"))) == [11, 14, 15, 16, 17]


@pytest.mark.postgres
def test_partitioned_estimates_lose_whole_old_days(postgres_url: str) -> None:
    migrate.upgrade(postgres_url)
    engine = make_engine(postgres_url)
    factory = session_factory(engine)
    try:
        with engine.begin() as connection:
            if not partitions.is_partitioned(connection):
                pytest.skip("estimates is not partitioned at this migration head")
            old_day = (CUTOFF - dt.timedelta(days=5)).date()
            partitions.ensure_day_partitions(connection, old_day, old_day)
        with transaction(factory) as session:
            pk = vehicle_pk(session, "chiltern", "168003", "mbv1", NOW)
            old = dt.datetime.combine(old_day, dt.time(12), tzinfo=dt.UTC)
            session.add_all([_estimate(pk, old + dt.timedelta(seconds=s)) for s in range(3)])
            session.add_all([_estimate(pk, CUTOFF - dt.timedelta(seconds=1)), _estimate(pk, CUTOFF + dt.timedelta(seconds=1))])
        report = prune(factory, raw_retention_days=DAYS, now=NOW)
        assert report.partitions_dropped == 1
        assert report.estimates_deleted == 1  # the cut-off's own day goes row by row
        with factory() as session:
            assert [t.astimezone(dt.UTC) for t in session.scalars(select(Estimate.time))] == [CUTOFF + dt.timedelta(seconds=1)]
            assert old_day not in partitions.day_partitions(session.connection())
    finally:
        engine.dispose()


@pytest.mark.postgres
def test_prune_makes_the_coming_days_partitions_and_moves_their_rows(postgres_url: str) -> None:
    migrate.upgrade(postgres_url)
    engine = make_engine(postgres_url)
    factory = session_factory(engine)
    soon = NOW + dt.timedelta(days=2)  # no partition yet (the migration made the days of the real today)
    try:
        with transaction(factory) as session:
            assert partitions.is_partitioned(session.connection())
            assert soon.date() not in partitions.day_partitions(session.connection())
            pk = vehicle_pk(session, "chiltern", "168004", "mbv1", NOW)
            session.add_all([_estimate(pk, soon), _estimate(pk, soon + dt.timedelta(seconds=1))])
        report = prune(factory, raw_retention_days=DAYS, now=NOW)
        assert report.partitions_created == 8  # today and the 7 days after it
        assert report.estimates_deleted == 0
        with factory() as session:
            days = partitions.day_partitions(session.connection())
            assert all(NOW.date() + dt.timedelta(days=k) in days for k in range(8))
            in_day = session.scalar(text(f"SELECT count(*) FROM ONLY {partitions.partition_name(soon.date())}"))
            in_default = session.scalar(text(f"SELECT count(*) FROM ONLY {partitions.DEFAULT_PARTITION}"))
            assert (in_day, in_default) == (2, 0)  # moved out of the default partition, none lost
        assert prune(factory, raw_retention_days=DAYS, now=NOW).partitions_created == 0  # idempotent
    finally:
        engine.dispose()


def test_prune_on_an_unpartitioned_table_creates_no_partitions(sqlite_url: str) -> None:
    migrate.upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    try:
        report = prune(session_factory(engine), raw_retention_days=DAYS, now=NOW)
        assert (report.partitions_created, report.partitions_dropped) == (0, 0)
    finally:
        engine.dispose()


def test_db_prune_command_counts_then_deletes(factory, database_url: str, tmp_path) -> None:
    real_now = dt.datetime.now(dt.UTC)  # the command prunes against the real clock
    with transaction(factory) as session:
        pk = vehicle_pk(session, "chiltern", "168005", "mbv1", real_now)
        session.add_all([_estimate(pk, real_now - dt.timedelta(days=DAYS + 2, seconds=s)) for s in range(3)])
        session.add(_estimate(pk, real_now - dt.timedelta(hours=1)))
    env = {"ADHESION_DATABASE_URL": database_url, "ADHESION_RAW_RETENTION_DAYS": str(DAYS)}
    dry = run_adhesion("db", "prune", "--dry-run", cwd=tmp_path, env=env)
    assert dry.returncode == 0, dry.stderr
    assert "would delete 3 estimates" in dry.stdout
    with factory() as session:
        assert session.scalar(select(func.count()).select_from(Estimate)) == 4
    done = run_adhesion("db", "prune", cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr
    assert "deleted 3 estimates" in done.stdout
    with factory() as session:
        assert session.scalar(select(func.count()).select_from(Estimate)) == 1
