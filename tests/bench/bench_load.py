"""Load test of the live path (not a test): ``adhesion serve`` + a prerecorded ``adhesion fleet``.

    .venv/bin/python -m tests.bench.bench_load --vehicles 200 --duration 300 [--ingest-workers 2]
    .venv/bin/python -m tests.bench.bench_load --sweep 20,40,60 --duration 60

Starts ``adhesion serve`` in a subprocess (SQLite file in a temporary directory, or with
``--database postgresql`` a private database on the local server, dropped afterwards; the demo network
imported, the embedded Zenoh router on a free loopback port) and ``adhesion fleet --prerecorded``
with N vehicles for D seconds (one 200 Hz, 10-channel frame per vehicle per second; the runs it
replays are simulated once, before the clock starts, and cached). When the fleet has stopped
publishing it waits for the ingest queue to drain, then accounts for every frame:

* published: the fleet's own log of each put (``--publish-log``);
* stored: the frame ledger rows and the ``accepted`` counter; rejected (per reason), duplicate,
  conflict, dropped on overload, failed; **lost** = published − all of those;
* latency (interfaces.md §3): from a frame's publication (the publisher's wall clock just before
  its put) to the commit of the per-second estimate that frame completes (the server's wall
  clock after the commit, ``--latency-log``); both processes run on this machine, one clock;
* CPU of each process while the fleet published (from /proc), as cores, and the serve process's
  busiest thread (the ingest worker: one thread, so 1.0 means it is saturated); the fleet's own
  CPU per published frame (its ``--publish-log``), to show the generator is not the bottleneck;
* the machine's load average at the start and the end (other work on a shared machine), and its
  speed before and after (a bare Python loop on serve's core: the speed drifts over minutes).

With ``--ingest-workers N`` serve runs N ingest workers in one shard group (its own and N-1
``adhesion ingest`` children, ``serve --ingest-workers``). Serve's ``/metrics`` then counts its
own share only, so the frames are accounted from the database (the vehicles' counters and
rejections, summed over every worker) and the latency logs of all workers are joined.
With ``--estimator-processes P`` serve runs with ``ADHESION_ESTIMATOR_PROCESSES=P``: its worker's
estimators in P child processes, whose CPU is reported with serve's other children ("child N"; one
of them is multiprocessing's resource tracker). Children of ``--ingest-workers`` children are not
sampled.

The last line is ``PASS`` (no frame lost, dropped or failed, p99 ≤ 2 s) or ``FAIL`` and the exit
status says the same. ``--sweep`` runs increasing N, stops at the first that fails and reports
the highest count that held. ``--pin`` puts serve (with the router, the API and any worker
children) on CPU 0 and the fleet on CPU 1, so that one worker's capacity on one core is measured
with the generator on the other core; the database server (PostgreSQL) is not pinned.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
from sqlalchemy import text

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from backend.fleet.prerecorded import ALL_CHANNELS_LABEL, prerecord  # noqa: E402
from backend.network.files import read_network_file  # noqa: E402
from backend.storage.db import make_engine  # noqa: E402
from tests.bench.databases import private_postgres  # noqa: E402

P99_LIMIT_S = 2.0
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def adhesion(*args: str) -> list[str]:
    return [sys.executable, "-m", "backend.cli", *args]


@dataclass
class Outcome:
    vehicles: int
    duration_s: float
    channels: str = ALL_CHANNELS_LABEL  # what the fleet sends (its --channels)
    published: int = 0
    counters: dict[str, float] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    ledger_rows: int = 0
    estimates_rows: int = 0
    latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    steady_latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # frames put after the warm-up
    cpu_s: dict[str, float] = field(default_factory=dict)
    warmup_s: float = 0.0
    wall_s: float = 0.0
    drain_s: float = 0.0
    stages: dict[str, float] = field(default_factory=dict)
    publish_wall_s: float = 0.0
    publish_cpu_s: dict[str, float] = field(default_factory=dict)  # serve, serve busiest thread, fleet: while publishing
    fleet_publish_cpu_s: float = 0.0  # the fleet's own count, from its log's creation to its save
    load_before: tuple[float, float, float] = (0.0, 0.0, 0.0)
    load_after: tuple[float, float, float] = (0.0, 0.0, 0.0)
    speed_before: float = float("nan")  # machine_speed() before serve starts and after it stopped
    speed_after: float = float("nan")
    affinity: dict[str, str] = field(default_factory=dict)
    ingest_workers: int = 1
    database: str = "sqlite"
    estimator_processes: int = 0

    @property
    def accounted(self) -> int:
        c = self.counters
        return int(c.get("accepted", 0) + c.get("duplicate", 0) + c.get("conflict", 0) + c.get("dropped_overload", 0)
                   + c.get("failed", 0) + sum(self.rejected.values()))

    @property
    def lost(self) -> int:
        return self.published - self.accounted

    def quantile(self, q: float) -> float:
        return float(np.quantile(self.latency_s, q)) if self.latency_s.size else float("nan")

    @property
    def holds(self) -> bool:
        return (self.lost == 0 and self.counters.get("dropped_overload", 0) == 0 and self.counters.get("failed", 0) == 0
                and self.latency_s.size > 0 and self.quantile(0.99) <= P99_LIMIT_S)


def parse_metrics(text: str) -> tuple[dict[str, float], dict[str, int], dict[str, float]]:
    counters: dict[str, float] = {}
    rejected: dict[str, int] = {}
    stages: dict[str, float] = {}
    for line in text.splitlines():
        if line.startswith("#") or not line.strip():
            continue
        # serve --ingest-workers labels every sample with its worker: counters add up over the
        # workers, the stage quantiles are serve's own worker's (listed first)
        name, value = _WORKER_LABEL.sub("", line.rsplit(" ", 1)[0]).replace("{}", ""), line.rsplit(" ", 1)[1]
        if name.startswith('adhesion_frames_total{outcome="'):
            counters[name.split('"')[1]] = counters.get(name.split('"')[1], 0.0) + float(value)
        elif name.startswith('adhesion_frames_rejected_total{reason="'):
            rejected[name.split('"')[1]] = rejected.get(name.split('"')[1], 0) + int(float(value))
        elif name.startswith("adhesion_stage_seconds{"):
            labels = dict(part.split("=") for part in name[name.index("{") + 1 : -1].split(","))
            stages.setdefault(f'{labels["stage"].strip(chr(34))} p{float(labels["quantile"].strip(chr(34))) * 100:g}', float(value))
        elif name == 'adhesion_gc_collections_total{generation="2"}':  # full collections: each pauses the process
            counters["gc_full_collections"] = counters.get("gc_full_collections", 0.0) + float(value)
        elif name in ("adhesion_frames_received_total", "adhesion_ingest_queue_depth", "adhesion_estimates_stored_total",
                      "adhesion_sqlite_write_lock_waits_total", "adhesion_sqlite_write_lock_wait_seconds_total"):
            key = name.removeprefix("adhesion_")
            counters[key] = counters.get(key, 0.0) + float(value)
    return counters, rejected, stages


_WORKER_LABEL = re.compile(r'worker="[^"]*",?')


def get_metrics(http_port: int) -> tuple[dict[str, float], dict[str, int], dict[str, float]]:
    with urllib.request.urlopen(f"http://127.0.0.1:{http_port}/metrics", timeout=10) as response:
        return parse_metrics(response.read().decode())


def wait_cpu(proc: subprocess.Popen[bytes], timeout_s: float) -> float:
    """Wait for the process to end; its CPU seconds (user + system, children included)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return usage.ru_utime + usage.ru_stime
        time.sleep(0.2)
    proc.kill()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return usage.ru_utime + usage.ru_stime


def thread_cpu(pid: int) -> dict[int, float]:
    """CPU seconds of each thread of the process, by thread id."""
    out: dict[int, float] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:  # gone
        return out
    for task in tasks:
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(task.name)] = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
    return out


class CpuSampler:
    """Samples the CPU seconds of processes (and of each thread) twice a second, in a thread.

    The publishing window is only known afterwards (the fleet's log), and the fleet's own start-up
    (imports, loading the runs) must not count as publishing, so samples are kept and the window
    is cut from them later.
    """

    def __init__(self, pids: dict[str, int], every_s: float = 0.5) -> None:
        self.pids = pids
        self.every_s = every_s
        self.samples: list[tuple[int, dict[str, dict[int, float]]]] = []  # (wall ns, name -> thread id -> CPU s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> CpuSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append((time.time_ns(), {name: thread_cpu(pid) for name, pid in self.pids.items()}))
            self._stop.wait(self.every_s)

    def window(self, first_ns: int, last_ns: int) -> tuple[float, dict[str, float], float]:
        """(wall seconds, CPU seconds per process, busiest thread of the first process) between the samples around the window."""
        before = [s for s in self.samples if s[0] <= first_ns] or self.samples[:1]
        after = [s for s in self.samples if s[0] >= last_ns] or self.samples[-1:]
        (t0, a), (t1, b) = before[-1], after[0]
        cpu = {name: sum(b[name].values()) - sum(a.get(name, {}).get(tid, 0.0) for tid in b[name]) for name in b}
        first = next(iter(self.pids))
        busiest = max((t - a.get(first, {}).get(tid, 0.0) for tid, t in b[first].items()), default=0.0)
        return (t1 - t0) / 1e9, cpu, busiest


def cpus_of(pid: int) -> str:
    try:
        return ",".join(str(c) for c in sorted(os.sched_getaffinity(pid)))
    except OSError:
        return "?"


def warm_cache() -> None:
    """Simulate the fleet's runs now if they are not cached, so that the fleet starts at once."""
    lines = read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines
    prerecord(lines, ZoneInfo(os.environ.get("ADHESION_TIMEZONE", "Europe/London")))


def prepare(workdir: Path, env: dict[str, str]) -> None:
    network = str(resources.files("backend.data").joinpath("demo_network.geojson"))
    for args in (("db", "upgrade"), ("network", "import", network)):
        subprocess.run(adhesion(*args), env=env, cwd=workdir, check=True, stdout=subprocess.DEVNULL)


def database_counters(url: str) -> tuple[dict[str, float], dict[str, int]]:
    """Frame outcomes over every worker, from the database (as /metrics names them).

    Stored frames are the ledger's rows (each frame once, whichever worker stored it). A frame
    two workers both received during a hand-over is stored by one and is a duplicate for the
    other: those duplicates are replays between workers, not frames the fleet sent twice, so
    they are shown (``replayed_duplicate``) but not added to the frames accounted for.
    """
    engine = make_engine(url)
    try:
        with engine.connect() as db:
            stored = db.scalar(text("SELECT count(*) FROM frame_ledger"))
            duplicate, conflict = db.execute(text("SELECT coalesce(sum(frames_duplicate), 0), coalesce(sum(frames_conflict), 0) FROM vehicles")).one()
            rejected = dict(db.execute(text("SELECT reason, sum(count) FROM vehicle_rejections GROUP BY reason")).all())
    finally:
        engine.dispose()
    return ({"accepted": int(stored), "duplicate": 0, "replayed_duplicate": int(duplicate), "conflict": int(conflict)},
            {r: int(n) for r, n in rejected.items()})


def children_of(pid: int, expected: int, timeout_s: float = 60.0) -> list[int]:
    """The child processes of ``pid`` (serve's ingest workers), once ``expected`` of them run."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = []
        for task in Path(f"/proc/{pid}/task").iterdir():
            try:
                found += [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
        if len(found) >= expected or time.monotonic() > deadline:
            return found
        time.sleep(0.2)


def run_once(vehicles: int, duration_s: float, *, keep: Path | None, drain_timeout_s: float, warmup_s: float,
             ingest_workers: int = 1, database: str = "sqlite", pin: bool = False, channels: str | None = None,
             estimator_processes: int = 0) -> Outcome:
    with private_database(database) as database_url:
        outcome = _run_once(vehicles, duration_s, keep=keep, drain_timeout_s=drain_timeout_s, warmup_s=warmup_s,
                            ingest_workers=ingest_workers, database_url=database_url, pin=pin, channels=channels,
                            estimator_processes=estimator_processes)
    outcome.database = database
    return outcome


#: A fixed pure-Python workload, timed by :func:`machine_speed`.
_SPEED_LOOP = "import time\nt=time.perf_counter(); n=0\nwhile time.perf_counter()-t<{s}:\n    for _ in range(10000): pass\n    n+=1\nprint(n/{s}/100)"


def machine_speed(cpu: int | None, seconds: float = 2.0) -> float:
    """Millions of iterations per second of a bare Python loop on one core (in a child, pinned like serve).

    The shared machine's speed drifts by tens of per cent over minutes, enough to move a live
    run's result; printed before and after each run so that runs can be compared.
    """
    done = subprocess.run([sys.executable, "-c", _SPEED_LOOP.format(s=seconds)], capture_output=True, text=True, check=True,
                          preexec_fn=_pinned(cpu))
    return float(done.stdout)


def _pinned(cpu: int | None):  # type: ignore[no-untyped-def]
    """A ``preexec_fn`` that confines the child (and what it starts) to one CPU; None: not pinned."""
    return None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))


def _run_once(vehicles: int, duration_s: float, *, keep: Path | None, drain_timeout_s: float, warmup_s: float,
              ingest_workers: int, database_url: str | None, pin: bool = False, channels: str | None = None,
              estimator_processes: int = 0) -> Outcome:
    outcome = Outcome(vehicles, duration_s, warmup_s=warmup_s, ingest_workers=ingest_workers, channels=channels or ALL_CHANNELS_LABEL,
                      estimator_processes=estimator_processes)
    with tempfile.TemporaryDirectory(prefix="bench-load-") as tmp:
        workdir = keep or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        zenoh_port, http_port = free_port(), free_port()
        endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        url = database_url or f"sqlite:///{workdir / 'adhesion.db'}"
        env = {**os.environ, "ADHESION_DATABASE_URL": url, "ADHESION_ZENOH_LISTEN": endpoint,
               "ADHESION_ESTIMATOR_PROCESSES": str(estimator_processes), "PYTHONPATH": str(ROOT)}
        prepare(workdir, env)
        outcome.speed_before = machine_speed(0 if pin else None)
        latency_log, publish_log = workdir / "latency.tsv", workdir / "published.npz"
        with open(workdir / "serve.log", "wb") as serve_out, open(workdir / "fleet.log", "wb") as fleet_out:
            serve = subprocess.Popen(adhesion("serve", "--port", str(http_port), "--latency-log", str(latency_log),
                                              "--ingest-workers", str(ingest_workers)),
                                     env=env, cwd=workdir, stdout=serve_out, stderr=subprocess.STDOUT, preexec_fn=_pinned(0 if pin else None))
            try:
                _wait_http(http_port, serve)
                # serve's children: its other ingest workers, and every worker's estimator processes
                # (with the spawn start method's resource tracker): their CPU is the ingest's too
                children = children_of(serve.pid, ingest_workers - 1) if ingest_workers > 1 or estimator_processes else []
                workers = {f"child {i + 1}": pid for i, pid in enumerate(children)}
                if ingest_workers > 1:  # the children join the shard group (they print it, into serve's log)
                    _wait_log(workdir / "serve.log", "ingesting ", ingest_workers - 1, serve)
                outcome.load_before = os.getloadavg()
                started = time.monotonic()
                fleet = subprocess.Popen(
                    adhesion("fleet", "--vehicles", str(vehicles), "--duration", str(duration_s), "--prerecorded",
                             "--connect", endpoint, "--publish-log", str(publish_log), *(("--channels", channels) if channels else ())),
                    env=env, cwd=workdir, stdout=fleet_out, stderr=subprocess.STDOUT, preexec_fn=_pinned(1 if pin else None))
                outcome.affinity = {"serve": cpus_of(serve.pid), "fleet": cpus_of(fleet.pid)}
                with CpuSampler({"serve": serve.pid, "fleet": fleet.pid, **workers}) as sampler:
                    outcome.cpu_s["fleet"] = wait_cpu(fleet, duration_s + 300)  # it exits once it has published and saved its log
                if fleet.returncode != 0:
                    raise RuntimeError(f"adhesion fleet exited with {fleet.returncode}: see {workdir / 'fleet.log'}")
                published = np.load(publish_log)
                outcome.published = int(published["seq"].size)
                outcome.fleet_publish_cpu_s = float(published["publish_cpu_s"]) if "publish_cpu_s" in published else float("nan")
                put = published["published_ns"]
                if put.size:
                    outcome.publish_wall_s, cpu, busiest = sampler.window(int(put.min()), int(put.max()))
                    outcome.publish_cpu_s = {"serve": cpu["serve"], "serve busiest thread": busiest, "fleet (sampled)": cpu.get("fleet", 0.0),
                                             **{name: cpu.get(name, 0.0) for name in workers}}
                outcome.drain_s = _drain(http_port, outcome.published, drain_timeout_s, url if ingest_workers > 1 else None)
                outcome.wall_s = time.monotonic() - started
                outcome.counters, outcome.rejected, outcome.stages = get_metrics(http_port)
                if ingest_workers > 1:  # serve's /metrics holds its own share: count every worker's from the database
                    counted, outcome.rejected = database_counters(url)
                    outcome.counters.update(counted)
                outcome.load_after = os.getloadavg()
            finally:
                serve.send_signal(signal.SIGINT)  # uvicorn stops, then ingest stores what is queued
                outcome.cpu_s["serve"] = wait_cpu(serve, 120)
        outcome.latency_s, outcome.steady_latency_s = _latencies(published, latency_log, warmup_s)
        engine = make_engine(url)
        try:
            with engine.connect() as db:
                outcome.ledger_rows = db.scalar(text("SELECT count(*) FROM frame_ledger"))
                outcome.estimates_rows = db.scalar(text("SELECT count(*) FROM estimates"))
        finally:
            engine.dispose()
        outcome.speed_after = machine_speed(0 if pin else None)
    return outcome


@contextmanager
def private_database(kind: str) -> Iterator[str | None]:
    """None for SQLite (a file in the run's directory); a fresh PostgreSQL database, dropped afterwards."""
    if kind == "sqlite":
        yield None
        return
    with private_postgres("bench_load") as url:
        yield url


def _wait_http(port: int, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"adhesion serve exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2):
                return
        except OSError:
            time.sleep(0.3)
    raise RuntimeError("adhesion serve did not answer /healthz")


def _wait_log(path: Path, fragment: str, count: int, proc: subprocess.Popen[bytes], timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while path.read_text(errors="replace").count(fragment) < count:
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{count} ingest workers did not start: see {path}")
        time.sleep(0.3)


def _drain(http_port: int, published: int, timeout_s: float, url: str | None = None) -> float:
    """Seconds until every published frame has an outcome and the queue is empty (with ``url``:
    every worker's outcomes, from the database)."""
    started = time.monotonic()
    while time.monotonic() - started < timeout_s:
        counters, rejected, _ = get_metrics(http_port)
        if url is not None:
            counted, rejected = database_counters(url)
            counters.update(counted)
        outcomes = sum(counters.get(k, 0) for k in ("accepted", "duplicate", "conflict", "dropped_overload", "failed"))
        if counters.get("ingest_queue_depth", 1) == 0 and outcomes + sum(rejected.values()) >= published:
            return time.monotonic() - started
        time.sleep(0.5)
    return float("inf")


def _latencies(published: np.lib.npyio.NpzFile, latency_log: Path, warmup_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Commit − publication of each frame that completed a stored estimate: all, and after the warm-up.

    In the warm-up every vehicle's estimators are built at once (a real fleet joins over hours).
    """
    ids = published["vehicle_id"]
    boots = published["boot_id"]
    put_ns = {(str(ids[v]), str(boots[v]), int(s)): int(t)
              for v, s, t in zip(published["vehicle"], published["seq"], published["published_ns"], strict=True)}
    start = int(published["published_ns"].min()) if published["published_ns"].size else 0
    out, steady = [], []
    for log in [latency_log, *sorted(latency_log.parent.glob(latency_log.name + ".*"))]:  # serve's, then each child worker's
        if not log.exists():
            continue
        for line in log.read_text().splitlines():
            _fleet, vehicle, boot, seq, committed = line.split("\t")
            put = put_ns.get((vehicle, boot, int(seq)))
            if put is not None:
                out.append((int(committed) - put) / 1e9)
                if put - start >= warmup_s * 1e9:
                    steady.append(out[-1])
    return np.array(out), np.array(steady)


def _quantiles(values: np.ndarray) -> str:
    if not values.size:
        return "-"
    p50, p95, p99 = np.quantile(values, (0.5, 0.95, 0.99))
    return f"{p50:.3f} / {p95:.3f} / {p99:.3f} / {values.max():.3f}"


def report(o: Outcome) -> None:
    c = o.counters
    wall = max(o.publish_wall_s, 1e-9)
    fleet_ms = 1e3 * o.fleet_publish_cpu_s / max(o.published, 1)
    rows = [
        ("vehicles × seconds", f"{o.vehicles} × {o.duration_s:g}"),
        ("channels per frame", o.channels),
        ("ingest workers (serve's own + children), database", f"{o.ingest_workers}, {o.database}"),
        ("estimator processes per worker (0: the worker's own thread)", o.estimator_processes),
        ("load average before / after (1, 5, 15 min)", " / ".join(" ".join(f"{x:.2f}" for x in load) for load in (o.load_before, o.load_after))
         + f"  ({os.cpu_count()} cores)"),
        ("machine speed before / after (M loop iterations/s, one core)", f"{o.speed_before:.1f} / {o.speed_after:.1f}"),
        ("frames published", o.published),
        ("  received (zenoh callback)", int(c.get("frames_received_total", 0))),
        ("  accepted (stored)", int(c.get("accepted", 0))),
        ("  ledger rows", o.ledger_rows),
        ("  duplicate / conflict", f"{int(c.get('duplicate', 0))} / {int(c.get('conflict', 0))}"),
        *((("  duplicates replayed between workers (not counted)", int(c["replayed_duplicate"])),) if "replayed_duplicate" in c else ()),
        ("  rejected, by reason", json.dumps({r: n for r, n in o.rejected.items() if n}) if any(o.rejected.values()) else "0"),
        ("  dropped on overload", int(c.get("dropped_overload", 0))),
        ("  failed (transaction)", int(c.get("failed", 0))),
        ("  still queued when the bench stopped waiting", int(c.get("ingest_queue_depth", 0))),
        ("  LOST (not accounted for)", o.lost),
        ("estimates stored (rows)", o.estimates_rows),
        ("latency samples (estimates with their frame)", o.latency_s.size),
        ("latency p50 / p95 / p99 / max (s)", _quantiles(o.latency_s)),
        (f"  frames put after the first {o.warmup_s:g} s", f"{o.steady_latency_s.size}: " + _quantiles(o.steady_latency_s)),
        ("drain after the fleet stopped (s)", f"{o.drain_s:.1f}"),
        ("ingest throughput (accepted / publishing wall)", f"{c.get('accepted', 0) / wall:.1f} frames/s"),
        ("cores while publishing: serve / its busiest thread",
         f"{o.publish_cpu_s.get('serve', 0) / wall:.2f} / {o.publish_cpu_s.get('serve busiest thread', 0) / wall:.2f}"),
        ("serve CPU per published frame", f"{1e3 * o.publish_cpu_s.get('serve', 0) / max(o.published, 1):.2f} ms"),
        *((f"{name}: cores while publishing, CPU per frame", f"{cpu / wall:.2f}, {1e3 * cpu / max(o.published, 1):.2f} ms")
          for name, cpu in o.publish_cpu_s.items() if name.startswith("child ")),
        ("ingest CPU per published frame, serve and its children (workers, estimator processes)",
         f"{1e3 * sum(v for k, v in o.publish_cpu_s.items() if k == 'serve' or k.startswith('child ')) / max(o.published, 1):.2f} ms"),
        ("fleet: cores while publishing, CPU per frame", f"{o.fleet_publish_cpu_s / wall:.2f}, {fleet_ms:.2f} ms"),
        ("fleet share of the CPU used while publishing", f"{100 * o.fleet_publish_cpu_s / max(o.fleet_publish_cpu_s + o.publish_cpu_s.get('serve', 0), 1e-9):.0f} %"),
        ("CPU whole runs serve / fleet (s, start-up included)", f"{o.cpu_s.get('serve', 0):.1f} / {o.cpu_s.get('fleet', 0):.1f}"),
        ("CPUs allowed serve / fleet", f"{o.affinity.get('serve', '?')} / {o.affinity.get('fleet', '?')}"),
        ("full garbage collections in the ingest workers (whole runs)", int(c.get("gc_full_collections", 0))),
        ("SQLite write-lock waits in the ingest workers (transactions, s)",
         f'{int(c.get("sqlite_write_lock_waits_total", 0))}, {c.get("sqlite_write_lock_wait_seconds_total", 0.0):.1f}'),
        *((f"stage {name} (s)", f"{value:.4f}") for name, value in sorted(o.stages.items())),
    ]
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    reasons = [why for bad, why in ((o.lost, f"{o.lost} lost"), (c.get("dropped_overload", 0), "dropped on overload"),
                                    (c.get("failed", 0), "failed"), (not o.latency_s.size, "no latency samples"),
                                    (o.latency_s.size and o.quantile(0.99) > P99_LIMIT_S, f"p99 {o.quantile(0.99):.2f} s > {P99_LIMIT_S:g} s")) if bad]
    print(f"{'PASS' if o.holds else 'FAIL'}: {o.vehicles} vehicles × {o.duration_s:g} s, {o.lost} lost, p99 {o.quantile(0.99):.3f} s"
          + (f" ({'; '.join(reasons)})" if reasons else ""))
    print(flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", type=int, default=500)
    parser.add_argument("--duration", type=float, default=300.0, help="seconds of publishing")
    parser.add_argument("--sweep", default=None, metavar="N,N,...", help="vehicle counts to try in turn (stops at the first that fails)")
    parser.add_argument("--drain-timeout", type=float, default=300.0)
    parser.add_argument("--warmup", type=float, default=30.0, help="seconds at the start left out of the second latency figure")
    parser.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the database and logs here")
    parser.add_argument("--ingest-workers", type=int, default=1, metavar="N", help="serve --ingest-workers N (default 1)")
    parser.add_argument("--estimator-processes", type=int, default=0, metavar="P",
                        help="ADHESION_ESTIMATOR_PROCESSES for serve: each worker's estimators in P child processes (default 0: its own thread)")
    parser.add_argument("--pin", action="store_true",
                        help="serve (router, API, its workers) on CPU 0 and the fleet on CPU 1: one worker's capacity on one core")
    parser.add_argument("--database", choices=("sqlite", "postgresql"), default="sqlite",
                        help="SQLite in the run's directory, or a private database on the local PostgreSQL (ADHESION_TEST_POSTGRES_URL)")
    parser.add_argument("--channels", default=None, metavar="LIST",
                        help=f"the fleet's --channels ('indicators': the issue's 10 channels; default {ALL_CHANNELS_LABEL})")
    args = parser.parse_args()
    try:
        counts = [int(n) for n in args.sweep.split(",")] if args.sweep else [args.vehicles]
    except ValueError:
        parser.error(f"--sweep takes vehicle counts separated by commas (got {args.sweep!r})")
    if any(n < 1 for n in counts) or args.duration <= 0:
        parser.error("vehicle counts and --duration must be positive")
    warm_cache()  # the fleet's runs are simulated here, once, not while the clock runs
    best = None
    for n in counts:
        outcome = run_once(n, args.duration, keep=args.keep / str(n) if args.keep else None, drain_timeout_s=args.drain_timeout, warmup_s=args.warmup,
                           ingest_workers=args.ingest_workers, database=args.database, pin=args.pin, channels=args.channels,
                           estimator_processes=args.estimator_processes)
        report(outcome)
        if not outcome.holds:
            break
        best = n
    if args.sweep:
        print(f"highest vehicle count holding 0 lost and p99 ≤ {P99_LIMIT_S:g} s: {best if best is not None else 'none of ' + args.sweep}")
    return 0 if best is not None and (args.sweep or best == counts[-1]) else 1


if __name__ == "__main__":
    sys.exit(main())
