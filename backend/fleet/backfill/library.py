"""The template library: real estimator output on short simulated runs, keyed by condition.

Each template is one run of the simulator (one vehicle class, a fixed target speed, a uniform
railhead μ) cut into frames and pushed through the same per-vehicle pipeline as replay
(:class:`backend.pipeline.vehicle_stream.VehicleStream`). What is kept per second is the
estimators' error, as ``ln(estimate) - ln(true μ)``, for the fused μ and the model-based,
direct and multiple-model estimators, with the fused confidence: a backfilled second at true μ
takes the error of a template second at the nearest μ level and speed (docs/backfill.md).

The library is cached on disk under a name that hashes everything it depends on (the spec, the
calibrations, and the source of the simulator, estimators and pipeline), so a second backfill
starts at once and a code or calibration change rebuilds it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import uuid
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import numpy.typing as npt

import backend
import estimator

ESTIMATOR_COLUMNS = ("model", "direct", "mm")  # the estimators the estimates and passes tables keep
WARMUP_S = 10  # seconds dropped at the start of each template run (estimator windows filling)
TEMPLATE_LINES = ("BAG2", "BBM", "CBR2", "CNN", "ALC2")  # demo lines long enough for the fastest run
LIBRARY_VERSION = 1


@dataclass(frozen=True)
class LibrarySpec:
    """Which runs make the library.

    Attributes
    ----------
    vehicle_classes : tuple of str
    speeds_kmh : tuple of float
        Target speeds of the runs [km/h] (a backfilled second uses the nearest).
    mu_levels : tuple of float
        Uniform railhead μ of the runs [-]: wet/leaf lows to dry rail.
    run_s : float
        Length of each run [s] (before dropping ``WARMUP_S``).
    integrator_rate_hz : float
        Simulator rate [Hz]; 400 is the simulator's fleet/batch setting (statistics within 0.5 %
        of the 1 kHz reference off the flange, 2.7× faster), so the first build fits the budget.
    seed : int
    """

    vehicle_classes: tuple[str, ...] = ("mbv1", "mk3-bt10")
    speeds_kmh: tuple[float, ...] = (50.0, 90.0, 130.0)
    mu_levels: tuple[float, ...] = (0.03, 0.05, 0.08, 0.12, 0.18, 0.26, 0.38)
    run_s: float = 100.0
    integrator_rate_hz: float = 400.0
    seed: int = 20_000


@dataclass(frozen=True, eq=False)
class TemplateLibrary:
    """Per-second estimator errors, indexed ``[class, speed, μ level, second]``.

    ``log_error[name]`` is ``ln(estimate / true μ)`` (NaN where the estimator gave nothing);
    ``"mu"`` is the fused estimate. ``confidence`` is the fused confidence (0…1).
    """

    spec: LibrarySpec
    calibration_ids: tuple[str, ...]
    log_error: dict[str, npt.NDArray[np.float32]]
    confidence: npt.NDArray[np.float32]

    @property
    def seconds(self) -> int:
        return int(self.confidence.shape[-1])

    def class_index(self, vehicle_class: str) -> int:
        return self.spec.vehicle_classes.index(vehicle_class)

    def save(self, path: Path) -> None:
        tmp = path.with_name(path.name + f".{os.getpid()}.partial")
        with tmp.open("wb") as handle:
            np.savez(handle, confidence=self.confidence, calibration_ids=np.array(self.calibration_ids),
                     spec=np.array(json.dumps(dataclasses.asdict(self.spec))),
                     **{f"log_error_{k}": v for k, v in self.log_error.items()})
        tmp.replace(path)  # atomic: a concurrent or interrupted build never leaves half a file

    @classmethod
    def load(cls, path: Path) -> TemplateLibrary:
        with np.load(path) as data:
            spec_fields = json.loads(str(data["spec"]))
            spec = LibrarySpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec_fields.items()})
            errors = {k.removeprefix("log_error_"): data[k] for k in data.files if k.startswith("log_error_")}
            return cls(spec, tuple(str(c) for c in data["calibration_ids"]), errors, data["confidence"])


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/adhesion/backfill`` (``~/.cache/adhesion/backfill``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "adhesion" / "backfill"


def library_key(spec: LibrarySpec, calibration_ids: tuple[str, ...]) -> str:
    """A hash of everything the templates depend on: spec, calibrations, and the code that makes them."""
    digest = hashlib.sha256(json.dumps([LIBRARY_VERSION, dataclasses.asdict(spec), calibration_ids]).encode())
    roots = [Path(estimator.__file__).parent, Path(backend.__file__).parent / "pipeline", Path(backend.__file__).parent / "simulate",
             Path(backend.__file__).parent / "codec.py", Path(__file__)]
    for root in roots:
        for source in sorted(root.rglob("*.py")) if root.is_dir() else [root]:
            digest.update(str(source.relative_to(root.parent)).encode())
            digest.update(source.read_bytes())
    return digest.hexdigest()[:20]


def calibration_ids(spec: LibrarySpec, calibration_files: tuple[str, ...] = ()) -> tuple[str, ...]:
    from backend.pipeline.calibrations import Calibrations

    calibrations = Calibrations.from_paths([Path(f) for f in calibration_files])
    return tuple((c.calibration_id if c else "uncalibrated") for c in map(calibrations.for_class, spec.vehicle_classes))


def cache_path(spec: LibrarySpec, cache_dir: Path, calibration_files: tuple[str, ...] = ()) -> Path:
    return cache_dir / f"templates-{library_key(spec, calibration_ids(spec, calibration_files))}.npz"


def load_or_build(spec: LibrarySpec, cache_dir: Path, calibration_files: tuple[str, ...] = (), *, workers: int | None = None,
                  progress: Callable[[int, int], None] | None = None) -> tuple[TemplateLibrary, bool]:
    """The cached library for ``spec``, or a new one built (and cached); returns (library, was cached).

    ``calibration_files`` replace the shipped calibrations, as ``ADHESION_CALIBRATION`` does.
    """
    path = cache_path(spec, cache_dir, calibration_files)
    if path.is_file():
        try:
            return TemplateLibrary.load(path), True
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a damaged cache file is rebuilt
    library = build(spec, calibration_files, workers=workers, progress=progress)
    cache_dir.mkdir(parents=True, exist_ok=True)
    library.save(path)
    return library, False


def build(spec: LibrarySpec, calibration_files: tuple[str, ...] = (), *, workers: int | None = None, progress: Callable[[int, int], None] | None = None) -> TemplateLibrary:
    """Simulate and estimate every run of ``spec`` on a process pool (one run per task)."""
    tasks = [(c, s, m) for c in range(len(spec.vehicle_classes)) for s in range(len(spec.speeds_kmh)) for m in range(len(spec.mu_levels))]
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(tasks)))
    results: dict[tuple[int, int, int], tuple[dict[str, np.ndarray], np.ndarray, str]] = {}
    if n_workers == 1:
        for done, task in enumerate(tasks, 1):
            results[task] = _template_run(spec, calibration_files, *task)
            if progress:
                progress(done, len(tasks))
    else:
        with ProcessPoolExecutor(n_workers) as pool:
            futures = {task: pool.submit(_template_run, spec, calibration_files, *task) for task in tasks}
            for done, (task, future) in enumerate(futures.items(), 1):
                results[task] = future.result()
                if progress:
                    progress(done, len(tasks))
    length = min(conf.size for _, conf, _ in results.values())
    shape = (len(spec.vehicle_classes), len(spec.speeds_kmh), len(spec.mu_levels), length)
    errors = {name: np.full(shape, np.nan, dtype=np.float32) for name in ("mu", *ESTIMATOR_COLUMNS)}
    confidence = np.zeros(shape, dtype=np.float32)
    calibration_ids = [""] * len(spec.vehicle_classes)
    for (c, s, m), (err, conf, calibration_id) in results.items():
        for name in errors:
            errors[name][c, s, m] = err[name][:length]
        confidence[c, s, m] = conf[:length]
        calibration_ids[c] = calibration_id
    return TemplateLibrary(spec, tuple(calibration_ids), errors, confidence)


def _template_run(spec: LibrarySpec, calibration_files: tuple[str, ...], class_index: int, speed_index: int, mu_index: int) -> tuple[dict[str, np.ndarray], np.ndarray, str]:
    """One run through simulator → frames → VehicleStream; per-second log errors and confidence."""
    from backend.network.files import read_network_file
    from backend.pipeline.calibrations import Calibrations
    from backend.pipeline.estimators import production_specs
    from backend.pipeline.vehicle_stream import VehicleStream
    from backend.simulate.frames import OnBoardUnit, frames_from_run
    from backend.simulate.line_speeds import speed_profile
    from backend.simulate.route import build_route
    from estimator.estimation.vehicle import VehicleEstimators
    from estimator.simulation.run import RouteInput, RunSpec, simulate_run
    from estimator.vehicles import VEHICLE_CLASSES

    vehicle_class = spec.vehicle_classes[class_index]
    speed_kmh, mu = spec.speeds_kmh[speed_index], spec.mu_levels[mu_index]
    run_index = (class_index * len(spec.speeds_kmh) + speed_index) * len(spec.mu_levels) + mu_index
    lines = {line.line_id: line for line in read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines}
    # Different stretches of the demo lines, so templates meet different curves.
    line = lines[TEMPLATE_LINES[run_index % len(TEMPLATE_LINES)]]
    part = line.parts[0]
    need = speed_kmh / 3.6 * spec.run_s + 400.0
    room = max(part.to_m - part.from_m - need - 600.0, 1.0)
    start = part.from_m + 300.0 + (run_index * 1_733.0) % room
    route = build_route(line, start, start + need)
    speeds = speed_profile(line.line_id)
    run_spec = RunSpec(vehicle_class=vehicle_class, length_m=min(route.length_m - 50.0, speed_kmh / 3.6 * spec.run_s), speed_kmh=speed_kmh,
                       mu_default=mu, irregularity="high", sensor_grade="mems", seed=spec.seed + run_index,
                       integrator_rate_hz=spec.integrator_rate_hz)
    run = simulate_run(run_spec, RouteInput(route.s_m, route.x_m, route.y_m, lambda s: speeds.at(route.chainage_at(s))))
    calibration = Calibrations.from_paths([Path(f) for f in calibration_files]).for_class(vehicle_class)
    estimators = VehicleEstimators(VEHICLE_CLASSES[vehicle_class], calibration, production_specs())
    stream = VehicleStream("templates", f"t{run_index}", estimators, None)
    records = []
    for frame in frames_from_run(run, route, OnBoardUnit("templates", f"t{run_index}", vehicle_class, str(uuid.uuid4())), 0):
        records.extend(stream.push(frame))
    records = records[WARMUP_S:]
    log_mu = math.log(mu)

    def log_error(values: list[float]) -> np.ndarray:
        array = np.array(values, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (np.where(array > 0, np.log(np.where(array > 0, array, 1.0)), np.nan) - log_mu).astype(np.float32)

    errors = {"mu": log_error([r.mu for r in records])}
    for name in ESTIMATOR_COLUMNS:
        errors[name] = log_error([r.per_estimator.get(name, math.nan) for r in records])
    confidence = np.array([r.confidence for r in records], dtype=np.float32)
    return errors, confidence, estimators.calibration_id
