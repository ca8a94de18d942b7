"""Passes written together (one batch) leave exactly the rollups of the same passes written one by one."""

from __future__ import annotations

import datetime as dt
import math
import random
from pathlib import Path
from types import SimpleNamespace
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy import select

from backend.network.files import parse_network
from backend.pipeline.passes import Pass
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage import histogram, hour_stats, migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.estimates_store import store_pass, store_passes
from backend.storage.models import Estimate, Pass as PassRow, SegmentCumulativeRollup, SegmentDayRollup
from backend.storage.rollup_writes import Increment, _merge_hours
from backend.storage.vehicles_store import vehicle_pk

from ..network.geometry import ORIGIN, feature, straight

LONDON = ZoneInfo("Europe/London")
THRESHOLD = 0.09
SEGMENTS = ("BAT1:0000000-0000200", "BAT1:0000200-0000400", "BAT1:0000400-0000600")


def _passes(seed: int) -> list[tuple[str, Pass]]:
    """Passes over three segments and two local days, some across an hour or midnight, some
    with invalid estimates, one with none valid (not stored)."""
    rng = random.Random(seed)
    out = []
    for k in range(40):
        vehicle = f"V{rng.randint(1, 5)}"
        day = dt.date(2026, 11, 2) + dt.timedelta(days=rng.randint(0, 1))
        start = dt.datetime.combine(day, dt.time(rng.choice([5, 6, 23]), rng.choice([10, 59]), 40), tzinfo=LONDON).astimezone(dt.UTC)
        segment, direction = rng.randrange(3), rng.choice(["increasing", "decreasing"])
        mus = [math.nan if rng.random() < 0.1 else (0.04 if rng.random() < 0.3 else 0.25) * rng.uniform(0.8, 1.2)
               for _ in range(rng.randint(3, 40))]
        if k == 7:
            mus = [math.nan, math.nan]
        records = [EstimateRecord(
            time_ns=int((start + dt.timedelta(seconds=i)).timestamp() * 1e9), fleet="bat", vehicle_id=vehicle, line_id="BAT1",
            chainage_m=segment * 200.0 + 5 + i, direction=direction, speed_mps=30.0, mu=mu, confidence=0.7, band=None,
            per_estimator={"model": mu, "direct": math.nan, "mm": mu}, calibration_id="test",
        ) for i, mu in enumerate(mus)]
        out.append((vehicle, Pass(SEGMENTS[segment], direction, records)))
    return out


def _plain(value: object) -> object:
    """A timestamp as naive UTC (PostgreSQL returns them aware, SQLite naive)."""
    if isinstance(value, dt.datetime) and value.tzinfo is not None:
        return value.astimezone(dt.UTC).replace(tzinfo=None)
    return value


def _tables(url: str, batched: bool) -> dict[str, list[tuple]]:
    migrate.upgrade(url)
    engine = make_engine(url)
    factory = session_factory(engine)
    lines = parse_network({"type": "FeatureCollection", "features": [feature("BAT1", straight(ORIGIN, 0.0, 600.0))]}).lines
    passes = _passes(3)
    try:
        with transaction(factory) as session:
            network_store.import_lines(session, lines, 200.0, dt.datetime(2026, 9, 1, tzinfo=dt.UTC))
            pks = {v: vehicle_pk(session, "bat", v, "mbv1", dt.datetime(2026, 11, 1, tzinfo=dt.UTC)) for v, _ in passes}
        with transaction(factory) as session:
            if batched:
                ids = store_passes(session, [(pks[v], p) for v, p in passes], LONDON, THRESHOLD)
            else:
                ids = [store_pass(session, pks[v], p, LONDON, THRESHOLD) for v, p in passes]
        assert (ids[7] is None) and all(i is not None for n, i in enumerate(ids) if n != 7)
        out = {}
        with factory() as session:
            for model, skip in ((SegmentDayRollup, ("updated_at",)), (SegmentCumulativeRollup, ()),
                                (PassRow, ("id",)), (Estimate, ("id", "pass_id"))):
                columns = [c for c in model.__table__.columns if c.name not in skip]
                out[model.__tablename__] = sorted(tuple(map(_plain, row)) for row in session.execute(select(*columns)))
            # the day rows' hours, one tuple per hour: (segment, day, hour, direction, n_obs, n_passes, mu_min, counts)
            d = SegmentDayRollup
            out["hours"] = sorted(
                (segment, day, hour, direction, s.n_obs, s.n_passes, s.mu_min, tuple(s.counts.tolist()))
                for segment, day, direction, mask, blob in session.execute(
                    select(d.segment_id, d.local_day, d.direction, d.observed_hours, d.hour_stats))
                for hour, s in _checked_hours(mask, blob).items())
            # every estimate belongs to the pass of its vehicle, segment and time
            out["links"] = sorted(tuple(map(_plain, row)) for row in session.execute(
                select(PassRow.vehicle_pk, PassRow.entered_at, Estimate.time).join(Estimate, Estimate.pass_id == PassRow.id)))
    finally:
        engine.dispose()
    return out


def _checked_hours(mask: int, blob: bytes | None) -> dict[int, hour_stats.HourStats]:
    hours = hour_stats.decode(blob)
    assert hour_stats.mask_of(hours) == mask  # observed_hours says which hours the column holds
    return hours


def test_passes_written_as_one_batch_give_the_rollups_of_passes_written_one_by_one(database_url: str, tmp_path: Path) -> None:
    together = _tables(database_url, batched=True)
    one_by_one = _tables(f"sqlite:///{tmp_path / 'one_by_one.db'}", batched=False)
    assert together["hours"] and together["rollup_segment_cumulative"]
    for table, rows in one_by_one.items():
        assert together[table] == rows, table


def test_the_day_rows_count_what_the_passes_hold(sqlite_url: str) -> None:
    """An oracle independent of the writer: observations, passes (counted on the day entered),
    vehicles and the minimum, recounted from the passes themselves."""
    tables = _tables(sqlite_url, batched=True)
    expected: dict[tuple, list] = {}
    for vehicle, p in _passes(3):
        valid = p.valid()
        if not valid:
            continue
        entered = dt.datetime.fromtimestamp(valid[0].time_ns / 1e9, tz=dt.UTC).astimezone(LONDON).date()
        for direction in (p.direction, "both"):
            for r in valid:
                day = dt.datetime.fromtimestamp(r.time_ns / 1e9, tz=dt.UTC).astimezone(LONDON).date()
                row = expected.setdefault((p.segment_id, day, direction), [0, 0, set(), math.inf])
                row[0] += 1
                row[2].add(vehicle)
                row[3] = min(row[3], r.mu)
            expected[(p.segment_id, entered, direction)][1] += 1
    columns = [c.name for c in SegmentDayRollup.__table__.columns if c.name != "updated_at"]
    got = {(r[0], r[1], r[2]): dict(zip(columns, r)) for r in tables["rollup_segment_day"]}
    assert set(got) == set(expected)
    for key, (n_obs, n_passes, vehicles, mu_min) in expected.items():
        assert (got[key]["n_obs"], got[key]["n_passes"], got[key]["n_vehicles"]) == (n_obs, n_passes, len(vehicles)), key
        assert got[key]["mu_min"] == mu_min


def test_a_day_rows_low_hours_are_its_hours_with_a_low_p10(sqlite_url: str, tmp_path: Path) -> None:
    """Recounted from the hours the writer left, for passes written together and one by one
    (each later pass then changes some hours of a day row and must keep the others' bits)."""
    for tables in (_tables(sqlite_url, batched=True), _tables(f"sqlite:///{tmp_path / 'one.db'}", batched=False)):
        expected: dict[tuple, int] = {}
        lows = []
        for segment, day, hour, direction, _, _, _, counts in tables["hours"]:
            key = (segment, day, direction)
            low = histogram.quantile(np.array(counts), 0.1) < THRESHOLD
            expected[key] = expected.get(key, 0) | (int(low) << hour)
            lows.append(low)
        day_columns = [c.name for c in SegmentDayRollup.__table__.columns if c.name != "updated_at"]
        got = {(r[0], r[1], r[2]): dict(zip(day_columns, r))["low_hours"] for r in tables["rollup_segment_day"]}
        assert got == expected
        assert any(lows) and not all(lows)  # both kinds of hour, so a wrong bit would show


def test_only_the_hours_a_batch_wrote_change_their_low_bit() -> None:
    def increment(mus: list[float]) -> Increment:
        add = Increment()
        add.add(mus, True)
        return add

    stored = hour_stats.encode({5: hour_stats.HourStats(50, 1, 0.03, histogram.counts_of([0.03] * 50).astype(np.int64)),
                                6: hour_stats.HourStats(50, 1, 0.03, histogram.counts_of([0.03] * 50).astype(np.int64))})
    # 05 and 06 were low; the batch makes 06 dry (many dry estimates) and adds a low 07
    value, observed, low = _merge_hours(stored, (1 << 5) | (1 << 6), {6: increment([0.3] * 500), 7: increment([0.03] * 50)}, THRESHOLD)
    assert low == (1 << 5) | (1 << 7)
    hours = hour_stats.decode(value)
    assert observed == hour_stats.mask_of(hours)
    assert sorted(hours) == [5, 6, 7]
    assert (hours[6].n_obs, hours[6].n_passes, hours[6].mu_min) == (550, 2, 0.03)
    kept = hour_stats.decode(stored)[5]  # an hour the batch did not write is kept as it was
    assert (hours[5].n_obs, hours[5].mu_min, hours[5].counts.tolist()) == (kept.n_obs, kept.mu_min, kept.counts.tolist())
