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
from collections.abc import Callable, Mapping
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
    # numpy's own arithmetic where Python floats could differ: its weights (inf, not an error,
    # for a σ whose square underflows), its sort of ties, its pairwise sums of 8 or more
    weights = (1.0 / np.array(sigmas) ** 2).tolist()
    order = np.argsort(np.array(xs)).tolist()
    return _fused(time_s, names, xs, sigmas, weights, order, _numpy_sum, own)


#: Up to this many estimators (exclusive) the fusion runs on Python floats (:func:`_fuse_scalar`).
_SCALAR_MAX = 8


def _fuse_scalar(time_s: float, names: list[str], x: list[float], sigma: list[float],
                 own: Mapping[str, float]) -> FusedEstimate:
    """:func:`fuse` on Python floats alone: the same result as its numpy path, bit for bit (tested).

    numpy's sums of fewer than 8 values add left to right from 0.0, its ``a**2`` is ``a*a``,
    ``argsort`` of distinct values is the sorted order; ties in ln μ (left to numpy) could
    order differently. Five estimators' arrays cost numpy ~20 calls of set-up per second of data.
    """
    weights = [1.0 / (s * s) for s in sigma]
    order = sorted(range(len(x)), key=x.__getitem__)
    return _fused(time_s, names, x, sigma, weights, order, _left_to_right_sum, own)


def _fused(time_s: float, names: list[str], x: list[float], sigma: list[float], weights: list[float],
           order: list[int], total: Callable[[list[float]], float], own: Mapping[str, float]) -> FusedEstimate:
    """The fusion of ln μ values ``x`` with σ ``sigma`` (weights ``1 / σ²``), both paths' arithmetic.

    Parameters
    ----------
    order : list of int
        The indices of ``x`` in increasing order (the weighted median's).
    total : callable
        How a list of floats is summed: left to right, or numpy's (pairwise from 8 values on,
        and a numpy float whose division by zero is a NaN, as the numpy path always gave).
    """
    n = len(x)
    # weighted median; where half the weight lies exactly on each side, the midpoint (as numpy's
    # cumsum and searchsorted gave it: the first index whose cumulative weight reaches half)
    cumulative, running = [], 0.0
    for i in order:
        running += weights[i]
        cumulative.append(running)
    half = 0.5 * running
    i = 0
    while i < n and cumulative[i] < half:
        i += 1
    if i + 1 < n and abs(cumulative[i] - half) <= 1e-9 * running:
        centre = 0.5 * (x[order[i]] + x[order[i + 1]])
    else:
        centre = x[order[i]]
    kept = [k for k in range(n) if abs(x[k] - centre) <= OUTLIER_SIGMAS * sigma[k]]
    if not kept:  # everyone disagrees with everyone: trust the most certain
        most = max(weights)
        kept = [k for k in range(n) if weights[k] == most]
    used = tuple(names[k] for k in kept)
    den = total([weights[k] for k in kept])
    mean = float(total([weights[k] * x[k] for k in kept]) / den)
    fused_sigma = math.sqrt(1.0 / float(den))
    if n > 1:
        # Inflate by the spread the estimators show, counting the ones dropped as outliers too:
        # a disagreement is a reason for less confidence even when it does not move the value.
        chi2 = float(total([w * ((v - mean) * (v - mean)) for w, v in zip(weights, x)])) / (n - 1)
        fused_sigma *= math.sqrt(max(1.0, chi2))
    confidence = 1.0 / (1.0 + (fused_sigma / HALF_CONFIDENCE_SIGMA) ** 2)
    mu = math.exp(mean)
    return FusedEstimate(time_s, mu, confidence, band_of(mu), used, own)


def sigma_of(confidence: float) -> float:
    """The fused σ of ln μ behind ``confidence`` (the inverse of its formula); NaN outside (0, 1)."""
    if not 0.0 < confidence < 1.0:
        return math.nan
    return HALF_CONFIDENCE_SIGMA * math.sqrt(1.0 / confidence - 1.0)


def _left_to_right_sum(values: list[float]) -> float:
    """``values`` added in order from 0.0 (not ``sum()``: Python 3.12 compensates its float sums)."""
    out = 0.0
    for v in values:
        out += v
    return out


def _numpy_sum(values: list[float]) -> float:
    """``np.sum`` of ``values``: a numpy float (its division by zero gives inf or NaN, with a warning)."""
    return np.sum(np.array(values))  # type: ignore[no-any-return]
