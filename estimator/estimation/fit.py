"""Fitting calibration tables from estimator statistics measured on runs at known μ."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from estimator.estimation.calibration import CalibrationError, CalibrationTable
from estimator.estimation.calibration_set import EstimatorCalibration

SPEED_BIN_MPS = 5.0
MIN_POINTS_PER_CELL = 5
SIGMA_FLOOR = 0.05
MIN_LOG_SPAN = 0.1  # the statistic must change by ≥ 10 % between the lowest and highest μ
TIE_STEP = 1e-4  # ln-units added per μ level inside a pooled span
MIN_POINTS_PER_BAND = 10


@dataclass(frozen=True, slots=True)
class Sample:
    """One second of one estimator on a calibration run."""

    statistic: float
    speed_mps: float
    mu: float  # the run's known μ


def fit_estimator(samples: Iterable[Sample]) -> tuple[EstimatorCalibration | None, str | None]:
    """A table from per-second statistics: median per (speed bin, μ), then residual σ.

    Returns the calibration, or None and the reason the statistic cannot be calibrated
    (too little data, or not monotonic in μ at any speed).
    """
    cells: dict[tuple[float, float], list[float]] = defaultdict(list)
    bin_speeds: dict[float, list[float]] = defaultdict(list)
    points = [s for s in samples if math.isfinite(s.statistic) and s.statistic > 0 and s.speed_mps > 0]
    for s in points:
        speed_bin = round(s.speed_mps / SPEED_BIN_MPS) * SPEED_BIN_MPS
        cells[(speed_bin, s.mu)].append(s.statistic)
        bin_speeds[speed_bin].append(s.speed_mps)
    mus = sorted({mu for _, mu in cells})
    if len(mus) < 2:
        return None, "needs runs at two or more μ levels"
    rows: list[tuple[float, list[float]]] = []
    for speed_bin in sorted(bin_speeds):
        if all(len(cells.get((speed_bin, mu), [])) >= MIN_POINTS_PER_CELL for mu in mus):
            medians = [float(np.median(cells[(speed_bin, mu)])) for mu in mus]
            rows.append((float(np.median(bin_speeds[speed_bin])), medians))
    if not rows:
        return None, f"no speed has at least {MIN_POINTS_PER_CELL} seconds at every μ level"
    direction = np.sign(np.median([np.log(r[1][-1] / r[1][0]) for r in rows]))
    if direction == 0:
        return None, "the statistic does not change with μ"
    monotonic = []
    for speed, medians in rows:
        fitted = _isotonic(np.log(medians), direction)
        if abs(fitted[-1] - fitted[0]) >= MIN_LOG_SPAN:  # the ends must differ: μ identifiable at all
            monotonic.append((speed, np.exp(_strictly(fitted, direction))))
    if not monotonic:
        return None, "the statistic does not change monotonically with μ at any calibrated speed"
    table = CalibrationTable(
        np.array([r[0] for r in monotonic]), np.array(mus), np.array([r[1] for r in monotonic])
    )
    pairs = [
        (found.mu, s.mu)
        for s in points
        if table.in_speed_range(s.speed_mps) and math.isfinite((found := table.lookup(s.statistic, s.speed_mps)).mu)
    ]
    if not pairs:
        return None, "no calibration point falls inside the table's speed range"
    residual = np.array([math.log(estimate / truth) for estimate, truth in pairs])
    sigma = _robust_sigma(residual)
    return EstimatorCalibration(table, sigma, len(points), _conditional(pairs, np.array(mus), sigma)), None


def _robust_sigma(residual: np.ndarray) -> float:
    return max(1.4826 * float(np.median(np.abs(residual - np.median(residual)))), SIGMA_FLOOR)


def _conditional(pairs: list[tuple[float, float]], levels: np.ndarray, fallback: float) -> tuple[tuple[float, float, float], ...]:
    """Per band of the estimated μ (nearest table level in ln μ): median and σ of ln(true/estimate).

    The two end bands are never trusted more than the estimator as a whole (``fallback``, its
    global σ): lookups are clamped there, so every second of the calibration runs *at* the end
    level reads exactly that level and the band's in-sample spread collapses to the σ floor.
    On the test set (docs/estimators/fusion.md) that made a quality-0.2 estimator
    stuck at the dry end outweigh a good one twelve to one and miss leaf patches.
    """
    estimates = np.log([e for e, _ in pairs])
    truths = np.log([t for _, t in pairs])
    band = np.argmin(np.abs(estimates[:, None] - np.log(levels)[None, :]), axis=1)
    out = []
    for index, level in enumerate(levels):
        errors = truths[band == index] - estimates[band == index]
        if errors.size >= MIN_POINTS_PER_BAND:
            sigma = _robust_sigma(errors)
            if index in (0, levels.size - 1):
                sigma = max(sigma, fallback)
            out.append((float(level), float(np.median(errors)), sigma))
        else:
            out.append((float(level), 0.0, max(fallback, 2 * SIGMA_FLOOR)))
    return tuple(out)


def _isotonic(values: np.ndarray, direction: float) -> np.ndarray:
    """Least-squares monotonic fit (pool adjacent violators) in the given direction.

    Where the medians at neighbouring μ levels cross (the statistic cannot tell them apart at
    this speed), they are pooled: the table then maps that span to its middle instead of
    flipping between its ends.
    """
    y = list(values * direction)
    blocks = [[v, 1] for v in y]  # (mean, size)
    i = 0
    while i < len(blocks) - 1:
        if blocks[i][0] > blocks[i + 1][0]:
            total = blocks[i][0] * blocks[i][1] + blocks[i + 1][0] * blocks[i + 1][1]
            size = blocks[i][1] + blocks[i + 1][1]
            blocks[i:i + 2] = [[total / size, size]]
            i = max(i - 1, 0)
        else:
            i += 1
    out = np.concatenate([[mean] * size for mean, size in blocks])
    return out * direction


def _strictly(values: np.ndarray, direction: float) -> np.ndarray:
    """Break ties of a pooled span by a negligible ramp, so lookups stay well defined."""
    ramp = np.arange(values.size) * TIE_STEP * direction
    return values + ramp


def fit_all(samples_by_estimator: dict[str, Sequence[Sample]]) -> tuple[dict[str, EstimatorCalibration], list[str]]:
    """Fit every estimator; the notes say which could not be calibrated and why."""
    fitted: dict[str, EstimatorCalibration] = {}
    notes: list[str] = []
    for name, samples in sorted(samples_by_estimator.items()):
        try:
            calibration, reason = fit_estimator(samples)
        except CalibrationError as exc:
            calibration, reason = None, str(exc)
        if calibration is None:
            notes.append(f"{name}: not calibrated: {reason}")
        else:
            fitted[name] = calibration
    return fitted, notes
