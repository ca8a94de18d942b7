"""Two SQLite writers taking turns (not a test): SQLite's own busy handler against ``begin_write``.

    .venv/bin/python -m tests.bench.bench_sqlite_write_lock [--seconds 20] [--work-ms 100] [--write-ms 35] [--jitter 0.5] [--pairs 2]

Each of two processes, one per core, does what an ingest worker does with a batch, over and over:
``--work-ms`` of CPU outside any transaction (the estimators), then a write transaction that
holds SQLite's write lock for ``--write-ms`` of CPU (the batch's rows) and commits; both
vary from batch to batch by up to ``--jitter`` of themselves (batch sizes vary live; without it
the two fall into step and hardly ever meet at the lock). The two
processes share one WAL-mode SQLite file. They begin their transactions either with SQLite's own
busy handler (``BEGIN IMMEDIATE`` under a 30 s busy timeout: it sleeps 1, 2, 5, 10, 15, 20, 25 …
100 ms between tries and is not woken when the lock is released) or with
:func:`backend.storage.db.begin_write` (a try every millisecond). The two modes alternate
``--pairs`` times, so the machine's drift falls on both.

Printed per run: batches per second (both processes), the share of the wall clock the processes
spent waiting for the lock, and the mean wait of a transaction that found the lock held; then the
ratio of the two modes' throughput. The defaults are the live run's proportions at 700 vehicles
on two workers (docs/load_test.md): ~100 ms of estimating and ~35 ms of writing per 0.25 s batch.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import random
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from backend.storage.db import BUSY_TIMEOUT_S, WriteLockWaits, begin_write  # noqa: E402

MODES = ("sqlite busy handler", "begin_write")


def _spin(seconds: float) -> None:
    """Use the CPU for ``seconds`` of this thread's CPU time."""
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def _writer(path: str, mode: str, core: int, seconds: float, work_s: float, write_s: float, jitter: float,
            start: float, out: mp.Queue) -> None:  # type: ignore[type-arg]
    if hasattr(os, "sched_setaffinity") and core < (os.cpu_count() or 1):
        os.sched_setaffinity(0, {core})
    connection = sqlite3.connect(path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
    connection.execute("PRAGMA synchronous=NORMAL")
    waits = WriteLockWaits()
    batches = 0
    rng = random.Random(core)  # the same batch lengths in both modes
    while time.time() < start:
        time.sleep(0.001)
    end = start + seconds
    while time.time() < end:
        _spin(work_s * rng.uniform(1 - jitter, 1 + jitter))
        if mode == "begin_write":
            begin_write(connection, lambda: connection.execute("BEGIN IMMEDIATE"), waits=waits)
        else:
            t = time.monotonic()
            connection.execute("PRAGMA busy_timeout=0")
            try:
                connection.execute("BEGIN IMMEDIATE")
            except sqlite3.OperationalError:  # held: SQLite's own handler from here, as make_engine's connections
                connection.execute(f"PRAGMA busy_timeout={round(BUSY_TIMEOUT_S * 1000)}")
                connection.execute("BEGIN IMMEDIATE")
                waits.add(time.monotonic() - t)
            connection.execute(f"PRAGMA busy_timeout={round(BUSY_TIMEOUT_S * 1000)}")
        _spin(write_s * rng.uniform(1 - jitter, 1 + jitter))
        connection.execute("INSERT INTO batches (worker) VALUES (?)", (core,))
        connection.execute("COMMIT")
        batches += 1
    connection.close()
    out.put((batches, waits.waits, waits.seconds))


def run(mode: str, seconds: float, work_s: float, write_s: float, jitter: float) -> tuple[float, float, float]:
    """(batches/s of both writers, share of the wall spent waiting, mean wait [s]) for one mode."""
    with tempfile.TemporaryDirectory() as folder:
        path = str(Path(folder) / "lock.db")
        setup = sqlite3.connect(path, isolation_level=None)
        setup.execute("PRAGMA journal_mode=WAL")
        setup.execute("CREATE TABLE batches (id INTEGER PRIMARY KEY, worker INTEGER)")
        setup.close()
        out: mp.Queue = mp.Queue()  # type: ignore[type-arg]
        start = time.time() + 0.5
        writers = [mp.Process(target=_writer, args=(path, mode, core, seconds, work_s, write_s, jitter, start, out)) for core in (0, 1)]
        for w in writers:
            w.start()
        results = [out.get() for _ in writers]
        for w in writers:
            w.join()
    batches = sum(r[0] for r in results)
    waits = sum(r[1] for r in results)
    waited = sum(r[2] for r in results)
    return batches / seconds, waited / (2 * seconds), waited / waits if waits else 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--work-ms", type=float, default=100.0, help="CPU per batch outside the transaction")
    parser.add_argument("--write-ms", type=float, default=35.0, help="CPU per batch inside the write transaction")
    parser.add_argument("--jitter", type=float, default=0.5, help="each batch's lengths vary by up to this share")
    parser.add_argument("--pairs", type=int, default=2, help="runs of each mode, alternating")
    args = parser.parse_args()
    print(f"two writers, one per core; {args.work_ms:g} ms estimating + {args.write_ms:g} ms writing per batch; "
          f"± {100 * args.jitter:g} %; {args.seconds:g} s per run; load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    rates: dict[str, list[float]] = {mode: [] for mode in MODES}
    for _ in range(args.pairs):
        for mode in MODES:
            rate, share, mean_wait = run(mode, args.seconds, args.work_ms / 1e3, args.write_ms / 1e3, args.jitter)
            rates[mode].append(rate)
            print(f"{mode:<20}  {rate:6.2f} batches/s   waiting {100 * share:4.1f} % of the wall   mean wait {1e3 * mean_wait:5.1f} ms")
    ideal = 2 / ((args.work_ms + args.write_ms) / 1e3)
    ratio = [b / a for a, b in zip(rates[MODES[0]], rates[MODES[1]])]
    print(f"begin_write / busy handler, per pair: {', '.join(f'{r:.3f}' for r in ratio)}  (no waiting at all: {ideal:.2f} batches/s)")


if __name__ == "__main__":
    main()
