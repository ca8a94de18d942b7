"""The conditional band lookup: the band a min() over every band picks, by bisection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.pipeline.calibrations import shipped_calibration
from estimator.estimation.calibration_set import _Bands


def _nearest_by_min(rows, mu: float, fallback: float) -> tuple[float, float]:
    """The lookup as it was: the first band whose level is nearest ``mu`` in ln μ."""
    if not rows or not math.isfinite(mu) or mu <= 0:
        return 0.0, fallback
    _, bias, sigma = min(rows, key=lambda c: abs(math.log(c[0] / mu)))
    return bias, sigma


def _shipped_bands() -> list[tuple[tuple[float, float, float], ...]]:
    out = []
    for vehicle_class in ("mbv1", "mk3-bt10"):
        for calibration in shipped_calibration(vehicle_class).estimators.values():
            out.append(calibration.conditional)
            out += [curve.conditional for curve in calibration.curves]
    return [rows for rows in out if rows]


@pytest.mark.parametrize("rows", _shipped_bands()[:40])
def test_the_bisection_picks_the_band_min_picks(rows) -> None:
    levels = np.array([r[0] for r in rows])
    rng = np.random.default_rng(7)
    mus = list(np.exp(rng.uniform(math.log(levels.min() / 3), math.log(levels.max() * 3), 2000)))
    mus += list(levels) + list(np.sqrt(levels[1:] * levels[:-1]))  # on a level, and halfway between two (ties)
    mus += [np.nextafter(m, 0) for m in levels] + [np.nextafter(m, 1) for m in levels]
    mus += [0.0, -1.0, math.nan, math.inf, 1e-300, 1e300]
    bands = _Bands(rows)
    assert bands.increasing
    for mu in map(float, mus):
        assert bands.at(mu, 0.4) == _nearest_by_min(rows, mu, 0.4), mu


def test_bands_not_in_increasing_order_are_searched_whole() -> None:
    rows = ((0.3, 0.1, 0.2), (0.05, -0.2, 0.5), (0.1, 0.0, 0.3))
    bands = _Bands(rows)
    assert not bands.increasing
    for mu in (0.02, 0.06, 0.08, 0.2, 0.9):
        assert bands.at(mu, 0.4) == _nearest_by_min(rows, mu, 0.4)
    assert _Bands(()).at(0.1, 0.4) == (0.0, 0.4)
