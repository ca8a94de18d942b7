"""Storing a batch of passes late in a busy day (not a test): day rows that keep their vehicles against a recount.

    .venv/bin/python -m tests.bench.bench_day_row_vehicles [--segments 30] [--levels 0 100 300 1000]
        [--vehicles 200] [--repeats 5] [--database sqlite|postgresql]

A day row's ``n_vehicles`` is the number of distinct vehicles of the passes on its segment that
local day. Until migration 0009 every batch recounted it for each row it touched, reading every
pass of the segment that day and the day before; now the row keeps the set and the batch adds to
it (backend/storage/rollup_writes.py). This fills one local day with ``level`` passes on each of
``segments`` segments (both directions, ``vehicles`` vehicles), then times storing one batch of
one pass per segment (``estimates_store.store_passes``, the live writer's call, with its rollups)
both ways in the same run: as shipped, and with every row recounted (the code before 0009,
``rollup_writes._vehicles_after`` replaced), alternately, each in a transaction rolled back
afterwards so that both see the same database. Printed per level: the median of ``repeats``
CPU times (``time.process_time``) for each way, and their ratio.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import random
import statistics
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from zoneinfo import ZoneInfo

import pytest
from sqlalchemy.orm import Session, sessionmaker

from backend.network.files import parse_network
from backend.pipeline.passes import Pass
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage import migrate, network_store, rollup_writes
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.estimates_store import store_passes
from backend.storage.vehicles_store import vehicle_pk
from tests.backend.network.geometry import ORIGIN, feature, straight
from tests.bench.databases import private_postgres

ZONE = ZoneInfo("Europe/London")
THRESHOLD = 0.09
SEGMENT_M = 200.0
DAY = dt.date(2026, 11, 2)
PASS_RECORDS = 5  # estimates per pass (one a second)


def _pass(segment_id: str, segment: int, vehicle: str, start: dt.datetime, rng: random.Random) -> Pass:
    direction = rng.choice(("increasing", "decreasing"))
    records = [EstimateRecord(
        time_ns=int((start + dt.timedelta(seconds=i)).timestamp() * 1e9), fleet="bench", vehicle_id=vehicle, line_id="BEN1",
        chainage_m=segment * SEGMENT_M + 5 + i, direction=direction, speed_mps=40.0, mu=0.25 * rng.uniform(0.8, 1.2),
        confidence=0.7, band=None, per_estimator={"model": math.nan, "direct": math.nan, "mm": math.nan}, calibration_id="bench",
    ) for i in range(PASS_RECORDS)]
    return Pass(segment_id, direction, records)


def _always_recount(session: Session, rows, added, zone):  # type: ignore[no-untyped-def]
    """The code before migration 0009: every row the batch touches recounted from the passes."""
    return rollup_writes._vehicles_of_days(session, [(r.segment_id, r.local_day, r.direction) for r in rows], zone)


@contextmanager
def _url(kind: str) -> Iterator[str]:
    if kind == "postgresql":
        with private_postgres("day_vehicles_bench") as url:
            yield url
        return
    with tempfile.TemporaryDirectory(prefix="bench-day-vehicles-") as tmp:
        yield f"sqlite:///{tmp}/bench.db"


def _batch(segments: list[str], pks: dict[str, int], when: dt.datetime, rng: random.Random) -> list[tuple[int, Pass]]:
    batch = []
    for k, segment_id in enumerate(segments):
        vehicle = rng.choice(list(pks))
        batch.append((pks[vehicle], _pass(segment_id, k, vehicle, when, rng)))
    return batch


def _timed(factory: sessionmaker[Session], batch: list[tuple[int, Pass]]) -> float:
    """CPU seconds to store ``batch`` (rolled back afterwards)."""
    with factory() as session:
        session.begin()
        started = time.process_time()
        store_passes(session, batch, ZONE, THRESHOLD)
        session.flush()
        elapsed = time.process_time() - started
        session.rollback()
    return elapsed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, default=30)
    parser.add_argument("--levels", type=int, nargs="+", default=[0, 100, 300, 1000], help="passes per segment on the day before the batch")
    parser.add_argument("--vehicles", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--database", choices=("sqlite", "postgresql"), default="sqlite")
    args = parser.parse_args()
    if sorted(args.levels) != args.levels or args.levels[0] < 0:
        parser.error("--levels must be increasing and not negative")
    rng = random.Random(1)
    with _url(args.database) as url:
        migrate.upgrade(url)
        engine = make_engine(url)
        factory = session_factory(engine)
        length = args.segments * SEGMENT_M
        lines = parse_network({"type": "FeatureCollection", "features": [feature("BEN1", straight(ORIGIN, 0.0, length))]}).lines
        with transaction(factory) as session:
            network_store.import_lines(session, lines, SEGMENT_M, dt.datetime(2026, 9, 1, tzinfo=dt.UTC))
            pks = {f"B{k:04d}": vehicle_pk(session, "bench", f"B{k:04d}", "mbv1", dt.datetime(2026, 11, 1, tzinfo=dt.UTC))
                   for k in range(args.vehicles)}
        segments = [f"BEN1:{round(k * SEGMENT_M):07d}-{round((k + 1) * SEGMENT_M):07d}" for k in range(args.segments)]
        morning = dt.datetime.combine(DAY, dt.time(5, 0), ZONE).astimezone(dt.UTC)
        print(f"{args.database}: {args.segments} segments, {args.vehicles} vehicles, batches of one pass per segment, "
              f"CPU per batch, median of {args.repeats}; load {os.getloadavg()[0]:.2f}")
        print(f"{'passes per segment that day':>28} {'kept sets (ms)':>15} {'recounted (ms)':>15} {'ratio':>6}")
        stored = 0
        patch = pytest.MonkeyPatch()
        try:
            for level in args.levels:
                while stored < level:  # the day fills up, batch by batch, with the shipped writer
                    with transaction(factory) as session:
                        store_passes(session, _batch(segments, pks, morning + dt.timedelta(seconds=30 * stored), rng), ZONE, THRESHOLD)
                    stored += 1
                when = morning + dt.timedelta(seconds=30 * stored)
                kept, recounted = [], []
                for _ in range(args.repeats):
                    batch = _batch(segments, pks, when, rng)
                    kept.append(_timed(factory, batch))
                    patch.setattr(rollup_writes, "_vehicles_after", _always_recount)
                    recounted.append(_timed(factory, batch))
                    patch.undo()
                k, r = statistics.median(kept), statistics.median(recounted)
                print(f"{level:>28} {1e3 * k:>15.2f} {1e3 * r:>15.2f} {r / k:>6.2f}")
        finally:
            patch.undo()
            engine.dispose()
    print(f"load after {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
