"""Polach creep forces against the published formula at known points."""

import math

import numpy as np
import pytest

from estimator.contact import polach
from estimator.contact.polach import DRY, WET, PolachParams, creep_forces, friction_coefficient

Q = 55e3  # N
A_SEMI, B_SEMI = 6.0e-3, 4.5e-3  # m
C11, C22 = 4.4, 4.1
G = 8e10


def _formula(s, mu0, A, B, kA, kS, V=30.0, c=C11):
    """Polach 2005 written out independently (pure longitudinal creep)."""
    mu = mu0 * ((1 - A) * math.exp(-B * s * V) + A)
    eps = G * math.pi * A_SEMI * B_SEMI * c * s / (4 * Q * mu)
    return 2 * Q * mu / math.pi * (kA * eps / (1 + (kA * eps) ** 2) + math.atan(kS * eps))


def test_published_parameter_sets():
    assert (DRY.A, DRY.B, DRY.k_A, DRY.k_S) == (0.40, 0.60, 1.00, 0.40)
    assert (WET.A, WET.B, WET.k_A, WET.k_S) == (0.40, 0.20, 0.30, 0.10)


@pytest.mark.parametrize("params", [DRY, WET, polach.low_adhesion(0.05)], ids=["dry", "wet", "low"])
@pytest.mark.parametrize("s", [1e-4, 1e-3, 5e-3, 2e-2, 0.1])
def test_force_matches_formula(params, s):
    fx, fy = creep_forces(params, s, 0.0, 30.0, Q, A_SEMI, B_SEMI, C11, C22, G)
    expected = _formula(s, params.mu0, params.A, params.B, params.k_A, params.k_S)
    assert fx == pytest.approx(-expected, rel=1e-10)
    assert fy == 0.0


def test_saturates_at_mu_Q():
    # constant friction (A = 1): F -> mu0 Q at large creep
    flat = PolachParams(mu0=0.3, A=1.0, B=0.0, k_A=1.0, k_S=0.4)
    fx, _ = creep_forces(flat, 0.5, 0.0, 30.0, Q, A_SEMI, B_SEMI, C11, C22, G)
    assert -fx == pytest.approx(0.3 * Q, rel=0.01)
    # falling friction: F -> mu(w) Q -> A mu0 Q at very large slip velocity
    fx, _ = creep_forces(DRY, 0.9, 0.0, 100.0, Q, A_SEMI, B_SEMI, C11, C22, G)
    mu_w = 0.55 * ((1 - 0.4) * math.exp(-0.6 * 90.0) + 0.4)
    assert -fx == pytest.approx(mu_w * Q, rel=0.01)
    assert mu_w == pytest.approx(0.4 * 0.55, rel=1e-6)


@pytest.mark.parametrize("params", [DRY, WET], ids=["dry", "wet"])
def test_initial_slope(params):
    # dF/ds at s -> 0 is (k_A + k_S)/2 * G a b C11 (expansion of the formula)
    s = 1e-7
    fx, _ = creep_forces(params, s, 0.0, 30.0, Q, A_SEMI, B_SEMI, C11, C22, G)
    kalker = G * A_SEMI * B_SEMI * C11
    assert -fx / s == pytest.approx(0.5 * (params.k_A + params.k_S) * kalker, rel=1e-4)
    assert polach.initial_slope_ratio(params) == pytest.approx(0.5 * (params.k_A + params.k_S))


def test_falling_friction_formula():
    w = np.array([0.0, 1.0, 10.0])
    expected = 0.55 * ((1 - 0.4) * np.exp(-0.6 * w) + 0.4)
    assert friction_coefficient(DRY, w) == pytest.approx(expected)
    assert friction_coefficient(DRY, -1.0) == pytest.approx(expected[1])  # magnitude


def test_combined_creep():
    sx, sy = 2e-3, -3e-3
    fx, fy = creep_forces(DRY, sx, sy, 30.0, Q, A_SEMI, B_SEMI, C11, C22, G)
    s = math.hypot(sx, sy)
    cjj = math.hypot(C11 * sx / s, C22 * sy / s)
    f = _formula(s, DRY.mu0, DRY.A, DRY.B, DRY.k_A, DRY.k_S, c=cjj)
    assert (fx, fy) == pytest.approx((-f * sx / s, -f * sy / s), rel=1e-10)
    # never above mu0 Q, whatever the direction
    for ang in np.linspace(0, 2 * np.pi, 13):
        fx, fy = creep_forces(DRY, 0.05 * np.cos(ang), 0.05 * np.sin(ang), 30.0, Q, A_SEMI, B_SEMI, C11, C22, G)
        assert math.hypot(fx, fy) <= DRY.mu0 * Q * (1 + 1e-9)
    # zero creep, zero force, no NaN
    assert creep_forces(DRY, 0.0, 0.0, 30.0, Q, A_SEMI, B_SEMI, C11, C22, G) == (0.0, 0.0)


def test_fit_passes_through_dry_and_wet_and_refuses_extrapolation():
    d, w = polach.interpolated(0.55), polach.interpolated(0.30)
    assert (d.B, d.k_A, d.k_S) == pytest.approx((0.60, 1.00, 0.40))
    assert (w.B, w.k_A, w.k_S) == pytest.approx((0.20, 0.30, 0.10))
    for bad in (0.2, 0.1, 0.6):
        with pytest.raises(ValueError):
            polach.interpolated(bad)


def test_low_adhesion_family():
    low = polach.low_adhesion(0.06, slope_factor=0.5)
    assert (low.A, low.B) == (WET.A, WET.B)
    assert (low.k_A, low.k_S) == pytest.approx((0.15, 0.05))
    # default assumption: slope proportional to mu0 below wet rail
    dflt = polach.low_adhesion(0.06)
    assert dflt.k_A == pytest.approx(0.30 * 0.06 / 0.30)
    assert polach.initial_slope_ratio(dflt) == pytest.approx(0.2 * 0.2)
    with pytest.raises(ValueError):
        polach.low_adhesion(0.06, slope_factor=1.5)
    with pytest.raises(ValueError):
        polach.low_adhesion(0.4)
    # every mu gets positive, correctly-signed coefficients
    for mu in np.linspace(0.01, 0.7, 30):
        p = polach.params_for_mu(float(mu))
        assert p.k_A > 0 and p.k_S > 0 and p.B >= 0
        fx, _ = creep_forces(p, 1e-3, 0.0, 30.0, Q, A_SEMI, B_SEMI, C11, C22, G)
        assert fx < 0
    # lower mu -> lower force at every creepage (monotone in the condition)
    for s in (1e-4, 1e-3, 1e-2):
        forces = [-creep_forces(polach.params_for_mu(m), s, 0, 30.0, Q, A_SEMI, B_SEMI, C11, C22, G)[0]
                  for m in (0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.55)]
        assert forces == sorted(forces)


def _slope(p):
    """Initial creep slope relative to wet rail."""
    return polach.initial_slope_ratio(p) / polach.initial_slope_ratio(WET)


def test_continuous_slope_rule_values():
    # sf = (mu0 / 0.30) ** 0.5: 0.41 x wet at 0.05, 0.71 at 0.15, 0.95 at 0.27
    for mu, sf in ((0.05, math.sqrt(0.05 / 0.30)), (0.15, math.sqrt(0.5)), (0.27, math.sqrt(0.9))):
        p = polach.params_for_mu(mu, slope_exponent=0.5)
        assert (p.A, p.B) == (WET.A, WET.B)
        assert (p.k_A, p.k_S) == pytest.approx((0.30 * sf, 0.10 * sf), rel=1e-12)
        assert polach.low_slope_factor(mu, polach.MILD_SLOPE_EXPONENT) == pytest.approx(sf, rel=1e-12)
    assert polach.low_slope_factor(0.05, 0.5) == pytest.approx(0.408, abs=1e-3)
    assert polach.low_slope_factor(0.27, 0.5) == pytest.approx(0.949, abs=1e-3)
    # milder than the default below wet rail, monotone in mu0
    mus = np.linspace(0.01, 0.299, 60)
    mild = np.array([_slope(polach.params_for_mu(float(m), slope_exponent=0.5)) for m in mus])
    dflt = np.array([_slope(polach.params_for_mu(float(m))) for m in mus])
    assert np.all(np.diff(mild) > 0) and np.all(mild > dflt)
    # p = 1 is the default bit for bit; p = 0 keeps wet rail's slope
    for mu in (0.02, 0.05, 0.072, 0.15, 0.29):
        assert polach.params_for_mu(mu, slope_exponent=1.0) == polach.params_for_mu(mu)
        assert polach.low_slope_factor(mu, None) == polach.default_low_slope_factor(mu)
        assert _slope(polach.params_for_mu(mu, slope_exponent=0.0)) == pytest.approx(1.0)
    # above wet rail the exponent changes nothing
    for mu in (0.30, 0.4, 0.55, 0.7):
        assert polach.params_for_mu(mu, slope_exponent=0.5) == polach.params_for_mu(mu)


def test_continuous_slope_rule_is_continuous_at_wet_rail_and_the_flat_one_is_not():
    below, at = 0.30 - 1e-9, 0.30
    for p in (0.5, 1.0, 2.0):
        assert _slope(polach.params_for_mu(below, slope_exponent=p)) == pytest.approx(_slope(polach.params_for_mu(at)), abs=1e-8)
    # the constant factor jumps from 1 x wet at 0.30 to 0.5 x wet just below
    assert _slope(polach.params_for_mu(below, slope_factor=0.5)) == pytest.approx(0.5)
    assert _slope(polach.params_for_mu(at, slope_factor=0.5)) == pytest.approx(1.0)
    # a dry rail at 0.29 and a leaf patch at 0.05: the same slope under the flat rule, not under the continuous one
    assert polach.params_for_mu(0.29, slope_factor=0.5).k_A == polach.params_for_mu(0.05, slope_factor=0.5).k_A
    assert polach.params_for_mu(0.29, slope_exponent=0.5).k_A > 2.0 * polach.params_for_mu(0.05, slope_exponent=0.5).k_A


@pytest.mark.parametrize("bad", [-0.1, 2.5, math.nan, math.inf])
def test_slope_exponent_is_validated(bad):
    with pytest.raises(ValueError, match="slope_exponent must lie in"):
        polach.low_adhesion(0.05, slope_exponent=bad)
    with pytest.raises(ValueError, match="slope_exponent must lie in"):
        polach.params_for_mu(0.4, slope_exponent=bad)  # checked above wet rail too
    with pytest.raises(ValueError, match="slope_exponent must lie in"):
        polach.low_slope_factor(0.05, bad)


def test_slope_factor_and_exponent_are_exclusive():
    with pytest.raises(ValueError, match="not both"):
        polach.low_adhesion(0.05, slope_factor=0.5, slope_exponent=0.5)
    with pytest.raises(ValueError, match="not both"):
        polach.params_for_mu(0.4, slope_factor=0.5, slope_exponent=0.5)
