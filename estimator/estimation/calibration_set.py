"""A vehicle class's calibration: one table and one residual σ per estimator, with a stable id.

Serialised as JSON (``adhesion calibrate`` writes it; the project ships one per vehicle class).
The id is derived from the content, so estimates stored with a ``calibration_id`` can be traced
to exactly the tables that produced them and reprocessed after a recalibration.
"""

from __future__ import annotations

import bisect
import functools
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimator.estimation.calibration import CalibrationError, CalibrationTable

FORMAT = "adhesion.calibration/1"


@dataclass(frozen=True)
class CurveMap:
    """On curves of one curvature level, at one speed: straight-track μ → true μ, and how far to trust it.

    The second stage of a curvature-aware calibration (docs/estimators/curvature.md). The
    estimator looks its statistic up in the straight-track table as always (μ_s, speed handled
    there); on curved calibration runs at known μ_j, the median μ_s was ``straight_mu[j]``. In
    service, μ_s is mapped back by interpolating ln μ between those points (clamped at the ends,
    like the table):

        ln μ = interp(ln μ_s; ln straight_mu, ln mu)

    ``conditional`` holds the residual bands after the mapping, as
    :attr:`EstimatorCalibration.conditional` does on straight track. One map per curvature
    level and calibrated speed: the curve's effect grows with the cant deficiency (∝ V² κ), so
    a map pooled over speeds over-corrects slow trains and under-corrects fast ones.
    """

    curvature_1pm: float  # |κ| of this level [1/m]
    speed_mps: float  # median speed of the seconds it was fitted on [m/s]
    mu: tuple[float, ...]  # true μ levels, increasing
    straight_mu: tuple[float, ...]  # median straight-table μ at each level, strictly increasing
    sigma_ln: float
    conditional: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        m, y = np.asarray(self.mu), np.asarray(self.straight_mu)
        if m.size < 2 or m.size != y.size or np.any(np.diff(m) <= 0) or np.any(np.diff(y) <= 0) or np.any(y <= 0) or m[0] <= 0:
            raise CalibrationError("a curve map needs two or more increasing μ levels with increasing straight-track μ")
        if not (self.curvature_1pm > 0 and self.sigma_ln > 0 and self.speed_mps > 0):
            raise CalibrationError("a curve map needs a positive curvature, speed and σ")
        # correction() runs per estimator and second on curves: the logs once, plain floats
        object.__setattr__(self, "_log_x", tuple(float(v) for v in np.log(y)))
        object.__setattr__(self, "_log_y", tuple(float(v) for v in np.log(m)))
        object.__setattr__(self, "_bands", _Bands(self.conditional))

    def remap(self, mu_straight: float) -> float:
        """μ for a straight-table μ_s: ln μ interpolated linearly in ln μ_s, the end values beyond."""
        xs, ys, x = self._log_x, self._log_y, math.log(mu_straight)  # type: ignore[attr-defined]
        if not x > xs[0]:
            return math.exp(ys[0])
        if not x < xs[-1]:
            return math.exp(ys[-1])
        j = bisect.bisect_right(xs, x) - 1
        return math.exp(ys[j] + (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j]) * (x - xs[j]))

    def correction(self, mu_straight: float) -> tuple[float, float]:
        """(ln μ − ln μ_s, σ of ln μ) for a straight-table estimate on this curvature level."""
        mu = self.remap(mu_straight)
        bias, sigma = self._bands.at(mu, self.sigma_ln)  # type: ignore[attr-defined]
        return math.log(mu / mu_straight) + bias, sigma

    def to_json(self) -> dict[str, Any]:
        return {"curvature_1pm": self.curvature_1pm, "speed_mps": self.speed_mps, "mu": list(self.mu), "straight_mu": list(self.straight_mu),
                "sigma_ln": self.sigma_ln, "conditional": [list(c) for c in self.conditional]}

    @classmethod
    def from_json(cls, data: Any) -> CurveMap:
        try:
            return cls(float(data["curvature_1pm"]), float(data["speed_mps"]), tuple(float(m) for m in data["mu"]),
                       tuple(float(m) for m in data["straight_mu"]), float(data["sigma_ln"]),
                       _conditional_from_json(data.get("conditional", [])))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise CalibrationError(f"malformed curve map: {exc}") from None


class _Bands:
    """Conditional residual bands ``(μ level, bias ln, σ ln)``, looked up by the level nearest μ in ln μ."""

    __slots__ = ("rows", "levels", "increasing")

    def __init__(self, rows: tuple[tuple[float, float, float], ...]) -> None:
        self.rows = rows
        self.levels = [row[0] for row in rows]
        self.increasing = all(a < b for a, b in zip(self.levels, self.levels[1:]))

    def at(self, mu: float, fallback: float) -> tuple[float, float]:
        """(bias, σ) of the band nearest ``mu`` (the first of two as near); no bands or no μ: (0, ``fallback``)."""
        rows = self.rows
        if not rows or not math.isfinite(mu) or mu <= 0:
            return 0.0, fallback
        if not self.increasing:
            _, bias, sigma = min(rows, key=lambda c: abs(math.log(c[0] / mu)))
            return bias, sigma
        # Along increasing levels |ln(level / μ)| falls, then rises (division and log are monotonic
        # in floating point too): the nearest level is one of the two either side of μ. This runs
        # per estimator and second, several times; a min() over every band was 8 calls each.
        levels = self.levels
        j = bisect.bisect_left(levels, mu)
        if j == len(rows) or (j > 0 and abs(math.log(levels[j - 1] / mu)) <= abs(math.log(levels[j] / mu))):
            j -= 1
        _, bias, sigma = rows[j]
        return bias, sigma


def _conditional_from_json(rows: Any) -> tuple[tuple[float, float, float], ...]:
    try:
        conditional = tuple((float(m), float(b), float(sg)) for m, b, sg in rows)
    except (TypeError, ValueError):
        raise CalibrationError("malformed conditional residuals") from None
    if any(not (m > 0 and sg > 0 and math.isfinite(b)) for m, b, sg in conditional):
        raise CalibrationError("conditional residuals need positive μ and σ")
    return conditional


def _at_speed(maps: list[CurveMap], mu: float, speed_mps: float) -> tuple[float, float]:
    """One curvature level's correction at ``speed_mps`` (``maps`` by increasing speed)."""
    if not math.isfinite(speed_mps) or speed_mps <= maps[0].speed_mps:
        return maps[0].correction(mu)
    for slow, fast in zip(maps, maps[1:]):
        if speed_mps <= fast.speed_mps:
            w = (speed_mps - slow.speed_mps) / (fast.speed_mps - slow.speed_mps)
            (b0, s0), (b1, s1) = slow.correction(mu), fast.correction(mu)
            return b0 + w * (b1 - b0), s0 + w * (s1 - s0)
    return maps[-1].correction(mu)


@dataclass(frozen=True)
class EstimatorCalibration:
    """How one estimator's statistic maps to μ, and how far to trust the result.

    ``conditional`` holds, for bands of the estimator's *own* μ (centred on the table's μ
    levels), the median and robust σ of ln(μ_true / μ_estimated) over the calibration data:
    how far the truth lies from what the estimator says when it says that. An estimator that is
    precise on dry rail but cannot tell low from very low gets a small σ near 0.3 and a large one
    near 0.05, so fusion trusts it where it is good.
    """

    table: CalibrationTable
    sigma_ln: float  # robust σ of ln μ residuals over the calibration data
    n_points: int
    conditional: tuple[tuple[float, float, float], ...] = ()  # (μ level, bias ln, σ ln)
    curves: tuple[CurveMap, ...] = ()  # by curvature, then speed; empty: calibrated on straight track only

    def __post_init__(self) -> None:
        levels = sorted({c.curvature_1pm for c in self.curves})
        by_level = tuple((k, [c for c in sorted(self.curves, key=lambda c: c.speed_mps) if c.curvature_1pm == k]) for k in levels)
        object.__setattr__(self, "_levels", by_level)  # correction() runs per estimator and second
        object.__setattr__(self, "_bands", _Bands(self.conditional))

    def correction(self, mu: float, curvature_1pm: float = 0.0, speed_mps: float = math.nan) -> tuple[float, float]:
        """(bias of ln μ, σ of ln μ) for an estimate ``mu`` at ``speed_mps`` on track of curvature ``curvature_1pm``.

        Straight track (κ = 0: the measured curvature is within the gyro-bias dead band,
        :mod:`estimator.estimation.curvature`), no curve maps or unknown curvature: the nearest
        μ band's straight correction, else global. On a curve, each curvature level's correction
        is that of its two calibrated speeds around ``speed_mps`` interpolated linearly (the end
        speeds' beyond; speed unknown: the slowest map's, the mildest correction), and the levels
        (straight being level 0) are interpolated linearly in |κ|; beyond the sharpest, its own.
        Both ln μ and σ are interpolated.
        """
        straight = self._bands.at(mu, self.sigma_ln)  # type: ignore[attr-defined]
        kappa = abs(curvature_1pm)
        if not self.curves or not math.isfinite(kappa) or kappa == 0.0 or not math.isfinite(mu) or mu <= 0:
            return straight
        levels = self._levels  # type: ignore[attr-defined]
        above = next((i for i, (k, _) in enumerate(levels) if kappa <= k), None)
        if above is None:  # sharper than the sharpest level
            return _at_speed(levels[-1][1], mu, speed_mps)
        k1, (b1, s1) = levels[above][0], _at_speed(levels[above][1], mu, speed_mps)
        k0, (b0, s0) = (0.0, straight) if above == 0 else (levels[above - 1][0], _at_speed(levels[above - 1][1], mu, speed_mps))
        w = (kappa - k0) / (k1 - k0)
        return b0 + w * (b1 - b0), s0 + w * (s1 - s0)

    def to_json(self) -> dict[str, Any]:
        out = {"table": self.table.to_json(), "sigma_ln": self.sigma_ln, "n_points": self.n_points,
               "conditional": [list(c) for c in self.conditional]}
        if self.curves:  # absent on straight-only calibrations, so their ids are unchanged
            out["curves"] = [c.to_json() for c in self.curves]
        return out

    @classmethod
    def from_json(cls, data: Any) -> EstimatorCalibration:
        try:
            sigma = float(data["sigma_ln"])
            n = int(data["n_points"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"malformed estimator calibration: {exc}") from None
        if not sigma > 0:
            raise CalibrationError("sigma_ln must be positive")
        conditional = _conditional_from_json(data.get("conditional", []))
        curves = data.get("curves", [])
        if not isinstance(curves, list):
            raise CalibrationError("curves must be a list of curve maps")
        maps = tuple(sorted((CurveMap.from_json(c) for c in curves), key=lambda c: (c.curvature_1pm, c.speed_mps)))
        return cls(CalibrationTable.from_json(data.get("table")), sigma, n, conditional, maps)


@dataclass(frozen=True)
class CalibrationSet:
    vehicle_class: str
    estimators: dict[str, EstimatorCalibration]
    notes: tuple[str, ...] = field(default_factory=tuple)  # e.g. estimators left uncalibrated, and why
    source: str = ""

    @functools.cached_property
    def calibration_id(self) -> str:
        """``<class>-<12 hex digits>``: a SHA-256 of the tables. Computed once (a set's tables are
        not changed after it is made): every vehicle's estimators ask for it when they start."""
        body = json.dumps({k: v.to_json() for k, v in sorted(self.estimators.items())}, sort_keys=True)
        return f"{self.vehicle_class}-{hashlib.sha256(body.encode()).hexdigest()[:12]}"

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "calibration_id": self.calibration_id,
            "vehicle_class": self.vehicle_class,
            "source": self.source,
            "notes": list(self.notes),
            "estimators": {k: v.to_json() for k, v in sorted(self.estimators.items())},
        }

    @classmethod
    def from_json(cls, data: Any) -> CalibrationSet:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise CalibrationError(f"not a calibration file (expected format {FORMAT!r})")
        vehicle_class = data.get("vehicle_class")
        estimators = data.get("estimators")
        if not isinstance(vehicle_class, str) or not isinstance(estimators, dict):
            raise CalibrationError("a calibration needs vehicle_class and estimators")
        result = cls(
            vehicle_class,
            {str(name): EstimatorCalibration.from_json(value) for name, value in estimators.items()},
            tuple(str(n) for n in data.get("notes", [])),
            str(data.get("source", "")),
        )
        stated = data.get("calibration_id")
        if stated is not None and stated != result.calibration_id:
            raise CalibrationError(f"calibration_id {stated!r} does not match the tables (edited by hand?)")
        return result
