import math

import pytest

from estimator.estimation.bands import band_of
from estimator.estimation.fusion import Contribution, fuse, sigma_of


@pytest.mark.parametrize(
    ("mu", "band"),
    [(0.4, "excellent"), (0.15, "excellent"), (0.12, "good"), (0.09, "moderate"), (0.06, "poor"), (0.03, "very_poor"), (0.01, "extreme")],
)
def test_bands(mu: float, band: str) -> None:
    assert band_of(mu) == band
    assert band_of(math.nan) is None


def test_inverse_variance_mean_in_log() -> None:
    fused = fuse(10.0, {"a": Contribution(0.05, 1.0, 0.2), "b": Contribution(0.09, 1.0, 0.4)})
    expected = math.exp((math.log(0.05) / 0.04 + math.log(0.09) / 0.16) / (1 / 0.04 + 1 / 0.16))
    assert fused.mu == pytest.approx(expected)
    assert fused.used == ("a", "b") and fused.band == band_of(expected)


def test_abstaining_estimators_are_left_out() -> None:
    fused = fuse(1.0, {"a": Contribution(0.3, 1.0, 0.3), "b": Contribution(math.nan, 0.0, 0.3)})
    assert fused.mu == pytest.approx(0.3) and fused.used == ("a",)
    assert math.isnan(fused.per_estimator["b"])
    nothing = fuse(1.0, {"a": Contribution(math.nan, 0.0, 0.3)})
    assert math.isnan(nothing.mu) and nothing.confidence == 0.0 and nothing.band is None


def test_an_outlier_does_not_drag_the_result() -> None:
    agreeing = {"a": Contribution(0.05, 1.0, 0.2), "b": Contribution(0.055, 1.0, 0.2)}
    fused = fuse(1.0, {**agreeing, "noisy": Contribution(0.5, 1.0, 0.3)})
    assert "noisy" not in fused.used
    assert fused.mu == pytest.approx(math.sqrt(0.05 * 0.055), rel=1e-6)


def test_a_noise_dominated_estimator_barely_moves_it() -> None:
    good = fuse(1.0, {"a": Contribution(0.06, 1.0, 0.15)})
    with_noisy = fuse(1.0, {"a": Contribution(0.06, 1.0, 0.15), "n": Contribution(0.12, 1.0, 1.5)})
    assert abs(math.log(with_noisy.mu / good.mu)) < 0.01


def test_confidence_grows_with_agreement_and_quality() -> None:
    one = fuse(1.0, {"a": Contribution(0.1, 1.0, 0.3)}).confidence
    two = fuse(1.0, {"a": Contribution(0.1, 1.0, 0.3), "b": Contribution(0.1, 1.0, 0.3)}).confidence
    spread = fuse(1.0, {"a": Contribution(0.07, 1.0, 0.3), "b": Contribution(0.14, 1.0, 0.3)}).confidence
    poor = fuse(1.0, {"a": Contribution(0.1, 0.2, 0.3)}).confidence
    assert 0 < poor < one < two < 1
    assert spread < two


def test_two_estimators_that_disagree_give_the_middle_with_low_confidence() -> None:
    one = fuse(1.0, {"model": Contribution(0.05, 1.0, 0.2)})
    for order in (("model", "direct"), ("direct", "model")):
        values = {"model": 0.05, "direct": 0.4}
        fused = fuse(1.0, {name: Contribution(values[name], 1.0, 0.2) for name in order})
        assert fused.mu == pytest.approx(math.sqrt(0.05 * 0.4))  # neither end wins
        assert fused.confidence < 0.5 * one.confidence


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 7])
def test_the_scalar_fusion_gives_the_numpy_fusion_bit_for_bit(n: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Python-float arithmetic for a few estimators, numpy arrays for many: the same floats."""
    import numpy as np

    from estimator.estimation import fusion

    rng = np.random.default_rng(n)
    cases = []
    for trial in range(1500):
        kind = trial % 5
        mu = np.exp(rng.normal(np.log(0.1), 1.2 if kind == 0 else 0.3, n))
        if kind == 1:  # weights that put half the total exactly on each side
            sigma, quality = np.full(n, 0.25), np.ones(n)
        else:
            sigma = rng.uniform(0.05, 0.8, n)
            quality = rng.choice([1.0, 0.5, rng.uniform(1e-3, 2.0)], n)
        if kind == 2:  # abstentions mixed in
            mu[rng.random(n) < 0.3] = np.nan
        if kind == 3:  # everyone far apart: no one within 3 σ of the median
            mu = 0.1 * np.exp(np.arange(n) * 3.0)
            sigma = np.full(n, 0.01)
        cases.append({f"e{i}": Contribution(float(mu[i]), float(quality[i]), float(sigma[i])) for i in range(n)})
    scalar = [fusion.fuse(1.0, c) for c in cases]
    monkeypatch.setattr(fusion, "_SCALAR_MAX", 0)  # every case through the numpy path
    for case, fast in zip(cases, scalar, strict=True):
        slow = fusion.fuse(1.0, case)
        assert fast.used == slow.used and fast.band == slow.band
        assert _same(fast.mu, slow.mu) and _same(fast.confidence, slow.confidence), (case, fast, slow)


def test_equal_estimates_take_the_numpy_path() -> None:
    """Ties in ln μ (two estimators clamped at the same table end) keep numpy's own ordering."""
    tied = {"a": Contribution(0.02, 1.0, 0.2), "b": Contribution(0.02, 0.5, 0.3), "c": Contribution(0.03, 1.0, 0.2)}
    fused = fuse(1.0, tied)
    assert fused.used == ("a", "b", "c") and 0.02 < fused.mu < 0.03


def _reference_fuse(time_s: float, contributions: dict[str, Contribution]):
    """The fusion as it was written on numpy arrays alone (before both paths shared one core)."""
    import numpy as np

    from estimator.estimation.fusion import HALF_CONFIDENCE_SIGMA, OUTLIER_SIGMAS, FusedEstimate

    own = {name: c.mu for name, c in contributions.items()}
    valid = {name: c for name, c in contributions.items()
             if math.isfinite(c.mu) and c.mu > 0 and c.quality > 0 and math.isfinite(c.sigma_ln) and c.sigma_ln > 0}
    if not valid:
        return FusedEstimate(time_s, math.nan, 0.0, None, (), own)
    names = sorted(valid)
    x = np.array([math.log(valid[n].mu) for n in names])
    sigma = np.array([valid[n].sigma_ln / math.sqrt(min(valid[n].quality, 1.0)) for n in names])
    weights = 1.0 / sigma**2
    order = np.argsort(x)
    xs, cumulative = x[order], np.cumsum(weights[order])
    half = 0.5 * cumulative[-1]
    i = int(np.searchsorted(cumulative, half))
    if i + 1 < len(xs) and abs(cumulative[i] - half) <= 1e-9 * cumulative[-1]:
        centre = float(0.5 * (xs[i] + xs[i + 1]))
    else:
        centre = float(xs[i])
    keep = np.abs(x - centre) <= OUTLIER_SIGMAS * sigma
    if not keep.any():
        keep = weights == weights.max()
    used = tuple(n for n, k in zip(names, keep) if k)
    mean = float(np.sum(weights[keep] * x[keep]) / np.sum(weights[keep]))
    fused_sigma = math.sqrt(1.0 / float(np.sum(weights[keep])))
    if len(x) > 1:
        chi2 = float(np.sum(weights * (x - mean) ** 2)) / (len(x) - 1)
        fused_sigma *= math.sqrt(max(1.0, chi2))
    confidence = 1.0 / (1.0 + (fused_sigma / HALF_CONFIDENCE_SIGMA) ** 2)
    mu = math.exp(mean)
    return FusedEstimate(time_s, mu, confidence, band_of(mu), used, own)


@pytest.mark.parametrize("n", [1, 2, 5, 7, 8, 9, 13, 24])
def test_both_paths_give_the_array_fusion_bit_for_bit(n: int) -> None:
    """The shared core, on either path (ties and 8 or more estimators: numpy's sort and sums), is the array code's."""
    import numpy as np

    rng = np.random.default_rng(100 + n)
    for trial in range(600):
        kind = trial % 6
        mu = np.exp(rng.normal(np.log(0.1), 1.2 if kind == 0 else 0.3, n))
        sigma = rng.uniform(0.05, 0.8, n)
        quality = rng.choice([1.0, 0.5, rng.uniform(1e-3, 2.0)], n)
        if kind == 1:  # half the weight exactly on each side
            sigma, quality = np.full(n, 0.25), np.ones(n)
        if kind == 2:  # ties in ln μ: a table's clamped end read by several
            mu[rng.random(n) < 0.5] = 0.02
        if kind == 3:  # no one within 3 σ of the median
            mu, sigma = 0.1 * np.exp(np.arange(n) * 3.0), np.full(n, 0.01)
        if kind == 4:  # abstentions
            mu[rng.random(n) < 0.3] = np.nan
        case = {f"e{i:02d}": Contribution(float(mu[i]), float(quality[i]), float(sigma[i])) for i in range(n)}
        fast, slow = fuse(1.0, case), _reference_fuse(1.0, case)
        assert fast.used == slow.used and fast.band == slow.band and fast.per_estimator.keys() == slow.per_estimator.keys()
        assert _same(fast.mu, slow.mu) and _same(fast.confidence, slow.confidence), (case, fast, slow)


def test_sigma_of_inverts_the_confidence() -> None:
    assert sigma_of(fuse(0.0, {"a": Contribution(0.1, 1.0, 0.3)}).confidence) == pytest.approx(0.3, rel=1e-12)
    assert sigma_of(fuse(0.0, {"a": Contribution(0.1, 0.25, 0.3)}).confidence) == pytest.approx(0.6, rel=1e-12)
    assert all(math.isnan(sigma_of(c)) for c in (0.0, 1.0, -0.5, math.nan))
