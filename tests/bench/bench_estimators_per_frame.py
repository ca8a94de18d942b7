"""CPU per frame of each production estimator on recorded runs (both vehicle classes), as in ingest.

    .venv/bin/python -m tests.bench.bench_estimators_per_frame [--repeats 3] [--no-reference] [--profile K]

Replays the fleet's prerecorded runs (``adhesion fleet --prerecorded`` cache; simulated first if
missing: one mbv1 and one mk3-bt10 run of 240 s, 14 channels at 200 Hz) through
:class:`~estimator.estimation.vehicle.VehicleEstimators` with the shipped calibrations, and prints
each estimator's ``push`` CPU time per frame (``time.process_time``, best of the repeats, the
machine is shared) and the total of ``VehicleEstimators.push`` (estimators + fusion), for new
vehicles and for vehicles already on line, next to the same figures for the straightforward
reference implementation the equivalence test keeps (``scipy.signal.sosfilt`` per filter,
``welch``, every instance designing its own filters), timed in the same run. Not a test.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import os
import pstats
import time
from collections.abc import Callable, Iterator
from importlib import resources
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from backend.codec import Frame, decode_frame, travel_channels
from backend.fleet.prerecorded import prerecord
from backend.network.files import read_network_file
from backend.pipeline.calibrations import shipped_calibration
from backend.pipeline.estimators import production_specs
from backend.recording import iter_recording
from estimator.estimation import model_based, multiple_model, signals
from estimator.estimation.base import SampleBlock
from estimator.estimation.vehicle import VehicleEstimators
from estimator.vehicles import VEHICLE_CLASSES

NS = 10**9


def recorded_blocks(max_runs: int = 2) -> list[tuple[str, list[SampleBlock]]]:
    """(vehicle class, blocks in travel order) of the first ``max_runs`` prerecorded runs, as ingest builds them."""
    lines = read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines
    paths = prerecord(lines, ZoneInfo("Europe/London"))[:max_runs]  # the load test's fleet runs
    runs = []
    for path in paths:
        blocks, vehicle_class = [], ""
        for payload in iter_recording(path):
            frame = decode_frame(payload, key=None, vehicle_classes=set(VEHICLE_CLASSES), now_ns=2**62)
            if not isinstance(frame, Frame):
                raise SystemExit(f"{path}: a frame does not decode ({frame})")
            vehicle_class = frame.vehicle_class
            blocks.append(SampleBlock(frame.t0_ns / NS, frame.rate_hz, frame.speed_mps,
                                      {n: v.astype(np.float64) for n, v in travel_channels(frame).items()}))
        runs.append((vehicle_class, blocks))
    return runs


def _timed(push: Callable, totals: dict[str, float], name: str) -> Callable:
    def wrapper(block: SampleBlock):  # type: ignore[no-untyped-def]
        c0 = time.process_time()
        out = push(block)
        totals[name] += time.process_time() - c0
        return out

    return wrapper


def _vehicles(runs: list[tuple[str, list[SampleBlock]]], totals: dict[str, float]) -> list[VehicleEstimators]:
    out = []
    for vehicle_class, _ in runs:
        vehicle = VehicleEstimators(VEHICLE_CLASSES[vehicle_class], shipped_calibration(vehicle_class), production_specs())
        for name, estimator in vehicle._estimators.items():
            estimator.push = _timed(estimator.push, totals, name)  # instance attribute shadows the method
        out.append(vehicle)
    return out


def measure(runs: list[tuple[str, list[SampleBlock]]], steady: bool) -> tuple[dict[str, float], int]:
    """CPU seconds per estimator (and ``"total"``) over all runs' frames, and the frame count.

    ``steady``: the vehicles have run the same frames once already (their own designs for these
    speeds made, as for a vehicle that has been on line for a while); otherwise new vehicles, as
    when a vehicle joins (the load test: every vehicle is new).
    """
    totals: dict[str, float] = {s.name: 0.0 for s in production_specs()} | {"total": 0.0}
    vehicles = _vehicles(runs, totals)
    if steady:
        for vehicle, (_, blocks) in zip(vehicles, runs, strict=True):
            for block in blocks:
                vehicle.push(block)
            vehicle.reset()
        for name in totals:  # the timers add into this dict: start it again
            totals[name] = 0.0
    frames = 0
    for vehicle, (_, blocks) in zip(vehicles, runs, strict=True):
        for block in blocks:
            c0 = time.process_time()
            vehicle.push(block)
            totals["total"] += time.process_time() - c0
        frames += len(blocks)
    return totals, frames


@contextlib.contextmanager
def reference_implementation() -> Iterator[None]:
    """The straightforward implementation the equivalence test keeps (scipy per filter, welch, no sharing)."""
    from tests.estimator.estimation import test_fast_paths_equivalence as ref

    patch = pytest.MonkeyPatch()
    try:
        patch.setattr(signals, "SosBank", ref.ReferenceSosBank)
        patch.setattr(model_based, "SosBank", ref.ReferenceSosBank)
        patch.setattr(model_based, "band_periodogram", ref.reference_band_periodogram)
        patch.setattr(model_based, "_band_pass_integrator_sos", model_based._band_pass_integrator_sos.__wrapped__)
        for module, cache in ((model_based, "_SCHEDULES"), (model_based, "_DESIGNS"), (model_based, "_NOISE_GAINS"),
                              (multiple_model, "_BANKS")):
            patch.setattr(module, cache, _Unshared())
        yield
    finally:
        patch.undo()


class _Unshared(dict):  # type: ignore[type-arg]
    """A cache that hands every instance a new dict and keeps nothing (per-instance designs, as before)."""

    def setdefault(self, key, default=None):  # type: ignore[no-untyped-def]
        return {} if default is None else default

    def __contains__(self, key: object) -> bool:
        return False


def _report(label: str, best: dict[str, float], frames: int, baseline: dict[str, float] | None) -> None:
    print(label)
    for name, seconds in best.items():
        ratio = f"   x{baseline[name] / seconds:5.1f} faster than the reference" if baseline and seconds > 0 else ""
        print(f"  {name:<16} {1e3 * seconds / frames:7.3f} ms/frame{ratio}")


def _best(runs: list[tuple[str, list[SampleBlock]]], steady: bool, repeats: int) -> tuple[dict[str, float], int]:
    best: dict[str, float] = {}
    frames = 0
    for _ in range(repeats):
        totals, frames = measure(runs, steady)
        best = {k: min(v, best.get(k, v)) for k, v in totals.items()}
    return best, frames


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-reference", action="store_true", help="skip timing the reference implementation")
    parser.add_argument("--profile", type=int, default=0, metavar="K", help="print the top K functions of one pass (cProfile)")
    args = parser.parse_args()
    runs = recorded_blocks()
    measure(runs, steady=False)  # warm-up: numba compilation, shared designs
    classes = ", ".join(c for c, _ in runs)
    print(f"{sum(len(b) for _, b in runs)} frames ({classes}), CPU per frame, best of {args.repeats}; load {os.getloadavg()[0]:.2f}")
    for steady in (False, True):
        reference = None
        mode = "on-line vehicles (own designs made)" if steady else "new vehicles (as in the load test)"
        if not args.no_reference:
            with reference_implementation():
                reference, frames = _best(runs, steady, args.repeats)
            _report(f"reference implementation, {mode}:", reference, frames, None)
        best, frames = _best(runs, steady, args.repeats)
        _report(f"fast paths, {mode}:", best, frames, reference)
    print(f"load after {os.getloadavg()[0]:.2f}")
    if args.profile:
        profiler = cProfile.Profile()
        profiler.runcall(measure, runs, True)
        pstats.Stats(profiler).sort_stats("tottime").print_stats(args.profile)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
