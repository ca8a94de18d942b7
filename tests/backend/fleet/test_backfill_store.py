"""A small backfill (3 autumn days, 2 demo vehicles) on SQLite and PostgreSQL: rows, consistency, re-runs."""

from __future__ import annotations

import datetime as dt
from collections import defaultdict

import numpy as np
import pytest
from sqlalchemy import func, select

from backend.fleet.backfill.library import TemplateLibrary
from backend.fleet.backfill.runner import BackfillError, BackfillSummary, backfill
from backend.fleet.publisher import make_fleet
from backend.network.model import TrackLine
from backend.storage import histogram, maps_store, migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.models import Estimate, Pass, SegmentCumulativeRollup, SegmentDayRollup, Vehicle

from ..storage.day_hours import hour_records
from .conftest import LONDON, TODAY

FIRST, LAST = dt.date(2026, 11, 2), dt.date(2026, 11, 4)


def run(sessions, lines: list[TrackLine], library: TemplateLibrary, first: dt.date = FIRST, last: dt.date = LAST,
        retention: int = 2) -> BackfillSummary:
    return backfill(sessions, make_fleet(lines, 2, LONDON), library, fleet="demo", first_day=first, last_day=last,
                    timezone="Europe/London", low_threshold=0.09, raw_retention_days=retention, workers=1, today=TODAY)


@pytest.fixture
def sessions(database_url: str, demo_lines: list[TrackLine]):
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    factory = session_factory(engine)
    used = {v.line.line_id for v in make_fleet(demo_lines, 2, LONDON)}
    with transaction(factory) as session:
        network_store.import_lines(session, [line for line in demo_lines if line.line_id in used], 200.0, dt.datetime(2026, 1, 1, tzinfo=dt.UTC))
    yield factory
    engine.dispose()


def _day(value) -> dt.date:
    return value if isinstance(value, dt.date) else dt.date.fromisoformat(str(value))


def test_rows_written_and_rollups_agree_with_passes(sessions, demo_lines, tiny_library) -> None:
    summary = run(sessions, demo_lines, tiny_library)
    assert summary.days_written == 3 and summary.days_skipped == 0 and summary.vehicles == 2
    with sessions() as session:
        passes = session.execute(select(Pass.segment_id, Pass.local_day, Pass.direction, Pass.n_obs, Pass.vehicle_pk, Pass.id)).all()
        days = session.scalars(select(SegmentDayRollup)).all()
        hours = hour_records(session)
        assert len(passes) == summary.passes > 1000
        assert len(days) == summary.day_rollups and len(hours) == summary.hour_rollups
        assert session.scalar(select(func.count()).select_from(Vehicle).where(Vehicle.fleet == "demo")) == 2

        per_day_pass = defaultdict(lambda: [0, 0, set()])
        for segment_id, local_day, direction, n_obs, vehicle, _ in passes:
            for key in ((segment_id, _day(local_day), direction), (segment_id, _day(local_day), "both")):
                per_day_pass[key][0] += 1
                per_day_pass[key][1] += n_obs
                per_day_pass[key][2].add(vehicle)
        hour_sum = defaultdict(lambda: [0, 0, np.zeros(histogram.N_BINS, dtype=np.int64)])
        for h in hours:
            entry = hour_sum[(h.segment_id, _day(h.local_day), h.direction)]
            entry[0] += h.n_obs
            entry[1] += h.n_passes
            entry[2] += h.counts
        assert {(d.segment_id, _day(d.local_day), d.direction) for d in days} == set(per_day_pass) == set(hour_sum)
        for d in days:
            key = (d.segment_id, _day(d.local_day), d.direction)
            n_passes, n_obs, vehicles = per_day_pass[key]
            assert (d.n_passes, d.n_obs, d.n_vehicles) == (n_passes, n_obs, len(vehicles))
            assert hour_sum[key][:2] == [n_obs, n_passes]
            merged = histogram.decode(d.mu_hist)
            assert np.array_equal(merged, hour_sum[key][2]) and int(merged.sum()) == n_obs
            assert d.mu_p10 == pytest.approx(histogram.quantile(merged, 0.1))
            assert d.mu_median == pytest.approx(histogram.quantile(merged, 0.5))
        assert {_day(d.local_day) for d in days} == {FIRST, FIRST + dt.timedelta(days=1), LAST}


def test_seasonal_running_sums_match_the_day_rows(sessions, demo_lines, tiny_library) -> None:
    summary = run(sessions, demo_lines, tiny_library)
    assert summary.running_sum_rows == summary.day_rollups  # one running-sum row per day row
    with sessions() as session:
        for first, direction in ((FIRST, "both"), (FIRST + dt.timedelta(days=1), "increasing")):
            fast = maps_store.seasonal(session, first, LAST, direction, 0.09)
            reference = maps_store.seasonal_from_days(session, first, LAST, direction, 0.09)
            assert len(fast) == len(reference) > 100
            assert [(r.segment.segment_id, r.days_observed, r.days_low) for r in fast] == \
                [(r.segment.segment_id, r.days_observed, r.days_low) for r in reference]
            np.testing.assert_allclose([r.mu_p10 for r in fast], [r.mu_p10 for r in reference], rtol=1e-12)
            assert max(r.days_observed for r in fast) == (LAST - first).days + 1
            assert sum(r.days_low for r in fast) > 0


def test_raw_estimates_only_within_retention_and_linked_to_passes(sessions, demo_lines, tiny_library) -> None:
    run(sessions, demo_lines, tiny_library, retention=2)  # raw rows from TODAY - 2 days = 3 November
    with sessions() as session:
        kept_days = {_day(d) for d in session.scalars(select(Pass.local_day).where(Pass.local_day >= dt.date(2026, 11, 3)).distinct())}
        linked = session.scalar(select(func.count()).select_from(Estimate).where(Estimate.pass_id.is_not(None)))
        expected = session.scalar(select(func.sum(Pass.n_obs)).where(Pass.local_day >= dt.date(2026, 11, 3)))
        assert kept_days == {dt.date(2026, 11, 3), LAST} and linked == expected > 0
        oldest = session.scalar(select(func.min(Estimate.time)))
        assert oldest.date() >= dt.date(2026, 11, 3)  # 2 November is past the raw window: passes and rollups only
        one = session.scalars(select(Pass).where(Pass.local_day == LAST).limit(1)).one()
        own = session.execute(select(Estimate.time, Estimate.mu, Estimate.segment_id).where(Estimate.pass_id == one.id)).all()
        assert len(own) == one.n_obs
        assert all(row.segment_id == one.segment_id for row in own)
        assert float(np.median([row.mu for row in own])) == pytest.approx(one.mu_median)
        assert min(row.time for row in own) == one.entered_at and max(row.time for row in own) == one.left_at


def test_rerun_skips_filled_days_and_never_double_counts(sessions, demo_lines, tiny_library) -> None:
    first = run(sessions, demo_lines, tiny_library)
    with sessions() as session:
        before = [session.scalar(select(func.count()).select_from(m)) for m in (Pass, SegmentDayRollup, SegmentCumulativeRollup, Estimate)]
        hours_before = hour_records(session)
        obs = session.scalar(select(func.sum(SegmentDayRollup.n_obs)))
    again = run(sessions, demo_lines, tiny_library)
    assert (again.days_written, again.days_skipped, again.passes, again.running_sum_rows) == (0, 3, 0, 0)
    with sessions() as session:
        assert [session.scalar(select(func.count()).select_from(m)) for m in (Pass, SegmentDayRollup, SegmentCumulativeRollup, Estimate)] == before
        assert [(h[:7], h.counts.tolist()) for h in hour_records(session)] == [(h[:7], h.counts.tolist()) for h in hours_before]
        assert session.scalar(select(func.sum(SegmentDayRollup.n_obs))) == obs
    wider = run(sessions, demo_lines, tiny_library, first=FIRST - dt.timedelta(days=1))
    assert (wider.days_written, wider.days_skipped) == (1, 3) and 0 < wider.passes < first.passes
    # An earlier day changes every later running sum: those segments are rebuilt, all days counted.
    assert wider.running_sum_rows > wider.day_rollups
    with sessions() as session:
        assert session.scalar(select(func.count()).select_from(SegmentCumulativeRollup)) == \
            session.scalar(select(func.count()).select_from(SegmentDayRollup))
        season = maps_store.seasonal(session, FIRST - dt.timedelta(days=1), LAST, "both", 0.09)
        assert max(r.days_observed for r in season) == 4


def test_a_network_without_the_fleets_lines_is_refused(database_url, demo_lines, tiny_library) -> None:
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    try:
        with pytest.raises(BackfillError, match="no segments on line ALC1, ALC2: import the network first"):
            run(session_factory(engine), demo_lines, tiny_library)
    finally:
        engine.dispose()
