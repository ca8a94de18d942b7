"""Assembling an ingest process from the settings: database, network, calibrations, transport."""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import time
from pathlib import Path

import numpy as np
from sqlalchemy import Engine

from backend.core.config import Settings
from backend.ingest.service import IngestService
from backend.ingest.sink import IngestSink
from backend.ingest.stream_processes import StreamProcesses
from backend.network.matching import MapMatcher
from backend.pipeline.calibrations import CalibrationFileError, Calibrations
from backend.pipeline.estimators import production_specs
from backend.storage import migrate, network_store
from backend.storage.db import session_factory
from backend.storage.segment_index import SegmentIndex
from backend.transport.base import Transport
from estimator import health
from estimator.estimation.base import SampleBlock
from estimator.estimation.vehicle import VehicleEstimators
from estimator.vehicles import VEHICLE_CLASSES

NO_FRAMES_AFTER_S = 300.0
#: Allocations (less deallocations) of tracked objects before a young collection; Python's default is 700.
YOUNG_COLLECTION_AFTER = 50_000
_SET_THREADS = ("openblas_set_num_threads", "scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                "openblas_set_num_threads64_")

log = logging.getLogger(__name__)


def single_threaded_blas() -> int:
    """Make every OpenBLAS loaded in this process single-threaded; returns how many were set.

    The estimators work on matrices of a few dozen elements, where OpenBLAS's thread pool only
    adds hand-offs: on the shared 2-core machine it made building one vehicle's estimators 0.44 s
    instead of 0.023 s, and a burst of new vehicles stalled the worker for minutes. numpy and
    scipy each bring their own OpenBLAS, so each is found among the loaded libraries and set, as
    ``OPENBLAS_NUM_THREADS=1`` would have before start-up.
    """
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in os.path.basename(line.split()[-1]).lower()})
    except OSError:  # not Linux: leave the libraries as they are
        return 0
    done = 0
    for path in paths:
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(library, name) for name in _SET_THREADS if hasattr(library, name)), None)
        if setter is not None:
            setter(1)
            done += 1
    log.debug("OpenBLAS single-threaded in %d libraries", done)
    return done


def collect_garbage_less_often(young: int = YOUNG_COLLECTION_AFTER) -> tuple[int, int, int]:
    """Let ``young`` objects accumulate before the cyclic collector runs; returns the old thresholds.

    A batch builds thousands of short-lived objects (frames, indications, rows) that are still
    referenced when Python's default 700-object threshold fires, so they are moved to the older
    generations, and those fill fast enough to set off a full collection of the whole heap (the
    estimators' state of every vehicle: 230 000-470 000 objects at 400 vehicles) every 8 s, each
    0.1-0.3 s with the GIL held. Collected every 50 000 objects instead, most of a batch is gone
    by then: over 90 s of 400 vehicles the collector's CPU fell from 5.4 s to 0.7 s
    (docs/load_test.md). The older generations keep Python's thresholds, and cycles are still
    collected, only later. Process-wide, so it is for the commands that run the live ingest
    (``serve``, ``ingest``) to call, not for library code.
    """
    previous = gc.get_threshold()
    gc.set_threshold(young, previous[1], previous[2])
    return previous


class IngestSetupError(RuntimeError):
    """The database or the calibration files are not ready for ingest (one line)."""


WARM_UP_BLOCKS = 12  # 1 s blocks: past the longest estimator window (10 s), so that every kernel has run
WARM_UP_RATE_HZ = 200.0
WARM_UP_SPEED_MPS = 30.0


def warm_up_estimators(calibrations: Calibrations) -> float:
    """Run every vehicle class's estimators over a few seconds of noise; returns the seconds taken.

    Some estimator kernels are compiled by numba on their first call in a process (a few seconds
    of CPU), and building the first estimators fills caches. Done here, before any frame is taken,
    this start-up cost does not land on the latency of the first vehicles' estimates.
    """
    started = time.perf_counter()
    rng = np.random.default_rng(0)
    channels = [f"{body}.{quantity}" for body in ("w1", "w2", "w3", "w4", "b1", "b2", "c") for quantity in ("ay", "wz")]
    n = int(WARM_UP_RATE_HZ)
    for name, params in VEHICLE_CLASSES.items():
        estimators = VehicleEstimators(params, calibrations.for_class(name), production_specs())
        for second in range(WARM_UP_BLOCKS):
            block = {channel: rng.normal(0.0, 0.05, n) for channel in channels}
            estimators.push(SampleBlock(float(second), WARM_UP_RATE_HZ, WARM_UP_SPEED_MPS, block))
    health.compile_kernels()  # the sensor-health monitor's kernels, likewise
    return time.perf_counter() - started


def build_ingest(settings: Settings, engine: Engine, transport: Transport, key_expr: str, *,
                 latency_log: Path | None = None) -> IngestService:
    """The ingest service on a migrated database; ``latency_log`` is for load tests (see IngestService)."""
    single_threaded_blas()
    if migrate.current_revision(engine) != migrate.head_revision():
        raise IngestSetupError("database schema is not at the head: run 'adhesion db upgrade' first")
    sessions = session_factory(engine)
    with sessions() as session:
        lines = network_store.load_lines(session)
        segments = SegmentIndex.load(session)
    matcher = MapMatcher(lines, settings.map_match_max_offset_m) if lines else None
    try:
        calibrations = Calibrations.from_paths(settings.calibration_paths)
    except CalibrationFileError as exc:
        raise IngestSetupError(str(exc)) from None
    streams = None
    if settings.estimator_processes:  # each child warms its own estimators up
        try:
            streams = StreamProcesses(settings.estimator_processes, matcher, calibrations)
        except RuntimeError as exc:  # a child did not start
            raise IngestSetupError(str(exc)) from None
    else:
        log.info("estimators warmed up in %.1f s", warm_up_estimators(calibrations))
    sink = IngestSink(sessions, matcher=matcher, segments=segments, calibrations=calibrations, specs=production_specs(),
                      zone=settings.zone, low_threshold=settings.low_adhesion_threshold, streams=streams)
    return IngestService(transport, sink, key_expr=key_expr, latency_log=latency_log)


def readiness(service: IngestService) -> list[str]:
    """Reasons the live path is degraded (empty: frames are arriving)."""
    last = service.metrics.last_frame_monotonic
    if last is None:
        return ["no frames received yet"]
    age = time.monotonic() - last
    return [f"no frames for {age:.0f} s"] if age > NO_FRAMES_AFTER_S else []
