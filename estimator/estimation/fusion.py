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
    xs = [math.log(valid[n].mu) for n in names]
    sigmas = [valid[n].sigma_ln / math.sqrt(min(valid[n].quality, 1.0)) for n in names]
    if len(names) < _SCALAR_MAX and len(set(xs)) == len(xs):
        return _fuse_scalar(time_s, names, xs, sigmas, own)
    x = np.array(xs)
    sigma = np.array(sigmas)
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


#: Up to this many estimators (exclusive) the fusion runs on Python floats (:func:`_fuse_scalar`).
_SCALAR_MAX = 8


def _fuse_scalar(time_s: float, names: list[str], x: list[float], sigma: list[float],
                 own: Mapping[str, float]) -> FusedEstimate:
    """:func:`fuse`'s arithmetic on Python floats: the same result, bit for bit (tested).

    numpy's sums of fewer than 8 values add left to right from 0.0, its ``a**2`` is ``a*a``,
    ``argsort`` of distinct values is the sorted order, ``searchsorted`` the first index whose
    cumulative weight reaches half; ties in ln μ (left to numpy) could order differently.
    Five estimators' arrays cost numpy ~20 calls of set-up per second of data.
    """
    n = len(x)
    weights = [1.0 / (s * s) for s in sigma]
    # weighted median (see _weighted_median)
    order = sorted(range(n), key=x.__getitem__)
    cumulative, total = [], 0.0
    for i in order:
        total += weights[i]
        cumulative.append(total)
    half = 0.5 * cumulative[-1]
    i = 0
    while i < n and cumulative[i] < half:
        i += 1
    if i + 1 < n and abs(cumulative[i] - half) <= 1e-9 * cumulative[-1]:
        centre = 0.5 * (x[order[i]] + x[order[i + 1]])
    else:
        centre = x[order[i]]
    keep = [abs(x[k] - centre) <= OUTLIER_SIGMAS * sigma[k] for k in range(n)]
    if not any(keep):  # everyone disagrees with everyone: trust the most certain
        most = max(weights)
        keep = [w == most for w in weights]
    used = tuple(name for name, k in zip(names, keep) if k)
    num = den = 0.0
    for k in range(n):
        if keep[k]:
            num += weights[k] * x[k]
            den += weights[k]
    mean = num / den
    fused_sigma = math.sqrt(1.0 / den)
    if n > 1:
        spread = 0.0
        for k in range(n):
            d = x[k] - mean
            spread += weights[k] * (d * d)
        chi2 = spread / (n - 1)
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
