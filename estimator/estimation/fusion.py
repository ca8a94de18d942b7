"""Fusing the estimators' per-second values into one μ with a confidence.

Each estimator's μ is an independent noisy measurement of ln μ with a standard deviation known
from its calibration residuals (``sigma_ln``) and scaled by its own quality for this second:
σᵢ = sigma_lnᵢ / √qualityᵢ. The fused value is the inverse-variance weighted mean of ln μ.
Before averaging, values that disagree with the weighted median by more than
``OUTLIER_SIGMAS`` of their own σ are dropped, so a single noise-dominated or saturated
estimator cannot drag the result. Confidence combines the fused uncertainty (how narrow) with
the agreement of the estimators that remain (how consistent).

The σ are only as good as the calibration's: where a band's σ was degenerate (the clamped end
bands, σ at the floor) one low-quality estimator outweighed all others. Accounting for the
estimators' correlation (generalised least squares with covariances from the calibration runs)
was measured and did not carry over to the held-out runs (docs/estimators/fusion.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from estimator.estimation.bands import band_of

OUTLIER_SIGMAS = 3.0
# Fused σ(ln μ) that maps to confidence 0.5: a factor of e^0.35 ≈ 1.4 either way.
HALF_CONFIDENCE_SIGMA = 0.35


@dataclass(frozen=True, slots=True)
class Contribution:
    """One estimator's value for the second being fused."""

    mu: float
    quality: float
    sigma_ln: float  # calibration residual σ of ln μ for this estimator


@dataclass(frozen=True, slots=True)
class FusedEstimate:
    time_s: float
    mu: float
    confidence: float
    band: str | None
    used: tuple[str, ...]  # estimators that contributed
    per_estimator: Mapping[str, float]  # each estimator's own μ (NaN: abstained)


def fuse(time_s: float, contributions: Mapping[str, Contribution]) -> FusedEstimate:
    """Fuse one second's values; NaN μ with confidence 0 when every estimator abstains."""
    own = {name: c.mu for name, c in contributions.items()}
    valid = {
        name: c for name, c in contributions.items()
        if math.isfinite(c.mu) and c.mu > 0 and c.quality > 0 and math.isfinite(c.sigma_ln) and c.sigma_ln > 0
    }
    if not valid:
        return FusedEstimate(time_s, math.nan, 0.0, None, (), own)
    names = sorted(valid)
    x = np.array([math.log(valid[n].mu) for n in names])
    sigma = np.array([valid[n].sigma_ln / math.sqrt(min(valid[n].quality, 1.0)) for n in names])
    weights = 1.0 / sigma**2
    centre = _weighted_median(x, weights)
    keep = np.abs(x - centre) <= OUTLIER_SIGMAS * sigma
    if not keep.any():  # everyone disagrees with everyone: trust the most certain
        keep = weights == weights.max()
    used = tuple(n for n, k in zip(names, keep) if k)
    mean = float(np.sum(weights[keep] * x[keep]) / np.sum(weights[keep]))
    fused_sigma = math.sqrt(1.0 / float(np.sum(weights[keep])))
    if len(x) > 1:
        # Inflate by the spread the estimators show, counting the ones dropped as outliers too:
        # a disagreement is a reason for less confidence even when it does not move the value.
        chi2 = float(np.sum(weights * (x - mean) ** 2)) / (len(x) - 1)
        fused_sigma *= math.sqrt(max(1.0, chi2))
    confidence = 1.0 / (1.0 + (fused_sigma / HALF_CONFIDENCE_SIGMA) ** 2)
    mu = math.exp(mean)
    return FusedEstimate(time_s, mu, confidence, band_of(mu), used, own)


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """The weighted median; where half the weight lies exactly on each side, the midpoint."""
    order = np.argsort(x)
    xs, cumulative = x[order], np.cumsum(w[order])
    half = 0.5 * cumulative[-1]
    i = int(np.searchsorted(cumulative, half))
    if i + 1 < len(xs) and abs(cumulative[i] - half) <= 1e-9 * cumulative[-1]:
        return float(0.5 * (xs[i] + xs[i + 1]))
    return float(xs[i])
