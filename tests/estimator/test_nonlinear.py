"""Non-linear time-domain model: kernels, linear limit, stability, mu effect, speed."""


import numpy as np
import pytest
from scipy.linalg import expm

from estimator.contact import polach, profile
from estimator.dynamics import linear as lin
from estimator.dynamics import nonlinear as nl
from estimator.track import synthesize_alignment
from estimator.vehicles import MBV1, MK3_BT10

P = MBV1.profile


def test_numba_kernels_match_reference_functions():
    rng = np.random.default_rng(0)
    for y in rng.uniform(-0.02, 0.02, 50):
        assert nl.rrd_scalar(y, P.conicity, P.flange_conicity, P.knee, P.flangeway_clearance) == pytest.approx(
            profile.rolling_radius_difference(y, P), rel=1e-12, abs=1e-15)
    for _ in range(50):
        sx, sy = rng.normal(0, 3e-3, 2)
        mu = rng.uniform(0.02, 0.6)
        p = polach.params_for_mu(float(mu))
        ref = polach.creep_forces(p, sx, sy, 40.0, 5e4, 6e-3, 4e-3, 4.4, 4.1)
        got = nl.polach_scalar(sx, sy, 40.0, 5e4, 6e-3, 4e-3, 4.4, 4.1, 8e10, p.mu0, p.A, p.B, p.k_A, p.k_S)
        assert got == pytest.approx(ref, rel=1e-10, abs=1e-9)


def _perturbation(amplitude):
    q0 = np.zeros(14)
    q0[6::2] = amplitude  # all wheelsets displaced laterally
    return q0


def test_perfect_track_at_rest_stays_at_rest():
    r = nl.simulate(MBV1, 40.0, 1.0, polach.DRY)
    assert np.all(r.q == 0.0) and np.all(r.wheel_rail_lateral_force == 0.0)
    assert r.t[-1] == pytest.approx(1.0) and r.q.shape == (201, 14)


def test_small_motion_agrees_with_linear_model():
    # tiny amplitude: Polach is linear with slope (k_A + k_S)/2 of Kalker
    v = 40.0
    q0 = _perturbation(2e-5)
    r = nl.simulate(MBV1, v, 1.5, polach.DRY, initial_q=q0, output_rate=200.0)
    lm = lin.build_linear_model(MBV1, v, slope_factor=polach.initial_slope_ratio(polach.DRY))
    x0 = np.concatenate([q0, np.zeros(lm.A.shape[0] - 14)])
    step = expm(lm.A * (r.t[1] - r.t[0]))
    xs = [x0]
    for _ in range(len(r.t) - 1):
        xs.append(step @ xs[-1])
    y_lin = np.array(xs)[:, lin.DOF_NAMES.index("y_w1")]
    y_nl = r.dof("y_w1")
    # the combined-creep coefficient c_jj lies between C11 and C22 (~8 % apart)
    assert np.max(np.abs(y_nl - y_lin)) < 0.12 * np.max(np.abs(y_lin))


@pytest.fixture(scope="module")
def dry_critical():
    return lin.critical_speed(MBV1, slope_factor=polach.initial_slope_ratio(polach.DRY))


def test_bounded_below_and_limit_cycle_above_critical_speed(dry_critical):
    q0 = _perturbation(1e-3)
    below = nl.simulate(MBV1, 0.8 * dry_critical, 10.0, polach.DRY, initial_q=q0)
    above = nl.simulate(MBV1, 1.25 * dry_critical, 10.0, polach.DRY, initial_q=q0)
    n2 = 400  # last 2 s at 200 Hz
    yb, ya = below.dof("y_w1"), above.dof("y_w1")
    assert np.abs(yb[-n2:]).max() < 1e-2 * 1e-3  # decayed
    amp_end = np.abs(ya[-n2:]).max()
    amp_before = np.abs(ya[-3 * n2:-2 * n2]).max()
    assert amp_end > 0.8 * P.flangeway_clearance  # grew into flange contact
    assert amp_end < P.flangeway_clearance + 0.01  # ... and is held there
    assert amp_end == pytest.approx(amp_before, rel=0.1)  # steady limit cycle
    spec = np.abs(np.fft.rfft(ya[-4 * n2:]))
    f = np.fft.rfftfreq(4 * n2, d=1 / 200.0)
    f_peak = f[np.argmax(spec[1:]) + 1]
    assert 2.0 < f_peak < 8.0  # bogie hunting frequency


def test_mu_changes_the_dynamics_measurably():
    trk = synthesize_alignment(2000.0, np.random.default_rng(5), "low")
    res = {mu: nl.simulate(MBV1, 100 / 3.6, 20.0, polach.params_for_mu(mu), trk) for mu in (0.55, 0.04)}
    mz = {mu: r.wheel_rail_yaw_moment[400:, 0].std() for mu, r in res.items()}
    rel_yaw = {mu: (r.dof("psi_w1") - r.dof("psi_b1"))[400:].std() for mu, r in res.items()}
    assert mz[0.04] < 0.5 * mz[0.55]
    assert rel_yaw[0.04] < 0.5 * rel_yaw[0.55]
    # the moment never exceeds what the friction allows: 2 mu Q l0
    r = res[0.04]
    assert np.abs(r.wheel_rail_yaw_moment).max() <= 2 * 0.04 * MBV1.wheel_load * P.contact_semi_spacing * 1.001


def test_mu_along_chainage_is_seen_wheelset_by_wheelset():
    v = 30.0
    fp = nl.FrictionProfile.from_mu(0.0, 600.0, [0.4, 0.03])  # low beyond chainage 600 m
    trk = synthesize_alignment(1500.0, np.random.default_rng(9), "low")
    r = nl.simulate(MBV1, v, 40.0, fp, trk)
    x1 = r.chainage + MBV1.wheelset_positions[0]
    mz = r.wheel_rail_yaw_moment[:, 0]
    before = mz[(x1 > 300) & (x1 < 580)].std()
    after = mz[(x1 > 650) & (x1 < 1150)].std()
    assert after < 0.5 * before
    # the trailing wheelset enters the patch 2 (lc + a) / V seconds later
    x4 = r.chainage + MBV1.wheelset_positions[3]
    assert np.abs(r.wheel_rail_yaw_moment[(x4 > 620) & (x4 < 1150), 3]).max() <= \
        2 * 0.03 * MBV1.wheel_load * P.contact_semi_spacing * 1.001


def test_mk3_friction_elements_lock_at_low_adhesion_and_break_out_on_dry_rail():
    trk = synthesize_alignment(6000.0, np.random.default_rng(2), "high")
    low = nl.simulate(MK3_BT10, 200 / 3.6, 8.0, polach.params_for_mu(0.04), trk)
    dry = nl.simulate(MK3_BT10, 200 / 3.6, 8.0, polach.params_for_mu(0.55), trk)
    assert low.friction_slip.shape[1] == 6 and MBV1.primary.yaw_friction is None
    # creep moment 2 mu Q l0 at mu = 0.04 is below the 10 kN m breakout: never slips
    assert 2 * 0.04 * MK3_BT10.wheel_load * 0.75 < MK3_BT10.primary.yaw_friction.breakout_moment
    assert np.all(low.friction_slip[:, :4] == 0.0)
    # on dry rail the primary elements break out at some point
    assert np.abs(dry.friction_slip[:, :4]).max() > 1e-5
    # locked parts move together: wheelset-bogie relative yaw much smaller at low mu
    rel = lambda r: (r.dof("psi_w1") - r.dof("psi_b1"))[200:].std()  # noqa: E731
    assert rel(low) < 0.3 * rel(dry)


def test_input_validation():
    with pytest.raises(ValueError):
        nl.simulate(MBV1, 30.0, 1.0, polach.DRY, dt=1e-3, output_rate=300.0)
    with pytest.raises(ValueError):
        nl.simulate(MBV1, 1.0, 1.0, polach.DRY, dt=5e-3, output_rate=200.0)
    with pytest.raises(ValueError):
        nl.simulate(MBV1, 30.0, 1.0, polach.DRY, initial_q=np.zeros(3))


@pytest.mark.parametrize("params", [MBV1, MK3_BT10], ids=["mbv1", "mk3-bt10"])
def test_stable_at_200_on_dry_and_wet_hunting_at_very_low_adhesion(params):
    # the stability decision (docs/simulator.md), non-linear: a 3 mm kick on perfect track at 200 km/h
    # dies out on dry and wet rail, and grows into a flange limit cycle at mu = 0.038 (mbv1: also 0.072)
    q0 = _perturbation(3e-3)
    amp = {}
    for mu in (0.56, 0.30, 0.072, 0.038):
        r = nl.simulate(params, 200 / 3.6, 15.0, polach.params_for_mu(mu), None, initial_q=q0)
        amp[mu] = np.abs(r.dof("y_w1")[-400:]).max()
    assert amp[0.56] < 1e-6 and amp[0.30] < 1e-6
    assert amp[0.038] > 0.6 * P.flangeway_clearance
    if params is MBV1:
        assert amp[0.072] > 0.6 * P.flangeway_clearance


def test_friction_profile_carries_the_slope_exponent():
    mu = [0.4, 0.27, 0.05]
    table = nl.FrictionProfile.from_mu(0.0, 100.0, mu, slope_exponent=0.5).table()
    assert np.allclose(table[:, 0], mu)
    assert table[0, 3] == pytest.approx(2.8 * 0.4 - 0.54)  # above wet rail: the wet-dry fit, unchanged
    assert np.allclose(table[1:, 3], 0.30 * np.sqrt(np.array(mu[1:]) / 0.30), rtol=1e-12)
    assert np.allclose(table[1:, 4], 0.10 * np.sqrt(np.array(mu[1:]) / 0.30), rtol=1e-12)
    default = nl.FrictionProfile.from_mu(0.0, 100.0, mu).table()
    assert np.array_equal(nl.FrictionProfile.from_mu(0.0, 100.0, mu, slope_exponent=1.0).table(), default)
    assert np.all(table[1:, 3] > default[1:, 3])
