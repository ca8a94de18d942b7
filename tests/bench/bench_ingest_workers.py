"""Sharded ingest throughput (not a test): frames/s with 1 worker and with 2 (same router).

    .venv/bin/python tests/bench/bench_ingest_workers.py [--database postgresql|sqlite] \\
        [--vehicles 8] [--frames 40] [--rate-hz 200] [--workers 1 2]

For each worker count: a fresh database (``adhesion db upgrade``), an ``adhesion router`` and that
many ``adhesion ingest --shard-group bench`` processes on loopback. A client in this process puts
``vehicles × frames`` frames (1 s each, ``rate-hz`` samples per channel, 5 channels) as fast as
Zenoh's blocking congestion control lets it, after 12 untimed warm-up frames per vehicle (kernel
compilation, estimator set-up); the clock (``time.perf_counter``) runs from the first timed put
until the shared ledger holds every frame. Printed: frames/s in total and per worker, and the
ratio of the 2-worker figure to the 1-worker one, and the workers' CPU time per frame (from
/proc): on a machine shared with other work, wall-clock rates follow the CPU share the workers
get, so the CPU figure is the one that compares like with like.

On SQLite the workers take turns at the database (one writer at a time), so the ratio says how
much of a batch is spent outside the transaction; PostgreSQL is the scale-out case. At 200 Hz
the estimators run on every frame; below 100 Hz they abstain and the figure is the accounting
path alone.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from sqlalchemy import Engine, func, select

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from backend.codec import Frame, encode_frame, frame_key  # noqa: E402
from backend.storage.db import make_engine  # noqa: E402
from backend.storage.models import FrameLedgerEntry  # noqa: E402
from backend.transport.zenoh_transport import ZenohTransport  # noqa: E402
from tests.backend.ports import free_port  # noqa: E402
from tests.bench.databases import private_postgres  # noqa: E402

ADHESION = Path(sys.executable).parent / "adhesion"
CHANNELS = ("b1.ay", "b1.wz", "b2.wz", "w1.ay", "w1.wz")
WARMUP_FRAMES = 12  # per vehicle, untimed: past the longest estimator window (10 s), so every kernel has run


def frames(vehicles: int, count: int, rate_hz: float) -> list[tuple[str, bytes]]:
    t0 = time.time_ns() - (count + 60) * 1_000_000_000
    out = []
    for seq in range(count):
        for v in range(vehicles):
            samples = np.random.default_rng(seq * 1000 + v).normal(0, 0.1, (len(CHANNELS), int(rate_hz))).astype(np.float32)
            f = Frame(fleet="bench", vehicle_id=f"V{v:04d}", vehicle_class="mbv1", boot_id="boot-1", seq=seq,
                      t0_ns=t0 + seq * 1_000_000_000, rate_hz=rate_hz, channels=CHANNELS, samples=samples,
                      speed_mps=30.0, lat=51.6, lon=-0.55)
            out.append((frame_key("bench", f.vehicle_id), encode_frame(f)))
    return out


class Database:
    """A throw-away database: a PostgreSQL database on the local server, or a SQLite file."""

    def __init__(self, kind: str, workdir: Path) -> None:
        self.kind = kind
        self._postgres = None
        if kind == "sqlite":
            self.url = f"sqlite:///{workdir / f'bench-{uuid.uuid4().hex[:8]}.db'}"
            return
        self._postgres = private_postgres("adhesion_bench")
        self.url = self._postgres.__enter__()

    def drop(self) -> None:
        if self._postgres is not None:
            self._postgres.__exit__(None, None, None)


def spawn(args: list[str], env: dict[str, str], cwd: Path, log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([str(ADHESION), *args], cwd=cwd, env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT)


def wait_for_text(log: Path, fragment: str, process: subprocess.Popen[bytes], timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while fragment not in log.read_text(errors="replace"):
        if process.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"{process.args}: no {fragment!r}:\n{log.read_text(errors='replace')}")
        time.sleep(0.1)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far, s (Linux /proc; 0 elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def store(client: ZenohTransport, engine: Engine, payloads: list[tuple[str, bytes]], expected: int) -> None:
    """Put the frames, then wait until the ledger holds ``expected`` frames in all."""
    started = time.perf_counter()
    for key, payload in payloads:
        client.publish(key, payload)
    with engine.connect() as connection:
        while (connection.scalar(select(func.count()).select_from(FrameLedgerEntry)) or 0) < expected:
            connection.rollback()
            if time.perf_counter() - started > 1800:
                raise SystemExit("workers did not store every frame within 30 min")
            time.sleep(0.1)


def run(workers: int, payloads: list[tuple[str, bytes]], warmup: int, kind: str, workdir: Path) -> float:
    """Seconds from the first put after the warm-up until the ledger holds every frame."""
    database = Database(kind, workdir)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADHESION_")}
    env.update(ADHESION_DATABASE_URL=database.url, ADHESION_ZENOH_LISTEN=endpoint, ADHESION_ZENOH_CONNECT=endpoint)
    processes: list[subprocess.Popen[bytes]] = []
    try:
        subprocess.run([str(ADHESION), "db", "upgrade"], cwd=workdir, env=env, check=True, capture_output=True)
        router_log = workdir / f"router-{workers}.log"
        processes.append(spawn(["router"], env, workdir, router_log))
        wait_for_text(router_log, "listening", processes[0])
        logs = []
        for i in range(workers):
            logs.append(workdir / f"worker-{workers}-{i}.log")
            processes.append(spawn(["ingest", "--shard-group", "bench", "--worker-id", f"w{i}"], env, workdir, logs[-1]))
        for log, process in zip(logs, processes[1:]):
            wait_for_text(log, "ingesting", process)
        time.sleep(2.0)  # the workers see each other
        client = ZenohTransport("client", connect=[endpoint])
        engine = make_engine(database.url)
        time.sleep(0.5)
        # Warm-up (not timed): each worker compiles the estimator kernels and builds its
        # vehicles' estimators on their first frames.
        store(client, engine, payloads[:warmup], warmup)
        cpu_before = sum(cpu_seconds(p.pid) for p in processes[1:])
        started = time.perf_counter()
        store(client, engine, payloads[warmup:], len(payloads))
        elapsed = time.perf_counter() - started
        cpu = sum(cpu_seconds(p.pid) for p in processes[1:]) - cpu_before
        engine.dispose()
        client.close()
        timed = len(payloads) - warmup
        per_cpu = f"; workers used {cpu:.2f} CPU-s ({timed / cpu:.1f} frames per worker CPU-second)" if cpu > 0 else ""
        print(f"  {workers} worker(s): {timed} frames stored in {elapsed:.2f} s{per_cpu}", flush=True)
        return elapsed
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            try:
                process.wait(60)
            except subprocess.TimeoutExpired:
                process.kill()
        database.drop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--database", choices=["postgresql", "sqlite"], default="postgresql")
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--frames", type=int, default=40, help="frames per vehicle")
    parser.add_argument("--rate-hz", type=float, default=200.0)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    payloads = frames(args.vehicles, args.frames + WARMUP_FRAMES, args.rate_hz)
    warmup = WARMUP_FRAMES * args.vehicles
    timed = len(payloads) - warmup
    size = sum(len(p) for _, p in payloads) / len(payloads)
    print(f"{timed} timed frames ({args.vehicles} vehicles × {args.frames}, after {WARMUP_FRAMES} warm-up frames each; "
          f"{args.rate_hz:g} Hz, {size / 1024:.1f} KiB each), database {args.database}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    rates: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.workers:
            rates[n] = timed / run(n, payloads, warmup, args.database, Path(tmp))
    for n, rate in rates.items():
        print(f"{n} worker(s): {rate:.1f} frames/s in total, {rate / n:.1f} frames/s per worker")
    if 1 in rates and 2 in rates:
        print(f"2 workers / 1 worker: {rates[2] / rates[1]:.2f}×")


if __name__ == "__main__":
    main()
