"""Running sums behind the seasonal map: the same answers as recounting the estimates."""

from __future__ import annotations

import datetime as dt
import math
import random
from collections import defaultdict
from zoneinfo import ZoneInfo

import numpy as np
import pytest
from sqlalchemy import select, text

from backend.network.files import parse_network
from backend.pipeline.passes import Pass
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage import histogram, maps_store, migrate, network_store, rollup_cumulative
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.estimates_store import store_pass
from backend.storage.models import Estimate, SegmentCumulativeRollup, SegmentDayRollup
from backend.storage.vehicles_store import vehicle_pk

from ..network.geometry import ORIGIN, feature, straight

LONDON = ZoneInfo("Europe/London")
THRESHOLD = 0.09
SEGMENTS = ("CUM1:0000000-0000200", "CUM1:0000200-0000400", "CUM1:0000400-0000600")
FIRST_DAY = dt.date(2026, 10, 1)


def _pass(session, vehicle: str, segment: int, direction: str, start: dt.datetime, mus: list[float]) -> None:
    pk = vehicle_pk(session, "cum", vehicle, "mbv1", start)
    records = [EstimateRecord(
        time_ns=int((start + dt.timedelta(seconds=i)).timestamp() * 1e9), fleet="cum", vehicle_id=vehicle, line_id="CUM1",
        chainage_m=segment * 200.0 + 10 + i, direction=direction, speed_mps=30.0, mu=mu, confidence=0.8, band=None,
        per_estimator={"model": mu, "direct": math.nan, "mm": math.nan}, calibration_id="test",
    ) for i, mu in enumerate(mus)]
    store_pass(session, pk, Pass(SEGMENTS[segment], direction, records), LONDON, THRESHOLD)


@pytest.fixture
def factory(database_url: str):
    """Three segments, 24 days of passes stored in shuffled day order (late data included)."""
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    lines = parse_network({"type": "FeatureCollection", "features": [feature("CUM1", straight(ORIGIN, 0.0, 600.0))]}).lines
    factory = session_factory(engine)
    rng = random.Random(11)
    days = [FIRST_DAY + dt.timedelta(days=k) for k in range(24)]
    rng.shuffle(days)
    with transaction(factory) as session:
        network_store.import_lines(session, lines, 200.0, dt.datetime(2026, 9, 1, tzinfo=dt.UTC))
        for day in days:
            for segment in range(3):
                if segment == 2 and day.day % 3:  # segment 2 is seen one day in three
                    continue
                for k in range(rng.randint(1, 2)):
                    start = dt.datetime.combine(day, dt.time(5 + 4 * k, rng.randint(0, 59)), tzinfo=LONDON).astimezone(dt.UTC)
                    centre = 0.05 if rng.random() < 0.3 else 0.2
                    mus = [max(0.006, rng.gauss(centre, centre / 4)) for _ in range(rng.randint(3, 9))]
                    _pass(session, f"V{k}", segment, rng.choice(("increasing", "decreasing")), start, mus)
    yield factory
    engine.dispose()


def recount(session, first: dt.date, last: dt.date, direction: str, threshold: float) -> dict[str, tuple[int, int, float]]:
    """(days observed, days low, p10) per segment straight from the stored estimates."""
    by_day: dict[str, dict[dt.date, list[float]]] = defaultdict(lambda: defaultdict(list))
    query = select(Estimate.segment_id, Estimate.direction, Estimate.time, Estimate.mu).where(Estimate.pass_id.is_not(None))
    for segment_id, own, time, mu in session.execute(query):
        time = time if time.tzinfo else time.replace(tzinfo=dt.UTC)
        day = time.astimezone(LONDON).date()
        if first <= day <= last and direction in ("both", own):
            by_day[segment_id][day].append(mu)
    out = {}
    for segment_id, days in by_day.items():
        low = sum(histogram.quantile(histogram.counts_of(mus), 0.1) < threshold for mus in days.values())
        everything = [mu for mus in days.values() for mu in mus]
        out[segment_id] = (len(days), low, histogram.quantile(histogram.counts_of(everything), 0.1))
    return out


def as_dict(rows: list[maps_store.SeasonalRow]) -> dict[str, tuple[int, int, float]]:
    return {r.segment.segment_id: (r.days_observed, r.days_low, r.mu_p10) for r in rows}


@pytest.mark.parametrize("direction", ["both", "increasing", "decreasing"])
def test_seasonal_matches_a_recount_of_the_estimates(factory, direction: str) -> None:
    ranges = [(FIRST_DAY, FIRST_DAY + dt.timedelta(days=23)), (FIRST_DAY + dt.timedelta(days=5), FIRST_DAY + dt.timedelta(days=17)),
              (FIRST_DAY - dt.timedelta(days=30), FIRST_DAY), (FIRST_DAY + dt.timedelta(days=20), FIRST_DAY + dt.timedelta(days=20))]
    with factory() as session:
        for first, last in ranges:
            got = maps_store.seasonal(session, first, last, direction, THRESHOLD)
            expected = recount(session, first, last, direction, THRESHOLD)
            assert as_dict(got) == as_dict(maps_store.seasonal_from_days(session, first, last, direction, THRESHOLD))
            assert {k: v[:2] for k, v in as_dict(got).items()} == {k: v[:2] for k, v in expected.items()}
            for segment_id, (_, _, p10) in as_dict(got).items():
                assert p10 == pytest.approx(expected[segment_id][2], rel=1e-9)
            assert [r.segment.from_m for r in got] == sorted(r.segment.from_m for r in got)
        assert sum(v[1] for v in as_dict(maps_store.seasonal(session, *ranges[0], "both", THRESHOLD)).values()) > 0


def test_another_threshold_counts_the_day_rows(factory) -> None:
    first, last = FIRST_DAY, FIRST_DAY + dt.timedelta(days=23)
    with factory() as session:
        got = as_dict(maps_store.seasonal(session, first, last, "both", 0.15))
        expected = recount(session, first, last, "both", 0.15)
        assert {k: v[:2] for k, v in got.items()} == {k: v[:2] for k, v in expected.items()}
        assert got != as_dict(maps_store.seasonal(session, first, last, "both", THRESHOLD))


def test_rebuild_reproduces_the_live_running_sums(factory) -> None:
    c = SegmentCumulativeRollup
    columns = (c.segment_id, c.direction, c.local_day, c.days_observed, c.days_low, c.low_threshold, c.mu_hist)
    with transaction(factory) as session:
        live = session.execute(select(*columns).order_by(c.segment_id, c.direction, c.local_day)).all()
        assert len(live) == session.query(SegmentDayRollup).count()
        written = rollup_cumulative.rebuild(session, THRESHOLD)
        rebuilt = session.execute(select(*columns).order_by(c.segment_id, c.direction, c.local_day)).all()
    assert written == len(live) and rebuilt == live


def test_a_day_row_written_without_running_sums_is_repaired_on_the_next_write(factory) -> None:
    """A bulk writer that forgot :func:`rollup_cumulative.rebuild`: the next live pass rebuilds."""
    first, last = FIRST_DAY, FIRST_DAY + dt.timedelta(days=23)
    with transaction(factory) as session:
        session.execute(text("DELETE FROM rollup_segment_cumulative WHERE segment_id = :s"), {"s": SEGMENTS[0]})
        assert SEGMENTS[0] not in as_dict(maps_store.seasonal(session, first, last, "both", THRESHOLD))
        _pass(session, "V9", 0, "increasing", dt.datetime(2026, 10, 3, 12, 0, tzinfo=dt.UTC), [0.3, 0.31])
    with factory() as session:
        for direction in ("both", "increasing", "decreasing"):  # the rebuild counted the pass: no direction twice
            assert as_dict(maps_store.seasonal(session, first, last, direction, THRESHOLD)) == as_dict(
                maps_store.seasonal_from_days(session, first, last, direction, THRESHOLD)), direction


def test_a_pass_after_a_threshold_change_leaves_the_running_sums_a_rebuild_would(factory) -> None:
    """The first write counted with a new threshold rebuilds the segment from its day rows, which
    already hold the pass in both its rollup directions: neither may be added again."""
    c = SegmentCumulativeRollup
    columns = (c.segment_id, c.direction, c.local_day, c.days_observed, c.days_low, c.low_threshold, c.mu_hist)
    new_threshold = 0.12
    with transaction(factory) as session:
        records = [EstimateRecord(
            time_ns=int((dt.datetime(2026, 10, 20, 7, 0, tzinfo=dt.UTC) + dt.timedelta(seconds=i)).timestamp() * 1e9), fleet="cum",
            vehicle_id="V8", line_id="CUM1", chainage_m=210.0 + i, direction="decreasing", speed_mps=30.0, mu=mu, confidence=0.8,
            band=None, per_estimator={"model": mu, "direct": math.nan, "mm": math.nan}, calibration_id="test",
        ) for i, mu in enumerate([0.1, 0.11, 0.3])]
        pk = vehicle_pk(session, "cum", "V8", "mbv1", dt.datetime(2026, 10, 20, tzinfo=dt.UTC))
        store_pass(session, pk, Pass(SEGMENTS[1], "decreasing", records), LONDON, new_threshold)
    with transaction(factory) as session:
        live = session.execute(select(*columns).where(c.segment_id == SEGMENTS[1]).order_by(c.direction, c.local_day)).all()
        rollup_cumulative.rebuild(session, new_threshold, [SEGMENTS[1]])
        rebuilt = session.execute(select(*columns).where(c.segment_id == SEGMENTS[1]).order_by(c.direction, c.local_day)).all()
    assert live and {row.low_threshold for row in live} == {new_threshold}
    assert live == rebuilt


def test_quantile_rows_is_histogram_quantile_row_by_row() -> None:
    rng = np.random.default_rng(5)
    counts = rng.integers(0, 4, (200, histogram.N_BINS)) * (rng.random((200, histogram.N_BINS)) < 0.2)
    counts[0] = 0
    counts[1] = 0
    counts[1, 7] = 3
    for q in (0.1, 0.5, 0.9):
        got = rollup_cumulative.quantile_rows(counts, q)
        expected = np.array([histogram.quantile(row.astype(np.uint32), q) for row in counts])
        np.testing.assert_array_equal(got, expected)


def test_encode_refuses_what_u4_cannot_hold() -> None:
    with pytest.raises(ValueError, match="outside"):
        rollup_cumulative.encode(np.full(histogram.N_BINS, 2**32))
    with pytest.raises(ValueError, match="48 bins"):
        rollup_cumulative.decode_many([b"\x00" * 8])


def test_migration_fills_the_running_sums_from_existing_days(database_url: str) -> None:
    """Upgrade 0003 → 0004 on a database with day rows: the running sums equal a rebuild; the
    downgrade leaves the day rows as they were."""
    migrate.upgrade(database_url, "0003")
    engine = make_engine(database_url)
    try:
        lines = parse_network({"type": "FeatureCollection", "features": [feature("CUM1", straight(ORIGIN, 0.0, 600.0))]}).lines
        now = dt.datetime(2026, 9, 1, tzinfo=dt.UTC)
        rng = np.random.default_rng(2)
        with transaction(session_factory(engine)) as session:
            network_store.import_lines(session, lines, 200.0, now)
        with engine.begin() as connection:
            for k in range(12):
                counts = histogram.counts_of(np.exp(rng.normal(np.log(0.1), 0.5, 50)))
                connection.execute(text(
                    "INSERT INTO rollup_segment_day (segment_id, local_day, direction, n_obs, n_passes, n_vehicles, mu_min, mu_p10, "
                    "mu_median, low_hours, mu_hist, updated_at) VALUES (:s, :d, :r, 50, 1, 1, 0.01, :p10, 0.1, 0, :h, :now)"),
                    {"s": SEGMENTS[k % 2], "d": FIRST_DAY + dt.timedelta(days=k), "r": "both", "h": histogram.encode(counts), "now": now,
                     "p10": histogram.quantile(counts, 0.1)})
        migrate.upgrade(database_url)
        c = SegmentCumulativeRollup
        with session_factory(engine)() as session:
            migrated = session.execute(select(c).order_by(c.segment_id, c.local_day)).scalars().all()
            filled = [(r.segment_id, r.local_day, r.days_observed, r.days_low, r.mu_hist) for r in migrated]
            rollup_cumulative.rebuild(session, migrated[0].low_threshold)
            rebuilt = [(r.segment_id, r.local_day, r.days_observed, r.days_low, r.mu_hist)
                       for r in session.execute(select(c).order_by(c.segment_id, c.local_day)).scalars()]
            session.rollback()
            days_before = session.execute(select(SegmentDayRollup.segment_id, SegmentDayRollup.local_day, SegmentDayRollup.mu_hist)
                                          .order_by(SegmentDayRollup.segment_id, SegmentDayRollup.local_day)).all()
        assert len(filled) == 12 and filled == rebuilt and filled[-1][2] == 6
        migrate.downgrade(database_url, "0003")
        with engine.connect() as connection:
            days_after = connection.execute(text("SELECT segment_id, local_day, mu_hist FROM rollup_segment_day "
                                                 "ORDER BY segment_id, local_day")).all()
        assert [(s, str(d), bytes(h)) for s, d, h in days_after] == [(s, str(d), bytes(h)) for s, d, h in days_before]
    finally:
        engine.dispose()
