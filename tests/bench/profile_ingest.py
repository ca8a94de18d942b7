"""Where the ingest worker's time goes (not a test): decode vs estimators vs storage, CPU per frame.

    .venv/bin/python -m tests.bench.profile_ingest [--vehicles 100] [--seconds 40] [--warmup 60] [--database sqlite|postgresql]

The live worker is one thread, so its CPU time per frame fixes how many 1-frame/s vehicles one
process can keep up with, whatever else the machine does. This runs that worker's code in this
process on the load test's frames (``adhesion fleet --prerecorded``: N vehicles replaying cached
runs, each as itself), without Zenoh: each second's frames are decoded and handed to the
production sink (``build_ingest``) in batches of ``--batch`` frames, like the live worker's
0.25 s batches. The first ``--warmup`` seconds (every vehicle's estimators built, windows
filling) are timed apart from the steady state. They must also cover the process's shared
designs: the multiple-model filter banks are solved once per process for each 0.5 m/s of speed
(about 17 ms each, two vehicle classes), the model-based filters per speed step likewise, and
fleet vehicles reach new speeds for the first half minute or so; with a 15 s warm-up (the default
until 2026-12-21) the "steady" figure still held them, about twice the estimators' steady cost.

Printed, for the steady state: CPU ms per frame (``time.thread_time``) in decode, in the
estimators (``VehicleStream.push``) and in the rest of the sink (ledger, estimates, passes,
rollups, commit), the vehicles one core could serve at that cost, and the top functions of a
``cProfile`` run by their own time.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path


ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from backend.codec import FRAMES_ALL_KEYEXPR, Frame, decode_frame  # noqa: E402
from backend.core.config import Settings  # noqa: E402
from backend.fleet.prerecorded import ALL_CHANNELS_LABEL, channel_list, prerecord, replay_fleet  # noqa: E402
from backend.ingest.runtime import build_ingest, collect_garbage_less_often  # noqa: E402
from backend.network.files import read_network_file  # noqa: E402
from backend.pipeline import vehicle_stream  # noqa: E402
from backend.storage.db import make_engine  # noqa: E402
from backend.transport.memory import MemoryTransport  # noqa: E402
from estimator.vehicles import VEHICLE_CLASSES  # noqa: E402
from tests.bench.databases import private_postgres  # noqa: E402

NS = 1_000_000_000


class _PushTimer:
    """Thread CPU time spent in ``VehicleStream.push`` (the estimators), by wrapping it."""

    def __init__(self) -> None:
        self.cpu_s = 0.0
        self._original = vehicle_stream.VehicleStream.push

    def __enter__(self) -> _PushTimer:
        original, timer = self._original, self

        def push(stream, frame):  # type: ignore[no-untyped-def]
            started = time.thread_time()
            try:
                return original(stream, frame)
            finally:
                timer.cpu_s += time.thread_time() - started

        vehicle_stream.VehicleStream.push = push  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        vehicle_stream.VehicleStream.push = self._original  # type: ignore[method-assign]


@contextmanager
def _database(kind: str) -> Iterator[str]:
    if kind == "sqlite":
        with tempfile.TemporaryDirectory(prefix="profile-ingest-") as tmp:
            yield f"sqlite:///{tmp}/adhesion.db"
        return
    with private_postgres("profile_ingest") as url:
        yield url


def _prepare(url: str) -> None:
    env = {**os.environ, "ADHESION_DATABASE_URL": url, "PYTHONPATH": str(ROOT)}
    network = str(resources.files("backend.data").joinpath("demo_network.geojson"))
    for args in (("db", "upgrade"), ("network", "import", network)):
        subprocess.run([sys.executable, "-m", "backend.cli", *args], env=env, check=True, stdout=subprocess.DEVNULL)


def _seconds_of_payloads(vehicles: int, seconds: int, settings: Settings, channels: str | None = None) -> list[list[tuple[str, bytes]]]:
    """(key, payload) of every vehicle, second by second, ending now (so that none is from the future)."""
    lines = read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines
    fleet = replay_fleet(prerecord(lines, settings.zone), vehicles, channels=channel_list(channels))
    start = time.time_ns() - (seconds + 2) * NS
    for vehicle in fleet:
        vehicle.due(start)  # fixes each vehicle's phase
    return [[(v.key, payload) for v in fleet for _seq, payload in v.due(start + (s + 1) * NS)] for s in range(seconds)]


def run(args: argparse.Namespace) -> int:
    with _database(args.database) as url:
        _prepare(url)
        settings = Settings(database_url=url)
        engine = make_engine(url)
        service = build_ingest(settings, engine, MemoryTransport(), FRAMES_ALL_KEYEXPR)  # the production sink
        collect_garbage_less_often()  # as serve and ingest do
        sink = service.sink
        profiled_s = args.seconds // 2 if args.profile else 0  # after the timed seconds: cProfile slows what it watches
        seconds = _seconds_of_payloads(args.vehicles, args.warmup + args.seconds + profiled_s, settings, args.channels)
        batch = args.batch or max(1, args.vehicles // 4)
        profile = cProfile.Profile(time.thread_time)
        totals = {phase: [0.0, 0.0, 0.0, 0, 0.0] for phase in ("warm-up", "steady", "profiled")}  # decode, sink, push, frames, wall
        try:
            for index, payloads in enumerate(seconds):
                phase = "warm-up" if index < args.warmup else "steady" if index < args.warmup + args.seconds else "profiled"
                if phase == "profiled" and index == args.warmup + args.seconds:
                    profile.enable()
                for first in range(0, len(payloads), batch):
                    wall = time.perf_counter()
                    started = time.thread_time()
                    now_ns = time.time_ns()
                    frames = [decode_frame(p, key=k, vehicle_classes=VEHICLE_CLASSES, now_ns=now_ns) for k, p in payloads[first:first + batch]]
                    decoded = time.thread_time()
                    good = [f for f in frames if isinstance(f, Frame)]
                    if len(good) != len(frames):
                        raise RuntimeError(f"{len(frames) - len(good)} frames rejected: {next(f for f in frames if not isinstance(f, Frame))}")
                    with _PushTimer() as push:
                        result = sink.process(good)
                    done = time.thread_time()
                    if result.accepted != len(good):
                        raise RuntimeError(f"accepted {result.accepted} of {len(good)}")
                    t = totals[phase]
                    t[0] += decoded - started
                    t[1] += done - decoded
                    t[2] += push.cpu_s
                    t[3] += len(good)
                    t[4] += time.perf_counter() - wall
            profile.disable()
        finally:
            engine.dispose()
    print(f"{args.vehicles} vehicles, {args.channels or ALL_CHANNELS_LABEL} channels, {args.warmup} s warm-up + {args.seconds} s, batches of {batch} frames, {args.database}; "
          f"load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    for phase, (decode_s, sink_s, push_s, count, wall_s) in totals.items():
        if not count or phase == "profiled":
            continue
        cpu_ms = 1e3 * (decode_s + sink_s) / count
        print(f"{phase:8}: {count} frames, CPU {cpu_ms:.2f} ms/frame = decode {1e3 * decode_s / count:.2f} + estimators "
              f"{1e3 * push_s / count:.2f} + storage (ledger, estimates, passes, rollups, commit) {1e3 * (sink_s - push_s) / count:.2f}; "
              f"wall {1e3 * wall_s / count:.2f} ms/frame")
        if phase == "steady":
            print(f"one core at this cost keeps up with {1e3 / cpu_ms:.0f} vehicles at 1 frame/s "
                  f"(estimators {100 * push_s / (decode_s + sink_s):.0f} %, storage {100 * (sink_s - push_s) / (decode_s + sink_s):.0f} %, "
                  f"decode {100 * decode_s / (decode_s + sink_s):.0f} %)")
    if args.profile:
        out = io.StringIO()
        stats = pstats.Stats(profile, stream=out)
        stats.sort_stats("cumulative").print_stats(r"/(backend|estimator)/", args.profile)  # where in our code
        stats.sort_stats("tottime").print_stats(args.profile)  # and what underneath
        print(f"cProfile of {profiled_s} s more (CPU time), this project's functions by cumulative time, then all by own time:")
        print("\n".join(line.replace(str(ROOT) + "/", "") for line in out.getvalue().splitlines() if line.strip()))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", type=int, default=100)
    parser.add_argument("--seconds", type=int, default=40, help="steady-state seconds timed")
    parser.add_argument("--warmup", type=int, default=60,
                        help="seconds first, timed apart (estimators built, windows filling, the shared filter designs made)")
    parser.add_argument("--batch", type=int, default=0, help="frames per batch (default: a quarter of the vehicles, as at 0.25 s)")
    parser.add_argument("--database", choices=("sqlite", "postgresql"), default="sqlite")
    parser.add_argument("--channels", default=None, metavar="LIST",
                        help=f"frames with only these channels ('indicators': the load issue's 10; default {ALL_CHANNELS_LABEL})")
    parser.add_argument("--profile", type=int, default=25, metavar="K", help="print the top K functions of the steady state (0: no cProfile)")
    args = parser.parse_args()
    if args.vehicles < 1 or args.seconds < 1 or args.warmup < 0:
        parser.error("--vehicles and --seconds must be positive, --warmup not negative")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
