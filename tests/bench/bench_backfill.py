"""Backfill benchmark (not a test): wall time of ``adhesion fleet --vehicles 8 --backfill 90``.

    .venv/bin/python -m tests.bench.bench_backfill [--database-url URL] [--days 90] [--vehicles 8] [--library-dir DIR]

Runs the installed command as a user would, on a fresh database (a temporary SQLite file unless
``--database-url`` names an empty one, e.g. a new PostgreSQL database): ``db upgrade``,
``network import`` of the demo network, then the backfill, timed with ``time.perf_counter``. With
no ``--library-dir`` the template library is built from scratch in a temporary folder, so the
figure includes the first build (pass a ``--library-dir`` that holds one for the cached case).
Prints the wall time, the CPU time of the command and its workers (``getrusage``; on a shared
machine wall time includes waiting for the cores; a PostgreSQL server's own CPU is not counted),
the rows written per table and the database's size.

Target (issue 5): 90 days for the demo fleet (8 vehicles) in at most 10 minutes.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sqlalchemy import func, select, text

from backend.storage.db import make_engine
from backend.storage.models import Estimate, Pass, SegmentCumulativeRollup, SegmentDayRollup

ADHESION = Path(sys.executable).parent / "adhesion"
DEMO_NETWORK = Path(__file__).resolve().parents[2] / "backend" / "data" / "demo_network.geojson"


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def adhesion(*args: str, url: str, echo: bool = False) -> float:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADHESION_")} | {"ADHESION_DATABASE_URL": url}
    started = time.perf_counter()
    done = subprocess.run([str(ADHESION), *args], env=env, text=True, capture_output=not echo, check=False)
    if done.returncode != 0:
        sys.exit(f"adhesion {' '.join(args)} failed: {done.stderr.strip()}")
    return time.perf_counter() - started


def row_counts(url: str) -> dict[str, int]:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            counts = {model.__tablename__: int(connection.scalar(select(func.count()).select_from(model)) or 0)
                      for model in (Pass, SegmentDayRollup, SegmentCumulativeRollup, Estimate)}
            # hours folded into the day rows: one per bit of observed_hours
            counts["hours (in day rows)"] = sum(bin(mask).count("1") for mask in connection.scalars(select(SegmentDayRollup.observed_hours)))
            return counts
    finally:
        engine.dispose()


def database_size(url: str) -> int:
    """Bytes on disk: the SQLite file (with its WAL), or ``pg_database_size`` on PostgreSQL."""
    engine = make_engine(url)
    try:
        if engine.dialect.name == "postgresql":
            with engine.connect() as connection:
                return int(connection.scalar(text("SELECT pg_database_size(current_database())")))
        path = Path(engine.url.database or "")
        return sum(p.stat().st_size for p in (path, path.with_name(path.name + "-wal")) if p.exists())
    finally:
        engine.dispose()


def run_backfill(url: str, days: int, vehicles: int, library_dir: str, echo: bool) -> float:
    adhesion("db", "upgrade", url=url)
    adhesion("network", "import", str(DEMO_NETWORK), url=url)
    return adhesion("fleet", "--vehicles", str(vehicles), "--backfill", str(days), "--library-dir", library_dir, url=url, echo=echo)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--database-url", default=None, help="an empty database (default: a temporary SQLite file)")
    parser.add_argument("--days", type=int, default=90)
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--library-dir", default=None, help="template library cache (default: a new temporary folder)")
    parser.add_argument("--quiet", action="store_true", help="do not show the command's progress")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-backfill-") as tmp:
        url = args.database_url or f"sqlite:///{Path(tmp) / 'adhesion.db'}"
        library_dir = args.library_dir or str(Path(tmp) / "library")
        cached = args.library_dir is not None and any(Path(args.library_dir).glob("templates-*.npz"))
        cpu_before = children_cpu_s()
        seconds = run_backfill(url, args.days, args.vehicles, library_dir, echo=not args.quiet)
        cpu = children_cpu_s() - cpu_before
        counts = row_counts(url)
        database = url.split(":", 1)[0]
        print(f"\nbackfill {args.days} days x {args.vehicles} vehicles into {database} "
              f"({'cached' if cached else 'first build of the'} template library): {seconds:.1f} s wall "
              f"({'within' if seconds <= 600 else 'OVER'} the 600 s target); CPU {cpu:.1f} s over all its processes "
              f"(load average at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: the machine is shared)")
        for table, n in counts.items():
            print(f"  {table:22s} {n:>12,d} rows")
        print(f"  {'total':22s} {sum(counts.values()):>12,d} rows; database size {database_size(url) / 1e6:.0f} MB")


if __name__ == "__main__":
    main()
