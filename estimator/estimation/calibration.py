"""Calibration tables: an estimator's statistic → μ, per vehicle class and across speed.

A table holds, for a grid of speeds, the statistic measured at known μ (from simulated runs).
Looking up inverts it: at the given speed the statistic is interpolated between the two nearest
speed rows, then μ is interpolated in log–log between the calibrated points. Outside the
calibrated μ range the value is clamped to the end point and marked extrapolated (lower quality),
because extending a curve fitted on three points far beyond them would invent adhesion levels the
calibration never saw. Outside the speed range the estimator abstains.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt


class CalibrationError(ValueError):
    """A calibration table that cannot be used."""


@dataclass(frozen=True)
class Lookup:
    mu: float
    extrapolated: bool


@dataclass(frozen=True, eq=False)
class CalibrationTable:
    """``statistic[i, j]``: the statistic at ``speed_mps[i]`` and ``mu[j]``.

    Both axes increase; the statistic must be monotonic in μ in every row (either direction),
    or μ is not identifiable from it.
    """

    speed_mps: npt.NDArray[np.float64]
    mu: npt.NDArray[np.float64]
    statistic: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        s, m, v = (np.asarray(a, dtype=np.float64) for a in (self.speed_mps, self.mu, self.statistic))
        if s.ndim != 1 or m.ndim != 1 or v.shape != (s.size, m.size):
            raise CalibrationError("a calibration table needs speed (n), mu (m) and statistic (n, m)")
        if m.size < 2 or np.any(np.diff(m) <= 0) or np.any(np.diff(s) <= 0):
            raise CalibrationError("calibration speeds and mu values must increase, with at least two mu points")
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise CalibrationError("calibration statistics must be finite and positive")
        steps = np.sign(np.diff(v, axis=1))
        if not (np.all(steps > 0) or np.all(steps < 0)):
            raise CalibrationError("the statistic must change monotonically with mu at every speed")
        object.__setattr__(self, "speed_mps", s)
        object.__setattr__(self, "mu", m)
        object.__setattr__(self, "statistic", v)
        object.__setattr__(self, "_log_statistic", np.log(v))  # for row()
        # lookup() runs every second per vehicle and estimator, on Python floats: ln statistic per
        # speed row and the slopes between rows, columns in order of increasing statistic, and ln μ
        increasing = bool(v[0, -1] > v[0, 0])
        order = slice(None) if increasing else slice(None, None, -1)
        logs = np.log(v)[:, order]
        object.__setattr__(self, "_increasing", increasing)
        object.__setattr__(self, "_logs", [row.tolist() for row in logs])
        object.__setattr__(self, "_slopes", [((logs[j + 1] - logs[j]) / (s[j + 1] - s[j])).tolist() for j in range(s.size - 1)])
        object.__setattr__(self, "_speeds", s.tolist())
        object.__setattr__(self, "_log_mu", np.log(m)[order].tolist())

    @property
    def increasing(self) -> bool:
        return self._increasing  # type: ignore[attr-defined, no-any-return]

    def in_speed_range(self, speed_mps: float, margin: float = 0.1) -> bool:
        lo, hi = self.speed_mps[0], self.speed_mps[-1]
        return lo * (1 - margin) <= speed_mps <= hi * (1 + margin)

    def row(self, speed_mps: float) -> npt.NDArray[np.float64]:
        """The statistic against μ at one speed (linear between rows, end rows beyond)."""
        if self.speed_mps.size == 1:
            return self.statistic[0]
        logs, speeds, x = self._log_statistic, self.speed_mps, float(speed_mps)
        # np.interp of every column at once, with its arithmetic (the same floats): ends held,
        # an exact knot returned as is, else slope × (x − x_j) + y_j.
        if not x < speeds[-1]:
            return np.exp(logs[-1]) if not math.isnan(x) else np.full(self.mu.size, math.nan)
        if not x > speeds[0]:
            return np.exp(logs[0])
        j = int(np.searchsorted(speeds, x, side="right")) - 1
        if speeds[j] == x:
            return np.exp(logs[j])
        slope = (logs[j + 1] - logs[j]) / (speeds[j + 1] - speeds[j])
        return np.exp(slope * (x - speeds[j]) + logs[j])

    def lookup(self, statistic: float, speed_mps: float) -> Lookup:
        """μ for a measured statistic at a speed.

        ln statistic is interpolated linearly in speed column by column (``np.interp`` over the
        speed rows, ends held), then ln μ linearly in that row's ln statistic (``np.interp``,
        clamped at the ends, which marks the value extrapolated). This runs per estimator and
        second for every vehicle, so it is written on Python floats: numpy's arithmetic for one
        point, bit for bit (tested against the two ``np.interp``), without its ~15 calls of set-up.
        """
        if not (math.isfinite(statistic) and statistic > 0):
            return Lookup(math.nan, False)
        speed = float(speed_mps)
        if math.isnan(speed):
            return Lookup(math.nan, False)
        x = math.log(statistic)
        row, log_mu = self._row_logs(speed), self._log_mu  # type: ignore[attr-defined]
        extrapolated = x < row[0] or x > row[-1]
        return Lookup(float(np.exp(_interp(x, row, log_mu))), extrapolated)

    def _row_logs(self, speed: float) -> list[float]:
        """ln statistic at a speed that is not NaN, by increasing statistic (each column as ``np.interp`` over the speed rows gives it)."""
        speeds, logs = self._speeds, self._logs  # type: ignore[attr-defined]
        if len(speeds) == 1 or not speed > speeds[0]:
            return logs[0]  # type: ignore[no-any-return]
        if not speed < speeds[-1]:
            return logs[-1]  # type: ignore[no-any-return]
        j = bisect.bisect_right(speeds, speed) - 1
        if speeds[j] == speed:
            return logs[j]  # type: ignore[no-any-return]
        d = speed - speeds[j]
        return [slope * d + y for slope, y in zip(self._slopes[j], logs[j])]  # type: ignore[attr-defined]

    def to_json(self) -> dict[str, Any]:
        return {"speed_mps": self.speed_mps.tolist(), "mu": self.mu.tolist(), "statistic": self.statistic.tolist()}

    @classmethod
    def from_json(cls, data: Any) -> CalibrationTable:
        try:
            return cls(np.array(data["speed_mps"]), np.array(data["mu"]), np.array(data["statistic"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"malformed calibration table: {exc}") from None


def _interp(x: float, xp: list[float], fp: list[float]) -> float:
    """``np.interp(x, xp, fp)`` for one finite ``x`` and increasing, finite ``xp``, with numpy's
    arithmetic (numpy/_core/src/multiarray/compiled_base.c): ends held, a knot's value as is,
    else the slope from the knots either side."""
    if x < xp[0]:
        return fp[0]
    if x > xp[-1]:
        return fp[-1]
    j = bisect.bisect_right(xp, x) - 1
    if j == len(xp) - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]
