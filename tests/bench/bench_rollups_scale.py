"""Rollups at national scale (not a test): one generated year for 20 000 segments on PostgreSQL.

    .venv/bin/python tests/bench/bench_rollups_scale.py [--segments 20000] [--days 365]
        [--directions both increasing decreasing] [--hour-segments 1000] [--hours-per-day 8]
        [--requests 50] [--postgres-url URL] [--keep] [--reuse DATABASE] [--no-reference]

Creates a private database (``rollup_bench_<random>`` on the local server; dropped afterwards
unless ``--keep``), migrates it to head, and bulk-loads with ``COPY``: ``segments`` segments on
200-m-segment lines, and one day rollup row per segment × day × direction for ``days`` days
ending yesterday, written day by day like the live writer (every segment observed every day:
the worst case for the map queries), with
μ histograms drawn from a pool of generated days (a tenth of them low-adhesion days). Where the
schema has ``rollup_segment_cumulative`` (migration 0004), its rows are generated from the same
days (running sums, as the live writer keeps them). Where the day rows hold their hours
(``hour_stats``, migration 0008), every day row gets ``hours-per-day`` observed hours, so the
year of hour data is loaded and measured whole. On an older schema (``rollup_segment_hour``)
hour rows are generated for the first ``hour-segments`` segments and the last ``hour-days``
days only, and their size is scaled to the whole network in the printout (a full year of hour
rows does not load in reasonable time on a shared machine; the figure printed says so).

Then, timed with ``time.perf_counter`` around each call of the real store functions:

- daily: ``maps_store.daily`` (the GeoJSON API's query), the GeoJSON route itself
  (``backend.api.routes.adhesion.daily`` called directly, its body as FastAPI sends it) and
  ``map_layers.day_rows`` + ``map_layers.baseline_counts`` (the web map's), ``requests`` random days;
- seasonal: ``maps_store.seasonal`` and the GeoJSON route over ``requests`` random 90-day ranges
  (and, on the 0004 schema, ``maps_store.seasonal_from_days``, the pre-0004 query, over 5 of
  them: a same-run ratio; ``--no-reference`` skips it);
- hourly: ``map_layers.hour_rows`` for random (day, hour) among the days with hour data.

``--reuse DATABASE`` measures a database a ``--keep`` run loaded, after migrating it to head.
Printed: a digest of the GeoJSON bodies of fixed requests (equal before and after a change:
the same maps), p50 / p95 / max per query, table / index / TOAST sizes, bytes per segment-day, and
``EXPLAIN (ANALYZE, BUFFERS)`` of the statements those functions actually sent (captured with
a SQLAlchemy ``before_cursor_execute`` hook). Also whether PostGIS is available on the server.
"""

from __future__ import annotations

import argparse
import datetime as dt
import io
import os
import random
import statistics
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy import Engine, create_engine, event, inspect, text
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from backend.storage import histogram, map_layers, maps_store, migrate  # noqa: E402
from backend.storage.db import make_engine, session_factory  # noqa: E402

POSTGRES_ADMIN_URL = os.environ.get("ADHESION_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")
SEGMENT_M = 200.0
SEGMENTS_PER_LINE = 250  # 50 km lines
POOL = 512  # generated days that the rows draw from
THRESHOLD = 0.05
ZONE = ZoneInfo("Europe/London")


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


def day_pool(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(histograms (POOL, N_BINS) u4, n_obs, mu_min, mu_p10): one generated day each."""
    hists = np.zeros((POOL, histogram.N_BINS), dtype=np.uint32)
    mu_min = np.zeros(POOL)
    for k in range(POOL):
        centre = 0.04 if k % 10 == 0 else rng.uniform(0.12, 0.3)  # one day in ten is a low day
        mus = np.exp(rng.normal(np.log(centre), 0.25, int(rng.integers(100, 1500))))
        hists[k] = histogram.counts_of(mus)
        mu_min[k] = mus.min()
    p10 = np.array([histogram.quantile(h, 0.1) for h in hists])
    return hists, hists.sum(axis=1).astype(np.int64), mu_min, p10


def copy_rows(engine: Engine, table: str, columns: list[str], rows) -> int:
    """COPY rows (an iterable of tuples) into ``table``; returns how many."""
    n = 0
    raw = engine.raw_connection()
    try:
        with raw.cursor() as cursor:
            # The rows are consistent by construction; without this, the foreign-key triggers of
            # every row are queued and run at the end of the COPY (minutes for 20 M rows).
            cursor.execute("SET session_replication_role = replica")
        with raw.cursor() as cursor, cursor.copy(f"COPY {table} ({', '.join(columns)}) FROM STDIN") as copy:
            for row in rows:
                copy.write_row(row)
                n += 1
        raw.commit()
        with raw.cursor() as cursor:
            cursor.execute("SET session_replication_role = DEFAULT")
        raw.commit()
    finally:
        raw.close()
    return n


def load(engine: Engine, args: argparse.Namespace, last_day: dt.date) -> dict[str, float]:
    rng = np.random.default_rng(7)
    hists, n_obs, mu_min, p10 = day_pool(rng)
    blobs = [histogram.encode(h) for h in hists]
    median = np.array([histogram.quantile(h, 0.5) for h in hists])
    segment_ids = [f"B{s // SEGMENTS_PER_LINE:03d}:{(s % SEGMENTS_PER_LINE) * 200:07d}-{(s % SEGMENTS_PER_LINE) * 200 + 200:07d}"
                   for s in range(args.segments)]
    now = dt.datetime.now(dt.UTC)
    timings: dict[str, float] = {}
    started = time.perf_counter()
    lines = sorted({sid.split(":")[0] for sid in segment_ids})
    copy_rows(engine, "lines", ["line_id", "name", "from_m", "to_m", "length_m", "geometry", "vertex_chainage_m", "content_hash", "imported_at"],
              ((ln, ln, 0.0, SEGMENTS_PER_LINE * SEGMENT_M, SEGMENTS_PER_LINE * SEGMENT_M,
                '{"type": "LineString", "coordinates": [[0, 51], [0.7, 51]]}', "[0, 50000]", ln, now) for ln in lines))

    def segment_rows():
        for s, sid in enumerate(segment_ids):
            line, k = divmod(s, SEGMENTS_PER_LINE)
            lon = 0.0028 * k
            yield (sid, f"B{line:03d}", k * SEGMENT_M, (k + 1) * SEGMENT_M,
                   f'{{"type": "LineString", "coordinates": [[{lon:.6f}, {51 + line * 0.01:.4f}], [{lon + 0.0028:.6f}, {51 + line * 0.01:.4f}]]}}', False)
    copy_rows(engine, "segments", ["segment_id", "line_id", "from_m", "to_m", "geometry", "retired"], segment_rows())
    days = [last_day - dt.timedelta(days=args.days - 1 - d) for d in range(args.days)]
    draws = rng.integers(0, POOL, (args.segments, len(args.directions), args.days))

    folded = "hour_stats" in {c["name"] for c in inspect(engine).get_columns("rollup_segment_day")}
    hour_pool = hour_stats_pool(rng, args.hours_per_day) if folded else []
    hour_draws = rng.integers(0, max(1, len(hour_pool)), (args.segments, len(args.directions), args.days))

    # Day by day, as the live writer and the backfill write them: a day's rows share heap pages.
    def day_rows():
        for d, day in enumerate(days):
            for s, sid in enumerate(segment_ids):
                for di, direction in enumerate(args.directions):
                    k = draws[s, di, d]
                    row = (sid, day, direction, int(n_obs[k]), 8, 3, float(mu_min[k]), float(p10[k]), float(median[k]),
                           0xC0 if p10[k] < THRESHOLD else 0, blobs[k], now)
                    yield row + hour_pool[hour_draws[s, di, d]] if folded else row
    columns = ["segment_id", "local_day", "direction", "n_obs", "n_passes", "n_vehicles", "mu_min", "mu_p10", "mu_median", "low_hours",
               "mu_hist", "updated_at"] + (["observed_hours", "hour_stats"] if folded else [])
    timings["day rows"] = copy_rows(engine, "rollup_segment_day", columns, day_rows())
    timings["day rows load s"] = time.perf_counter() - started
    if "rollup_segment_cumulative" in inspect(engine).get_table_names():
        from backend.storage import rollup_cumulative

        started = time.perf_counter()
        low = (p10 < THRESHOLD).astype(np.int64)

        def cumulative_rows():
            running = np.zeros((args.segments, len(args.directions), histogram.N_BINS), dtype=np.int64)
            lows = np.zeros((args.segments, len(args.directions)), dtype=np.int64)
            for d, day in enumerate(days):
                running += hists[draws[:, :, d]]
                lows += low[draws[:, :, d]]
                for s, sid in enumerate(segment_ids):
                    for di, direction in enumerate(args.directions):
                        yield (sid, direction, day, d + 1, int(lows[s, di]), THRESHOLD, rollup_cumulative.encode(running[s, di]))
        timings["cumulative rows"] = copy_rows(engine, "rollup_segment_cumulative", ["segment_id", "direction", "local_day", "days_observed",
                                                                                     "days_low", "low_threshold", "mu_hist"], cumulative_rows())
        timings["cumulative rows load s"] = time.perf_counter() - started
    started = time.perf_counter()
    timings.update(load_hours(engine, args, segment_ids[: args.hour_segments], days[-args.hour_days:], rng, hists, now))
    timings["hour data load s"] = time.perf_counter() - started
    raw = engine.raw_connection()
    try:
        raw.driver_connection.autocommit = True
        with raw.cursor() as cursor:
            cursor.execute("VACUUM ANALYZE")
    finally:
        raw.close()
    return timings


def hour_stats_pool(rng: np.random.Generator, hours_per_day: int) -> list[tuple[int, bytes]]:
    """POOL (observed_hours, hour_stats) values: ``hours_per_day`` random hours of 10–60 estimates each."""
    from backend.storage import hour_stats

    out = []
    for _ in range(POOL):
        hours = {}
        for hour in rng.choice(24, hours_per_day, replace=False):
            mus = np.exp(rng.normal(np.log(0.15), 0.25, int(rng.integers(10, 60))))
            hours[int(hour)] = hour_stats.HourStats(mus.size, int(rng.integers(1, 4)), float(mus.min()),
                                                    histogram.counts_of(mus).astype(np.int64))
        out.append((hour_stats.mask_of(hours), hour_stats.encode(hours)))
    return out


def load_hours(engine: Engine, args: argparse.Namespace, segment_ids: list[str], days: list[dt.date],
               rng: np.random.Generator, hists: np.ndarray, now: dt.datetime) -> dict[str, float]:
    """Hour rows for a subset of the segments and days."""
    tables = inspect(engine).get_table_names()
    hour_hists = np.stack([histogram.counts_of(np.exp(rng.normal(np.log(0.15), 0.25, int(rng.integers(10, 60))))) for _ in range(POOL)])
    hours_of = rng.random((len(segment_ids), len(args.directions), len(days), 24)).argsort(axis=3)[..., : args.hours_per_day]
    if "rollup_segment_hour" in tables:
        hour_blobs = [histogram.encode(h) for h in hour_hists]

        def hour_rows():
            for s, sid in enumerate(segment_ids):
                for di, direction in enumerate(args.directions):
                    for d, day in enumerate(days):
                        for hour in sorted(hours_of[s, di, d]):
                            k = int(rng.integers(0, POOL))
                            yield (sid, day, int(hour), direction, int(hour_hists[k].sum()), 1, 0.1, hour_blobs[k])
        n = copy_rows(engine, "rollup_segment_hour", ["segment_id", "local_day", "hour", "direction", "n_obs", "n_passes", "mu_min", "mu_hist"],
                      hour_rows())
        return {"hour rows": n}
    return {}


def live_run(engine: Engine, vehicles: int, minutes: int) -> dict[str, float]:
    """A live-ingest run through the real store functions (ledger claim, per-second estimates,
    passes linked when they end, rollups), ``vehicles`` × ``minutes`` of 1-s frames at 30 m/s
    along the first lines; returns bytes per frame of estimates, passes and ledger."""
    from backend.pipeline.passes import Pass
    from backend.pipeline.vehicle_stream import EstimateRecord
    from backend.storage import ledger, partitions
    from backend.storage.estimates_store import store_estimates, store_pass
    from backend.storage.models import Estimate, FrameLedgerEntry
    from backend.storage.models import Pass as PassRow
    from backend.storage.vehicles_store import vehicle_pk

    factory = session_factory(engine)
    start_ns = (time.time_ns() // 1_000_000_000 - minutes * 60 - 3600) * 1_000_000_000
    rng = np.random.default_rng(1)
    with engine.begin() as connection:
        day = dt.datetime.fromtimestamp(start_ns / 1e9, dt.UTC).date()
        partitions.ensure_day_partitions(connection, day, day + dt.timedelta(days=1))
    frames = minutes * 60
    pks = []
    with factory.begin() as session:
        pks = [vehicle_pk(session, "bench", f"L{v:03d}", "mbv1", dt.datetime.now(dt.UTC)) for v in range(vehicles)]
    open_pass: dict[int, Pass | None] = {v: None for v in range(vehicles)}

    def drive(v: int, first_seq: int, last_seq: int) -> None:
        line = f"B{v:03d}"
        for batch in range(first_seq, last_seq, 10):
            with factory.begin() as session:
                refs = [ledger.FrameRef("boot-1", seq, start_ns + seq * 1_000_000_000, rng.bytes(16)) for seq in range(batch, batch + 10)]
                ledger.claim_frames(session, pks[v], refs, dt.datetime.now(dt.UTC))
                placed = []
                for ref in refs:
                    chainage = (30.0 * ref.seq) % (SEGMENTS_PER_LINE * SEGMENT_M)
                    k = int(chainage // SEGMENT_M)
                    segment_id = f"{line}:{k * 200:07d}-{k * 200 + 200:07d}"
                    mu = float(np.exp(rng.normal(np.log(0.15), 0.3)))
                    record = EstimateRecord(ref.t0_ns, "bench", f"L{v:03d}", line, chainage, "increasing", 30.0, mu, 0.8, "good",
                                            {"model": mu, "direct": mu, "mm": float("nan")}, "bench-cal")
                    placed.append((record, segment_id))
                    current = open_pass[v]
                    if current is not None and current.segment_id != segment_id:
                        store_estimates(session, pks[v], placed[:-1])
                        placed = placed[-1:]
                        store_pass(session, pks[v], current, ZONE, THRESHOLD, estimates_stored=True)
                        current = None
                    if current is None:
                        current = open_pass[v] = Pass(segment_id, "increasing", [])
                    current.records.append(record)
                store_estimates(session, pks[v], placed)

    def measured() -> tuple[dict[str, int], dict[str, int]]:
        with engine.connect() as connection:
            def total(table: str) -> int:
                return int(connection.execute(text(
                    "SELECT greatest(pg_total_relation_size(CAST(:t AS regclass)), "
                    "(SELECT coalesce(sum(pg_total_relation_size(relid)), 0) FROM pg_partition_tree(CAST(:t AS regclass))))"),
                    {"t": table}).scalar())
            tables = [m.__tablename__ for m in (Estimate, PassRow, FrameLedgerEntry)]
            return ({t: int(connection.execute(text(f"SELECT count(*) FROM {t}")).scalar()) for t in tables},
                    {t: total(t) for t in tables})
    warm = frames // 4  # the first quarter fills the tables' first pages: measured from there on
    for v in range(vehicles):
        drive(v, 0, warm)
    counts0, sizes0 = measured()
    for v in range(vehicles):
        drive(v, warm, frames)
    counts, sizes_ = measured()
    n = vehicles * (frames - warm)
    print(f"\nlive run: {vehicles} vehicles x {frames} frames (sizes from frame {warm} on); rows {counts}")
    out = {}
    for table in sizes_:
        grown, rows = sizes_[table] - sizes0[table], counts[table] - counts0[table]
        out[table] = grown / n
        print(f"  {table:<14} +{grown / 1e6:7.2f} MB  {grown / max(1, rows):6.0f} B/row  {grown / n:6.0f} B per frame")
    return out


class Capture:
    """The statements (and parameters) a block of store calls sent, for EXPLAIN."""

    def __init__(self, engine: Engine) -> None:
        from backend.storage import bulk_rows

        self.statements: list[tuple[str, object]] = []
        self.on = False
        event.listen(engine, "before_cursor_execute", self._record)
        fetch_all = bulk_rows.fetch_all

        def recorded(session, statement, params=None):  # the maps' bulk reads go to the driver directly
            if self.on:
                self.statements.append(bulk_rows.driver_statement(session, statement, params))
            return fetch_all(session, statement, params)
        bulk_rows.fetch_all = recorded

    def _record(self, conn, cursor, statement, parameters, context, executemany) -> None:
        if self.on and not statement.lstrip().upper().startswith("EXPLAIN"):
            self.statements.append((statement, parameters))


def api_body(result: object) -> bytes:
    """The bytes FastAPI sends for a route's return value: a ``Response`` as it is; anything else
    validated and dumped by the return annotation's adapter (FastAPI's ``dump_json`` fast path)."""
    from typing import Any

    from fastapi import Response
    from pydantic import TypeAdapter

    if isinstance(result, Response):
        return bytes(result.body)
    adapter = TypeAdapter(dict[str, Any])
    return adapter.dump_json(adapter.validate_python(result))


def fingerprint(body: bytes) -> str:
    """A digest of the parsed JSON (key order and number spelling aside): equal before and after
    a change of how the body is built means the client sees the same map."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(json.loads(body), sort_keys=True).encode()).hexdigest()[:16]


def timed(label: str, calls: list[Callable[[], object]]) -> dict[str, float]:
    values, cpu = [], []
    for call in calls:
        started, started_cpu = time.perf_counter(), time.process_time()
        call()
        values.append((time.perf_counter() - started) * 1000.0)
        cpu.append((time.process_time() - started_cpu) * 1000.0)
    out = {"p50": statistics.median(values), "p95": percentile(values, 0.95), "max": max(values)}
    # Wall clock follows the CPU share this process gets on a busy machine; the client's own CPU
    # time (Python: decoding rows, building objects) is printed beside it.
    print(f"  {label:<46} n={len(values):3d}  p50 {out['p50']:7.1f} ms  p95 {out['p95']:7.1f} ms  max {out['max']:7.1f} ms"
          f"  (client CPU p50 {statistics.median(cpu):6.1f} ms)")
    return out


def sizes(engine: Engine) -> dict[str, dict[str, int]]:
    out = {}
    with engine.connect() as connection:
        for table in ("segments", "rollup_segment_day", "rollup_segment_hour", "rollup_segment_cumulative"):
            row = connection.execute(text(
                "SELECT pg_relation_size(c.oid), pg_indexes_size(c.oid), pg_total_relation_size(c.oid), "
                "(SELECT count(*) FROM " + table + ") FROM pg_class c WHERE c.relname = :t"), {"t": table}).first() if \
                table in inspect(engine).get_table_names() else None
            if row is not None:
                heap, indexes, total, rows = row
                out[table] = {"heap": heap, "indexes": indexes, "toast": total - heap - indexes, "total": total, "rows": rows}
        for name, size in connection.execute(text(
            "SELECT indexrelid::regclass::text, pg_relation_size(indexrelid) FROM pg_index i JOIN pg_class c ON c.oid = i.indrelid "
            "WHERE c.relname LIKE 'rollup_%' ORDER BY 1"
        )):
            out.setdefault("indexes", {})[name] = size
    return out


def explain(engine: Engine, label: str, statements: list[tuple[str, object]]) -> None:
    print(f"\nEXPLAIN (ANALYZE, BUFFERS) — {label}")
    raw = engine.raw_connection()
    try:
        with raw.cursor() as cursor:
            for statement, parameters in statements:
                cursor.execute("EXPLAIN (ANALYZE, BUFFERS) " + statement, parameters)
                print("  " + statement.replace("\n", " ")[:300])
                for (line,) in cursor.fetchall():
                    print("    " + line[:240])
        raw.rollback()
    finally:
        raw.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--segments", type=int, default=20_000)
    parser.add_argument("--days", type=int, default=365)
    parser.add_argument("--directions", nargs="+", default=["both", "increasing", "decreasing"])
    parser.add_argument("--hour-segments", type=int, default=1000)
    parser.add_argument("--hour-days", type=int, default=30)
    parser.add_argument("--hours-per-day", type=int, default=8)
    parser.add_argument("--requests", type=int, default=50)
    parser.add_argument("--postgres-url", default=POSTGRES_ADMIN_URL)
    parser.add_argument("--keep", action="store_true")
    parser.add_argument("--reuse", metavar="DATABASE", help="measure a database a previous --keep run loaded (same --segments/--days/"
                        "--directions/--hour-* arguments); dropped afterwards unless --keep")
    parser.add_argument("--seasonal-requests", type=int, help="seasonal requests (default: --requests)")
    parser.add_argument("--only-daily", action="store_true", help="time the daily maps only")
    parser.add_argument("--no-reference", action="store_true", help="skip the pre-0004 seasonal reference (summing day rows, ≈ 90 s)")
    parser.add_argument("--cluster-days", action="store_true",
                        help="with --reuse: CLUSTER the day rows by (direction, local_day) first: the generator writes them segment by segment, "
                             "the live writer day by day, and a day's 20 000 rows on 20 000 heap pages is not what production reads")
    parser.add_argument("--live-only", action="store_true", help="only the live-ingest run (bytes per vehicle-day)")
    parser.add_argument("--live-vehicles", type=int, default=2)
    parser.add_argument("--live-minutes", type=int, default=20)
    parser.add_argument("--service-hours", type=float, default=18.0, help="hours a vehicle runs a day (bytes per vehicle-day)")
    args = parser.parse_args()
    name = args.reuse or f"rollup_bench_{uuid.uuid4().hex[:8]}"
    admin = create_engine(args.postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        postgis = connection.execute(text("SELECT default_version FROM pg_available_extensions WHERE name = 'postgis'")).scalar()
        if not args.reuse:
            connection.execute(text(f'CREATE DATABASE "{name}"'))
    url = make_url(args.postgres_url).set(database=name).render_as_string(hide_password=False)
    print(f"database {name}; PostGIS available: {postgis or 'no'}; load average {os.getloadavg()}")
    try:
        engine = make_engine(url)
        if args.cluster_days and args.reuse:
            raw = engine.raw_connection()
            try:
                raw.driver_connection.autocommit = True
                with raw.cursor() as cursor:
                    index = "ix_rollup_day_direction_day" if "rollup_segment_cumulative" in inspect(engine).get_table_names() else "ix_rollup_day_day"
                    started = time.perf_counter()
                    cursor.execute(f"CLUSTER rollup_segment_day USING {index}")
                    cursor.execute("ANALYZE rollup_segment_day")
                    print(f"clustered rollup_segment_day on {index} in {time.perf_counter() - started:.0f} s")
            finally:
                raw.close()
        if args.reuse:
            migrate.upgrade(url)  # a database kept by an older tree gets the later migrations (0006: the running sums' day index)
            with engine.connect() as connection:
                last_day = connection.execute(text("SELECT max(local_day) FROM rollup_segment_day")).scalar()
            measure(engine, args, last_day)
            engine.dispose()
            return
        migrate.upgrade(url)
        last_day = dt.date.today() - dt.timedelta(days=1)
        if args.live_only:
            args.days, args.directions, args.hour_segments = 1, ["both"], 0
            load(engine, args, last_day)
            per_frame = live_run(engine, args.live_vehicles, args.live_minutes)
            frames = args.service_hours * 3600
            print(f"  per vehicle-day ({args.service_hours:g} h in service, one 1-s frame a second): "
                  + ", ".join(f"{t} {b * frames / 1e6:.1f} MB" for t, b in per_frame.items())
                  + f"; total {sum(per_frame.values()) * frames / 1e6:.1f} MB (raw, kept for the retention period)")
            engine.dispose()
            return
        loaded = load(engine, args, last_day)
        print("loaded:", ", ".join(f"{k} {v:.0f}" if isinstance(v, int) else f"{k} {v:.1f}" for k, v in loaded.items()))
        measure(engine, args, last_day)
        engine.dispose()
    finally:
        if not args.keep:
            with admin.connect() as connection:
                connection.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def measure(engine: Engine, args: argparse.Namespace, last_day: dt.date) -> None:
    factory = session_factory(engine)
    rnd = random.Random(3)
    first_day = last_day - dt.timedelta(days=args.days - 1)
    days = [first_day + dt.timedelta(days=rnd.randrange(args.days)) for _ in range(args.requests)]
    ranges = []
    for _ in range(args.seasonal_requests or args.requests):
        start = first_day + dt.timedelta(days=rnd.randrange(max(1, args.days - 89)))
        ranges.append((start, min(last_day, start + dt.timedelta(days=89))))
    folded = "hour_stats" in {c["name"] for c in inspect(engine).get_columns("rollup_segment_day")}
    hour_span = args.days if folded else args.hour_days  # folded: every day row has hours
    hour_days = [last_day - dt.timedelta(days=rnd.randrange(hour_span)) for _ in range(args.requests)]
    capture = Capture(engine)
    print(f"\nload average before the timings {os.getloadavg()}")
    with factory() as session:
        count = len(maps_store.daily(session, last_day, "both", THRESHOLD))  # warm the cache once
        print(f"  daily map rows per request: {count}; seasonal rows per request: "
              f"{len(maps_store.seasonal(session, *ranges[0], 'both', THRESHOLD))}")

        def run(fn: Callable[[], object]) -> Callable[[], object]:
            def call() -> object:
                out = fn()
                session.rollback()
                return out
            return call
        timed("daily: maps_store.daily (GeoJSON API)", [run(lambda d=d: maps_store.daily(session, d, "both", THRESHOLD)) for d in days])
        from backend.api.routes import adhesion
        from backend.core.config import Settings

        settings = Settings(database_url=engine.url.render_as_string(hide_password=False), low_adhesion_threshold=THRESHOLD)
        timed("daily: GeoJSON route (store + features + body)",
              [run(lambda d=d: api_body(adhesion.daily(session, settings, date=d.isoformat(), direction=None, hour=None))) for d in days])
        timed("daily: map_layers.day_rows + baseline_counts", [run(lambda d=d: (map_layers.day_rows(session, d, "both"),
                                                                                map_layers.baseline_counts(session, d, "both", THRESHOLD)))
                                                               for d in days])
        if args.only_daily:
            return
        timed("seasonal 90 days: maps_store.seasonal", [run(lambda r=r: maps_store.seasonal(session, r[0], r[1], "both", THRESHOLD)) for r in ranges])
        timed("seasonal 90 days: GeoJSON route (store + body)",
              [run(lambda r=r: api_body(adhesion.seasonal(session, settings, start=r[0].isoformat(), stop=r[1].isoformat(), direction=None)))
               for r in ranges])
        if hasattr(maps_store, "seasonal_from_days") and not args.no_reference:  # the pre-0004 query, same database, same run
            timed("seasonal 90 days: summing day rows (pre-0004)",
                  [run(lambda r=r: maps_store.seasonal_from_days(session, r[0], r[1], "both", THRESHOLD)) for r in ranges[:5]])
        timed("hourly: map_layers.hour_rows" + ("" if folded else " (subset)"), [run(lambda d=d: map_layers.hour_rows(session, d, rnd.randrange(24), "both", THRESHOLD, {}))
                                                        for d in hour_days])
        # Same days, same ranges every run: equal digests before and after a change = same maps.
        print(f"  GeoJSON digests: daily {days[0]} {fingerprint(api_body(adhesion.daily(session, settings, date=days[0].isoformat(), direction=None, hour=None)))}"
              f", daily {last_day} {fingerprint(api_body(adhesion.daily(session, settings, date=last_day.isoformat(), direction=None, hour=None)))}"
              f", seasonal {ranges[0][0]}..{ranges[0][1]} "
              f"{fingerprint(api_body(adhesion.seasonal(session, settings, start=ranges[0][0].isoformat(), stop=ranges[0][1].isoformat(), direction=None)))}")
        session.rollback()
        capture.on = True
        maps_store.daily(session, days[0], "both", THRESHOLD)
        daily_statements = list(capture.statements)
        capture.statements.clear()
        maps_store.seasonal(session, *ranges[0], "both", THRESHOLD)
        seasonal_statements = list(capture.statements)
        capture.statements.clear()
        map_layers.hour_rows(session, hour_days[0], 7, "both", THRESHOLD, {})
        hour_statements = list(capture.statements)
        capture.on = False
        session.rollback()
    print(f"load average after the timings {os.getloadavg()}")
    report_sizes(engine, args)
    explain(engine, "daily", daily_statements)
    explain(engine, "seasonal", seasonal_statements)
    explain(engine, "hourly", hour_statements)


def report_sizes(engine: Engine, args: argparse.Namespace) -> None:
    found = sizes(engine)
    print("\nsizes (MB = 10^6 bytes):")
    segment_days = args.segments * args.days * len(args.directions)
    for table, s in found.items():
        if table == "indexes":
            continue
        print(f"  {table:<28} rows {s['rows']:>11,}  heap {s['heap'] / 1e6:9.1f}  indexes {s['indexes'] / 1e6:8.1f}  "
              f"toast {s['toast'] / 1e6:6.1f}  total {s['total'] / 1e6:9.1f} MB  ({s['total'] / max(1, s['rows']):.0f} B/row)")
    for index, size in found.get("indexes", {}).items():
        print(f"    index {index:<40} {size / 1e6:8.1f} MB")
    day = found["rollup_segment_day"]["total"] + found.get("rollup_segment_cumulative", {}).get("total", 0)
    print(f"  rollup_segment_day alone: {found['rollup_segment_day']['total'] / segment_days:.0f} B per segment-day-direction")
    print(f"  day-level rollups (day + cumulative): {day / segment_days:.0f} B per segment-day-direction row; "
          f"{day / 1e9:.2f} GB for this year ({args.segments} segments x {args.days} days x {len(args.directions)} directions)")
    hour_segment_days = args.hour_segments * args.hour_days * len(args.directions)
    if "rollup_segment_hour" not in found:
        with engine.connect() as connection:
            average = connection.execute(text("SELECT avg(octet_length(hour_stats)) FROM rollup_segment_day")).scalar()
        print(f"  hours in the day rows (hour_stats): {float(average or 0):.0f} B per segment-day at {args.hours_per_day} observed "
              f"hours (column average), measured inside the day rows' figures above")
    if "rollup_segment_hour" in found:
        hour = found["rollup_segment_hour"]
        per = hour["total"] / hour_segment_days
        print(f"  hour rows: {hour['total'] / max(1, hour['rows']):.0f} B per hour row, {per:.0f} B per segment-day at "
              f"{args.hours_per_day} observed hours; scaled to the year: {per * segment_days / 1e9:.2f} GB (extrapolated)")


if __name__ == "__main__":
    main()
