"""Map API latency benchmark (not a test): daily and seasonal maps over 90 backfilled days.

    .venv/bin/python -m tests.bench.bench_api_maps [--library-dir DIR] [--days 90] [--vehicles 8]
        [--repeats 2] [--sqlite-url URL] [--postgres-url URL] [--reuse] [--keep] [--only sqlite|postgresql]

For SQLite and PostgreSQL: a fresh database (a temporary SQLite file; a new database on the local
PostgreSQL server, dropped afterwards unless ``--keep``), backfilled with
``adhesion fleet --vehicles 8 --backfill 90`` (``--reuse``: the given URLs are already
backfilled), then the app (FastAPI ``TestClient``, the whole ASGI stack in process) answers
``GET /api/v1/adhesion/daily`` for every backfilled date, both and one direction,
``GET /api/v1/adhesion/seasonal`` for several ranges (a week, 30 days, the 90 days, the leaf
season), each several times, and the web map's compact ``GET /api/v1/map/daily`` (every date,
and one hour of it as the hour slider asks). Prints p50 / p95 / max per endpoint per database,
timed with ``time.perf_counter`` around each request (at least 50 requests per endpoint).

Target (issue 5): p95 <= 200 ms for the daily and seasonal maps on both databases.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # also runnable as a script path
from backend.api.app import create_app  # noqa: E402
from backend.core.config import Settings  # noqa: E402
from tests.bench.bench_backfill import database_size, row_counts, run_backfill  # noqa: E402

POSTGRES_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


def measure(url: str, days: int, repeats: int) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Wall and CPU milliseconds of each request, per endpoint. CPU is this process's (every
    thread: the app and, on SQLite, the database; not the PostgreSQL server's): on a loaded
    machine wall time is mostly waiting for a core, CPU time is not."""
    settings = Settings(database_url=url, rate_limit_per_minute=0)  # a benchmark client, not an abusive one
    last = dt.datetime.now(settings.zone).date() - dt.timedelta(days=1)
    first = last - dt.timedelta(days=days - 1)
    dates = [first + dt.timedelta(days=k) for k in range(days)]
    ranges = [(last - dt.timedelta(days=6), last), (last - dt.timedelta(days=29), last), (first, last),
              (max(first, dt.date(last.year, 10, 1)), min(last, dt.date(last.year, 11, 30)))]
    timings: dict[str, list[float]] = {"adhesion/daily": [], "adhesion/seasonal": [], "map/daily": [], "map/daily?hour": []}
    cpu: dict[str, list[float]] = {k: [] for k in timings}
    with TestClient(create_app(settings)) as client:
        def get(kind: str, path: str, params: dict[str, str]) -> None:
            started, cpu_started = time.perf_counter(), time.process_time()
            response = client.get(path, params=params)
            timings[kind].append((time.perf_counter() - started) * 1000.0)
            cpu[kind].append((time.process_time() - cpu_started) * 1000.0)
            if response.status_code != 200:
                sys.exit(f"{path} {params}: HTTP {response.status_code} {response.text[:200]}")
        for day in dates[:3]:  # warm-up (connections, first imports)
            client.get("/api/v1/adhesion/daily", params={"date": day.isoformat()})
            client.get("/api/v1/map/daily", params={"date": day.isoformat()})
        for _ in range(repeats):
            for k, day in enumerate(dates):
                get("adhesion/daily", "/api/v1/adhesion/daily", {"date": day.isoformat()})
                get("adhesion/daily", "/api/v1/adhesion/daily", {"date": day.isoformat(), "direction": "increasing"})
                get("map/daily", "/api/v1/map/daily", {"date": day.isoformat()})
                get("map/daily?hour", "/api/v1/map/daily", {"date": day.isoformat(), "hour": str(5 + k % 18)})
            for a, b in ranges:
                for direction in (None, "decreasing"):
                    params = {"from": a.isoformat(), "to": b.isoformat(), **({"direction": direction} if direction else {})}
                    for _ in range(4):
                        get("adhesion/seasonal", "/api/v1/adhesion/seasonal", params)
        sample = client.get("/api/v1/adhesion/daily", params={"date": dates[-1].isoformat()}).json()
        print(f"  daily map of {dates[-1]}: {len(sample['features'])} segments")
    return timings, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--library-dir", default=None, help="template library cache (default: a new temporary folder)")
    parser.add_argument("--days", type=int, default=90)
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--sqlite-url", default=None)
    parser.add_argument("--postgres-url", default=None)
    parser.add_argument("--reuse", action="store_true", help="the given URLs are backfilled already")
    parser.add_argument("--keep", action="store_true", help="keep the PostgreSQL database created here")
    parser.add_argument("--only", choices=["sqlite", "postgresql"], default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-api-maps-") as tmp:
        library_dir = args.library_dir or str(Path(tmp) / "library")
        admin = create_engine(POSTGRES_ADMIN, isolation_level="AUTOCOMMIT")
        created: str | None = None
        targets: list[tuple[str, str]] = []
        if args.only != "postgresql":
            targets.append(("sqlite", args.sqlite_url or f"sqlite:///{Path(tmp) / 'maps.db'}"))
        if args.only != "sqlite":
            url = args.postgres_url
            if url is None:
                created = f"bench_maps_{uuid.uuid4().hex[:10]}"
                with admin.connect() as connection:
                    connection.execute(text(f'CREATE DATABASE "{created}"'))
                url = make_url(POSTGRES_ADMIN).set(database=created).render_as_string(hide_password=False)
            targets.append(("postgresql", url))
        results = {}
        try:
            for name, url in targets:
                if not args.reuse:
                    seconds = run_backfill(url, args.days, args.vehicles, library_dir, echo=False)
                    print(f"{name}: backfilled {args.days} days x {args.vehicles} vehicles in {seconds:.1f} s; rows: {row_counts(url)}; "
                          f"{database_size(url) / 1e6:.0f} MB", flush=True)
                results[name] = measure(url, args.days, args.repeats)
        finally:
            if created is not None and not args.keep:
                with admin.connect() as connection:
                    connection.execute(text(f'DROP DATABASE IF EXISTS "{created}" WITH (FORCE)'))
            admin.dispose()
    print(f"\n{'database':12s} {'endpoint':18s} {'requests':>8s} {'p50 ms':>8s} {'p95 ms':>8s} {'max ms':>8s} {'CPU p50':>8s} {'CPU p95':>8s}"
          f"   (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    for name, (timings, cpu) in results.items():
        for endpoint, values in timings.items():
            print(f"{name:12s} {endpoint:18s} {len(values):8d} {statistics.median(values):8.1f} {percentile(values, 0.95):8.1f} {max(values):8.1f}"
                  f" {statistics.median(cpu[endpoint]):8.1f} {percentile(cpu[endpoint], 0.95):8.1f}"
                  f"  {'ok' if percentile(values, 0.95) <= 200 else 'OVER 200 ms'}")


if __name__ == "__main__":
    main()
