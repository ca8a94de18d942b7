"""``adhesion calibrate MANIFEST.json --out CAL.json``: fit every estimator from runs at known μ."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from backend.codec import Rejection, decode_frame
from backend.pipeline.vehicle_stream import VehicleStream
from backend.recording import iter_recording
from estimator.estimation.calibration_set import CalibrationSet
from estimator.estimation.fit import Sample, fit_all
from estimator.estimation.vehicle import EstimatorSpec, VehicleEstimators
from estimator.vehicles import VEHICLE_CLASSES


class ManifestError(ValueError):
    """A calibration manifest that cannot be used (one line)."""


@dataclass(frozen=True, slots=True)
class CalibrationRun:
    path: Path
    mu: float


@dataclass(frozen=True, slots=True)
class Manifest:
    vehicle_class: str
    runs: tuple[CalibrationRun, ...]


def read_manifest(path: str | Path) -> Manifest:
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"{path}: no such manifest")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):  # RecursionError: nested too deeply
        raise ManifestError(f"{path}: not a JSON manifest") from None
    if not isinstance(data, dict):
        raise ManifestError(f"{path}: a manifest is an object with vehicle_class and runs")
    vehicle_class = data.get("vehicle_class")
    if vehicle_class not in VEHICLE_CLASSES:
        raise ManifestError(f"{path}: unknown vehicle_class {vehicle_class!r}; known: {', '.join(VEHICLE_CLASSES)}")
    runs = data.get("runs")
    if not isinstance(runs, list) or not runs:
        raise ManifestError(f"{path}: runs must be a non-empty list of {{\"file\", \"mu\"}}")
    parsed = []
    for index, run in enumerate(runs):
        if not isinstance(run, dict) or not isinstance(run.get("file"), str):
            raise ManifestError(f"{path}: run {index} needs a file")
        mu = run.get("mu")
        if isinstance(mu, bool) or not isinstance(mu, (int, float)) or not (0.005 <= mu <= 1.0) or not math.isfinite(mu):
            raise ManifestError(f"{path}: run {index} needs mu between 0.005 and 1")
        file = (path.parent / run["file"]).resolve()
        if not file.is_file():
            raise ManifestError(f"{path}: run {index}: no such recording {run['file']}")
        parsed.append(CalibrationRun(file, float(mu)))
    return Manifest(vehicle_class, tuple(parsed))


def run_statistics(run: CalibrationRun, vehicle_class: str, specs: tuple[EstimatorSpec, ...]) -> dict[str, list[Sample]]:
    """Every estimator's per-second statistic over one run (uncalibrated estimators)."""
    samples: dict[str, list[Sample]] = defaultdict(list)
    streams: dict[tuple[str, str], VehicleStream] = {}
    vehicle = VEHICLE_CLASSES[vehicle_class]
    for payload in iter_recording(run.path):
        frame = decode_frame(payload, key=None, vehicle_classes=VEHICLE_CLASSES, now_ns=2**63 - 1)
        if isinstance(frame, Rejection):
            continue
        if frame.vehicle_class != vehicle_class:
            raise ManifestError(f"{run.path.name}: frames of {frame.vehicle_class}, the manifest is for {vehicle_class}")
        stream = streams.get(frame.vehicle)
        if stream is None:
            stream = streams[frame.vehicle] = VehicleStream(frame.fleet, frame.vehicle_id, VehicleEstimators(vehicle, None, specs), None)
        stream.push(frame)
        for name, indications in stream.estimators.latest.items():
            for ind in indications:
                if math.isfinite(ind.statistic) and math.isfinite(ind.speed_mps):
                    # the curvature the vehicle measured under this window (the calibration's curvature axis)
                    kappa = stream.estimators.curvature_at(ind.time_s, stream.estimators.window_of(name))
                    samples[name].append(Sample(ind.statistic, ind.speed_mps, run.mu, kappa))
    return samples


def calibrate(manifest: Manifest, specs: tuple[EstimatorSpec, ...], source: str) -> CalibrationSet:
    pooled: dict[str, list[Sample]] = {spec.name: [] for spec in specs}
    for run in manifest.runs:
        for name, samples in run_statistics(run, manifest.vehicle_class, specs).items():
            pooled[name].extend(samples)
    fitted, notes = fit_all(pooled)
    if not fitted:
        raise ManifestError("no estimator could be calibrated from these runs: " + "; ".join(notes))
    return CalibrationSet(manifest.vehicle_class, fitted, tuple(notes), source)
