"""Fitting calibration tables from estimator statistics measured on runs at known μ.

Two stages when the calibration runs include curves (docs/estimators/curvature.md): the table
(statistic × speed → μ) is fitted on the straight-track seconds; then, for each curvature level,
a map from the table's μ to the true μ (:class:`CurveMap`) on the seconds measured on curves of
that level. Where every second reads as straight (no curved runs, gyro biases inside the dead
band) the result is exactly the one-stage calibration.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from estimator.estimation.calibration import CalibrationError, CalibrationTable
from estimator.estimation.calibration_set import CurveMap, EstimatorCalibration

SPEED_BIN_MPS = 5.0
MIN_POINTS_PER_CELL = 5
SIGMA_FLOOR = 0.05
MIN_LOG_SPAN = 0.1  # the statistic must change by ≥ 10 % between the lowest and highest μ
TIE_STEP = 1e-4  # ln-units added per μ level inside a pooled span
MIN_POINTS_PER_BAND = 10
#: Curvature levels of the calibration [1/m]: straight, R 5, 3.5 and 2 km
#: (backend/calibration_runs.py). Each second is assigned to the level nearest its measured |κ|.
CURVATURE_LEVELS_1PM = (0.0, 1.0 / 5000.0, 1.0 / 3500.0, 1.0 / 2000.0)
#: Seconds a μ level needs on one curvature level to enter that level's map.
MIN_POINTS_PER_CURVE_CELL = 10
#: A curve map must keep low (μ < 0.09) and dry (μ ≥ 0.15) apart by this much in ln μ_s, or it
#: is not used to move values (identity map, honest σ): see :func:`fit_curve_map`.
MIN_LOW_DRY_SEPARATION_LN = 0.1
LOW_MU, DRY_MU = 0.09, 0.15


@dataclass(frozen=True, slots=True)
class Sample:
    """One second of one estimator on a calibration run."""

    statistic: float
    speed_mps: float
    mu: float  # the run's known μ
    curvature_1pm: float = 0.0  # |κ| the vehicle measured over the estimator's window (NaN: unknown, taken as straight)


def curvature_level(curvature_1pm: float, levels: Sequence[float] = CURVATURE_LEVELS_1PM) -> int:
    """Index of the calibration curvature level nearest ``|curvature_1pm|`` (0: straight, also for NaN)."""
    kappa = abs(curvature_1pm)
    if not math.isfinite(kappa):
        return 0
    return int(np.argmin([abs(kappa - level) for level in levels]))


def fit_estimator(samples: Iterable[Sample]) -> tuple[EstimatorCalibration | None, str | None]:
    """A table from per-second statistics: median per (speed bin, μ), then residual σ.

    The table and its residuals come from the straight-track seconds; seconds on curves give
    one :class:`CurveMap` per curvature level (:func:`fit_curve_map`).

    Returns the calibration, or None and the reason the statistic cannot be calibrated
    (too little data, or not monotonic in μ at any speed).
    """
    cells: dict[tuple[float, float], list[float]] = defaultdict(list)
    bin_speeds: dict[float, list[float]] = defaultdict(list)
    usable = [s for s in samples if math.isfinite(s.statistic) and s.statistic > 0 and s.speed_mps > 0]
    by_level: dict[int, list[Sample]] = defaultdict(list)
    for s in usable:
        by_level[curvature_level(s.curvature_1pm)].append(s)
    points = by_level.pop(0, [])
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
    curves = tuple(
        curve for level, level_samples in sorted(by_level.items())
        for speed_samples in _by_speed_row(table, level_samples)
        if (curve := fit_curve_map(table, speed_samples, CURVATURE_LEVELS_1PM[level])) is not None
    )
    n_points = len(points) + sum(len(v) for v in by_level.values())
    return EstimatorCalibration(table, sigma, n_points, _conditional(pairs, np.array(mus), sigma), curves), None


def _by_speed_row(table: CalibrationTable, samples: Sequence[Sample]) -> list[list[Sample]]:
    """``samples`` grouped by the table's nearest speed row (one group per row that has any)."""
    groups: dict[int, list[Sample]] = defaultdict(list)
    for s in samples:
        groups[int(np.argmin(np.abs(table.speed_mps - s.speed_mps)))].append(s)
    return [groups[row] for row in sorted(groups)]


def fit_curve_map(table: CalibrationTable, samples: Sequence[Sample], curvature_1pm: float) -> CurveMap | None:
    """The map straight-table μ → true μ on one curvature level, at one speed (None: too few seconds).

    Per known μ_j: the median of ln μ_s (the straight table's lookup) over the level's seconds;
    made increasing in μ by pooling adjacent violators (where a curve makes two μ levels read
    alike, they map to their middle), then inverted by :meth:`CurveMap.remap`. Residual bands
    as on straight track (:func:`_conditional`).

    Where the curve makes a low and a dry level read alike (closer than
    :data:`MIN_LOW_DRY_SEPARATION_LN`, e.g. the mild slope setting at 150–200 km/h on
    R 2–3.5 km), the statistic cannot tell leaves from dry rail there and inverting the pooled
    span sends every reading to one of its ends. The map is then the identity, its σ the spread
    of the straight reading on that curve: fusion still learns not to trust the estimator there,
    and low readings stay low (docs/estimators/curvature.md).
    """
    found: dict[float, list[float]] = defaultdict(list)
    for s in samples:
        if table.in_speed_range(s.speed_mps) and math.isfinite((look := table.lookup(s.statistic, s.speed_mps)).mu):
            found[s.mu].append(math.log(look.mu))
    mus = sorted(mu for mu, logs in found.items() if len(logs) >= MIN_POINTS_PER_CURVE_CELL)
    if len(mus) < 2:
        return None
    medians = np.array([float(np.median(found[mu])) for mu in mus])
    straight = np.exp(_strictly(_isotonic(medians, 1.0), 1.0))
    low = [math.log(v) for mu, v in zip(mus, straight) if mu < LOW_MU]
    dry = [math.log(v) for mu, v in zip(mus, straight) if mu >= DRY_MU]
    if low and dry and min(dry) - max(low) < MIN_LOW_DRY_SEPARATION_LN:
        straight = np.array(mus, dtype=np.float64)  # not identifiable: take the reading at face value
    speed = float(np.median([s.speed_mps for s in samples]))
    provisional = CurveMap(curvature_1pm, speed, tuple(mus), tuple(float(v) for v in straight), 1.0)
    pairs = [(provisional.remap(math.exp(x)), mu) for mu in mus for x in found[mu]]
    sigma = _robust_sigma(np.array([math.log(e / t) for e, t in pairs]))
    return CurveMap(curvature_1pm, speed, tuple(mus), provisional.straight_mu, sigma, _conditional(pairs, np.array(mus), sigma))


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
