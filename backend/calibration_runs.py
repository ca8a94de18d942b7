"""Simulated calibration runs: recordings at known μ over a range of speeds and curvatures, and their manifest.

Used to build the calibration the project ships (``python -m backend.data.build_calibration``)
and by the accuracy report, which calibrates each simulator assumption with its own runs.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from backend.network.geodesy import cumulative_length_m, destination
from backend.network.model import LinePart, TrackLine
from backend.simulate.recorder import SimulationRequest, simulate_to_files

DEFAULT_MUS = (0.56, 0.30, 0.15, 0.09, 0.072, 0.05, 0.038, 0.025)
DEFAULT_SPEEDS_KMH = (60.0, 100.0, 140.0, 180.0, 200.0)
#: Track curvatures of the calibration runs [1/m]: straight, and the range of the gentle curves
#: service lines have (R 5, 3.5 and 2 km; the accuracy report's test curves are R 2–5 km). In a
#: curve the steady curving forces use part of the adhesion, so every statistic reads a lower μ
#: there than on straight track (docs/estimators/curvature.md); the calibration needs to see it.
DEFAULT_CURVATURES_1PM = (0.0, 1.0 / 5000.0, 1.0 / 3500.0, 1.0 / 2000.0)
CALIBRATION_START = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)


def calibration_line(length_m: float = 12_000.0, line_id: str = "CAL") -> TrackLine:
    """A straight calibration line (near Banbury; the place only sets the GNSS coordinates)."""
    points = [destination(-1.34, 52.06, 20.0, d) for d in np.arange(0.0, length_m + 500.0, 500.0)]
    lon = np.array([p[0] for p in points])
    lat = np.array([p[1] for p in points])
    return TrackLine(line_id, "calibration line", (LinePart(lon, lat, cumulative_length_m(lon, lat)),))


def curved_calibration_line(curvature_1pm: float, length_m: float = 12_000.0, line_id: str = "CALC") -> TrackLine:
    """A calibration line of constant curvature ``curvature_1pm`` [1/m] (signed: > 0 turns right).

    A vertex every 25 m, as the network's imported lines have; the simulator derives the design
    cant from the curvature (estimator/track/geometry.py). 200 m of straight lead-in, so the run
    starts (at 100 m) on straight track and enters the curve as a service train does.
    """
    if curvature_1pm == 0.0:
        return calibration_line(length_m, line_id)
    heading, points = 20.0, [(-1.34, 52.06)]
    for d in np.arange(25.0, length_m + 500.0, 25.0):
        if d > 200.0:
            heading += float(np.degrees(25.0 * curvature_1pm))
        points.append(destination(*points[-1], heading, 25.0))
    lon = np.array([p[0] for p in points])
    lat = np.array([p[1] for p in points])
    return TrackLine(line_id, "curved calibration line", (LinePart(lon, lat, cumulative_length_m(lon, lat)),))


def simulate_calibration_runs(
    vehicle_class: str,
    folder: Path,
    *,
    mus: Sequence[float] = DEFAULT_MUS,
    speeds_kmh: Sequence[float] = DEFAULT_SPEEDS_KMH,
    seeds: Sequence[int] = (101,),
    duration_s: float = 60.0,
    slope_factor: float | None = None,
    slope_exponent: float | None = None,
    sensor_grade: str = "mems",
    irregularities: Sequence[str] = ("high", "low"),
    curvatures_1pm: Sequence[float] = DEFAULT_CURVATURES_1PM,
) -> Path:
    """Write one recording per (μ, speed, seed, track quality, curvature) into ``folder``; returns the manifest.

    Both track qualities are calibrated by default: the statistics depend on the track's
    excitation, and a real network has good and poor track side by side. Curved runs alternate
    left- and right-hand curves (the estimators use the magnitude; a gyro bias adds to one and
    subtracts from the other). The manifest records each run's curvature; the fit uses the
    curvature the estimators measure, as in service. ``slope_factor`` (a constant) or
    ``slope_exponent`` (the rule (μ0/0.30)^p) is the simulator's low-adhesion creep-slope
    assumption (estimator/contact/polach.py); neither: the default μ0/0.30.
    """
    if slope_factor is not None and slope_exponent is not None:
        raise ValueError("give slope_factor or slope_exponent, not both")
    folder.mkdir(parents=True, exist_ok=True)
    length_m = max(speeds_kmh) / 3.6 * duration_s + 400.0
    runs = []
    combinations = [(mu, speed, seed, quality, kappa) for kappa in curvatures_1pm for mu in mus for speed in speeds_kmh
                    for seed in seeds for quality in irregularities]
    lines: dict[float, TrackLine] = {}
    for index, (mu, speed, seed, irregularity, kappa) in enumerate(combinations):
        signed = -kappa if index % 2 and kappa else kappa  # (never -0.0: straight runs keep one name)
        line = lines.get(signed)
        if line is None:
            line = lines[signed] = curved_calibration_line(signed, length_m)
        name = f"{vehicle_class}-mu{mu:.3f}-v{speed:.0f}-s{seed}-{irregularity}-k{signed * 1e6:+.0f}.msgpack"
        length = speed / 3.6 * duration_s
        request = SimulationRequest(
            vehicle_class=vehicle_class, line_id=line.line_id, from_m=100.0, to_m=100.0 + length,
            speed_kmh=speed, mu_default=mu, mu_patches=(), seed=seed, irregularity=irregularity,
            sensor_grade=sensor_grade, slope_factor=slope_factor, slope_exponent=slope_exponent, fleet="calibration",
            vehicle_id=f"{vehicle_class}-cal", leading_end="A", dtype="f4", start=CALIBRATION_START,
        )
        simulate_to_files(request, line, folder / name)
        runs.append({"file": name, "mu": mu, "curvature_1pm": signed})
    manifest = folder / "manifest.json"
    manifest.write_text(json.dumps({"vehicle_class": vehicle_class, "runs": runs}, indent=1) + "\n", encoding="utf-8")
    return manifest
