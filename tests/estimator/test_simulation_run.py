"""simulate_run and curving: steady-curve sanity, wire-format signs, speed profile, mu, determinism."""

import math

import numpy as np
import pytest

from estimator.contact import polach
from estimator.dynamics import nonlinear as nl
from estimator.sensors import CHANNELS
from estimator.simulation import RouteInput, RunSpec, simulate_run, speed_profile
from estimator.track.geometry import CANT_GAUGE, TrackGeometry
from estimator.vehicles import MBV1, MK3_BT10

G = 9.81


def _route(radius=1200.0, left=True, straight=1000.0, arc=2000.0, tail=1500.0, spacing=100.0, v_kmh=160.0):
    """Polyline: straight, circular arc (chords of ``spacing``), straight."""
    sign = 1.0 if left else -1.0
    pts = [(x, 0.0) for x in np.arange(0.0, straight + 1, spacing)]
    th = 0.0
    for _ in range(int(arc / spacing)):
        th += sign * spacing / radius
        x, y = pts[-1]
        pts.append((x + spacing * math.cos(th), y + spacing * math.sin(th)))
    for _ in range(int(tail / spacing)):
        x, y = pts[-1]
        pts.append((x + spacing * math.cos(th), y + spacing * math.sin(th)))
    xy = np.array(pts)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return RouteInput(s, xy[:, 0], xy[:, 1], (np.array([0.0]), np.array([v_kmh / 3.6])))


@pytest.mark.parametrize("params", [MBV1, MK3_BT10], ids=["mbv1", "mk3-bt10"])
def test_steady_curve_force_balance_and_inertial_signals(params):
    # perfect track, constant curve R = 1000 m with 100 mm cant after a 100 m ramp
    r, cant, v = 1000.0, 0.100, 40.0
    s = np.arange(-200.0, 3000.0, 1.0)
    k = np.clip(s / 100.0, 0.0, 1.0) / r
    geom = TrackGeometry.from_curvature(s, k, 1.0)
    geom = TrackGeometry(s=geom.s, curvature=k, heading=geom.heading, heading_integral=geom.heading_integral,
                         cant=cant * k * r, cant_angle=cant * k * r / CANT_GAUGE)
    res = nl.simulate(params, v, 40.0, polach.DRY, None, geometry=geom)
    a_unc = v**2 / r - G * cant / CANT_GAUGE  # uncompensated lateral acceleration
    steady = res.t > 25.0
    # every body: lateral acceleration in the track plane = v^2/R - g cant/gauge, yaw rate = v/R
    fast_t = np.arange(res.fast.shape[0]) / res.fast_rate
    fs = fast_t > 25.0
    for b in range(7):
        assert np.mean(res.fast[fs, 2 * b]) == pytest.approx(a_unc, rel=0.02)
        assert np.mean(res.fast[fs, 2 * b + 1]) == pytest.approx(v / r, rel=0.005)
    # force balance: the wheel/rail lateral forces carry the whole vehicle's uncompensated force
    total = res.wheel_rail_lateral_force[steady].sum(axis=1).mean()
    assert total == pytest.approx(params.total_mass * a_unc, rel=0.02)
    # the Maxwell yaw dampers relax in the steady curve (mbv1): no residual bogie-body moment needed,
    # so the bogie-body yaw deflection is that of the suspension only (tiny)
    assert np.max(np.abs(res.q[steady])) < 0.02


def test_curving_signs_follow_wire_format_and_measured_acceleration():
    # wire-format.md: frame of end A, end A leading, y to the left, yaw anticlockwise.  Left-hand curve
    # at cant deficiency: the specific force towards the curve's centre is +y, so ay > 0, and wz > 0;
    # right-hand curve: both negative
    outs = {}
    for left in (True, False):
        spec = RunSpec("mbv1", 4000.0, None, irregularity="low", sensor_grade="fog", seed=3)
        outs[left] = simulate_run(spec, _route(left=left))
    for left, out in outs.items():
        sgn = 1.0 if left else -1.0
        m = (out.s_m > 1800) & (out.s_m < 2600)  # body of the curve
        v = out.speed_mps[m].mean()
        kap = out.truth.curvature_1pm[m].mean()
        cant = out.truth.cant_m[m].mean()
        assert sgn * kap == pytest.approx(1 / 1200.0, rel=0.03)
        expected = v**2 * kap - sgn * G * cant / CANT_GAUGE
        assert sgn * expected > 0.3  # cant deficiency: the accelerometer feels the curve
        for body in ("c", "b1", "b2"):
            assert np.mean(out.channels[f"{body}.ay"][m]) == pytest.approx(expected, abs=0.02 + 0.03 * abs(expected))
            assert np.mean(out.channels[f"{body}.wz"][m]) == pytest.approx(v * kap, rel=0.03)
        # straight before the curve: nothing of the sort
        st = out.s_m < 700
        assert abs(np.mean(out.truth.channels["c.wz"][st])) < 1e-4
    # cant excess (slow train on a canted curve): the accelerometer reads towards the low rail (negative on a left curve)
    slow = simulate_run(RunSpec("mbv1", 4000.0, 60.0, irregularity="low", sensor_grade="fog", seed=3), _route())
    m = (slow.s_m > 1800) & (slow.s_m < 2600)
    assert np.mean(slow.truth.channels["c.ay"][m]) < -0.3


def test_run_output_shapes_units_and_determinism():
    spec = RunSpec("mk3-bt10", 1500.0, 120.0, mu_profile=([600.0], [900.0], [0.05]), irregularity="high", seed=7)
    a = simulate_run(spec, _route(straight=2000.0, arc=0.0, tail=0.0))
    b = simulate_run(spec, _route(straight=2000.0, arc=0.0, tail=0.0))
    c = simulate_run(RunSpec("mk3-bt10", 1500.0, 120.0, mu_profile=([600.0], [900.0], [0.05]),
                             irregularity="high", seed=8), _route(straight=2000.0, arc=0.0, tail=0.0))
    n = a.time_s.size
    assert a.time_s[0] == 0.0 and np.allclose(np.diff(a.time_s), 1 / 200.0)
    assert set(a.channels) == set(CHANNELS)
    assert all(v.dtype == np.float32 and v.shape == (n,) for v in a.channels.values())
    for arr in (a.truth.mu, a.truth.lateral_creep_force_n, a.truth.yaw_creep_moment_nm, a.truth.wheelset_bogie_yaw_rad):
        assert arr.shape == (n, 4)
    assert a.truth.curvature_1pm.shape == (n,) and a.truth.cant_m.shape == (n,)
    assert a.s_m[-1] == pytest.approx(1500.0, abs=120 / 3.6 / 200 + 1e-6)
    assert a.gnss_time_s[1] - a.gnss_time_s[0] == 1.0 and a.gnss_along_m.shape == a.gnss_time_s.shape
    assert all(np.array_equal(a.channels[k], b.channels[k]) for k in CHANNELS)
    assert np.array_equal(a.gnss_along_m, b.gnss_along_m) and np.array_equal(a.odometer_m, b.odometer_m)
    assert not np.array_equal(a.channels["w1.wz"], c.channels["w1.wz"])
    # mu patch entered wheelset by wheelset: w1 first, w4 (2 (l_c + a) = 21.2 m behind) later
    s_w1 = a.s_m + MK3_BT10.wheelset_positions[0]
    s_w4 = a.s_m + MK3_BT10.wheelset_positions[3]
    assert np.all(a.truth.mu[(s_w1 > 601) & (s_w1 < 899), 0] == 0.05)
    assert np.all(a.truth.mu[(s_w1 < 599) | (s_w1 > 901), 0] == 0.4)
    assert np.all(a.truth.mu[(s_w4 > 601) & (s_w4 < 899), 3] == 0.05)
    assert np.all(a.truth.mu[(s_w4 < 599), 3] == 0.4)
    # lower mu, smaller creep moments under w1 (ground truth)
    inside = (s_w1 > 650) & (s_w1 < 890)
    before = (s_w1 > 300) & (s_w1 < 590)
    assert a.truth.yaw_creep_moment_nm[inside, 0].std() < 0.5 * a.truth.yaw_creep_moment_nm[before, 0].std()
    assert np.abs(a.truth.yaw_creep_moment_nm[inside, 0]).max() <= 2 * 0.05 * MK3_BT10.wheel_load * 0.75 * 1.001


def test_time_varying_mu():
    # mu 0.4 everywhere for the first 20 s, then 0.03 on the whole line
    spec = RunSpec("mbv1", 1200.0, 100.0, mu_profile=([0.0], [1e6], [0.03], [20.0], [np.nan]), seed=1)
    out = simulate_run(spec, _route(straight=2000.0, arc=0.0, tail=0.0))
    assert np.all(out.truth.mu[out.time_s < 19.99] == 0.4)
    assert np.all(out.truth.mu[out.time_s >= 20.0] == 0.03)
    late = out.time_s > 25.0
    assert np.abs(out.truth.yaw_creep_moment_nm[late]).max() <= 2 * 0.03 * MBV1.wheel_load * 0.75 * 1.001


def test_speed_profile_respects_limits_and_acceleration():
    # line speed 160 km/h, 80 km/h between 3000 and 4000 m: brakes before, accelerates after, at <= 0.5 m/s^2
    route = _route(straight=7000.0, arc=0.0, tail=0.0)
    route = RouteInput(route.s_m, route.x_m, route.y_m,
                       (np.array([0.0, 3000.0, 4000.0]), np.array([160, 80, 160]) / 3.6))
    out = simulate_run(RunSpec("mbv1", 6500.0, None, seed=2), route)
    s, v = out.s_m, out.speed_mps
    lim = route.speed_limit(s)
    assert np.all(v <= lim + 1e-6)
    # lower limit reached before the restriction starts (the body centre; braking ahead)
    assert np.all(v[(s >= 3000) & (s < 4000)] <= 80 / 3.6 + 1e-6)
    acc = np.gradient(v, out.time_s)
    assert np.max(np.abs(acc)) <= 0.5 * 1.02
    assert v[s < 1000].min() == pytest.approx(160 / 3.6)
    assert out.odometer_m[-1] == pytest.approx(s[-1] - s[0], rel=0.03)
    # pure profile function: v^2 grows at most by 2 a ds
    grid = np.arange(0.0, 2000.0, 5.0)
    prof = speed_profile(grid, np.where(grid < 1000, 10.0, 50.0))
    assert np.all(np.diff(prof**2) <= 2 * 0.5 * 5.0 + 1e-9)


def test_bad_inputs():
    route = _route()
    with pytest.raises(KeyError):
        simulate_run(RunSpec("class-9", 100.0), route)
    with pytest.raises(ValueError):
        simulate_run(RunSpec("mbv1", 1e6), route)
    with pytest.raises(ValueError):
        simulate_run(RunSpec("mbv1", 100.0, output_rate_hz=300.0), route)
    with pytest.raises(ValueError):
        simulate_run(RunSpec("mbv1", 100.0, mu_profile=([0.0], [10.0], [1.5])), route)


def test_fleet_integrator_rate_gives_the_same_curving_signals():
    route = _route(radius=1500.0, arc=1500.0, tail=500.0)
    ref = simulate_run(RunSpec("mbv1", 2800.0, 140.0, seed=4), route)
    fast = simulate_run(RunSpec("mbv1", 2800.0, 140.0, seed=4, integrator_rate_hz=400.0), route)
    assert fast.time_s.size == ref.time_s.size
    m = (ref.s_m > 1600) & (ref.s_m < 2400)
    for ch in ("c.ay", "b1.ay", "w1.wz"):
        assert np.mean(fast.truth.channels[ch][m]) == pytest.approx(np.mean(ref.truth.channels[ch][m]), rel=0.01)
    assert np.std(fast.truth.yaw_creep_moment_nm[:, 0]) == pytest.approx(np.std(ref.truth.yaw_creep_moment_nm[:, 0]), rel=0.05)
    with pytest.raises(ValueError):
        simulate_run(RunSpec("mbv1", 100.0, integrator_rate_hz=300.0), route)


@pytest.mark.parametrize("radius", [3000.0, 5000.0])
def test_rigid_bogie_curving_offset(radius):
    # Steady curve at equilibrium cant on perfect track: a bogie with stiff primary yaw (mbv1, 63 MN m/rad)
    # curves like a rigid bogie, whose wheelsets shift outwards by
    #   y = r0 l0 kappa / lambda * (1 + a^2 f22 / (l0^2 f11))          (rigid-bogie curving, Wickens 2003)
    # i.e. ~3.7x the free wheelset's pure-rolling offset r0 l0 kappa / lambda.
    from estimator.contact.kalker import kalker_coefficients, wheel_rail_semi_axes

    v = 40.0
    s = np.arange(-200.0, 4000.0, 1.0)
    k = np.clip(s / 100.0, 0.0, 1.0) / radius
    phi = v**2 * k / G  # equilibrium cant angle: no lateral force to carry
    g0 = TrackGeometry.from_curvature(s, k, 1.0)
    geom = TrackGeometry(s=s, curvature=k, heading=g0.heading, heading_integral=g0.heading_integral,
                         cant=phi * CANT_GAUGE, cant_angle=phi)
    res = nl.simulate(MBV1, v, 40.0, polach.DRY, None, geometry=geom)
    steady = res.t > 25.0
    y_bogie1 = res.q[steady][:, [6, 8]].mean()  # y_w1, y_w2 relative to the track
    p = MBV1.profile
    a, b = wheel_rail_semi_axes(MBV1.wheel_load, p.r0, p.rail_head_radius, p.wheel_transverse_radius)
    c11, c22, _ = kalker_coefficients(a / b)
    free = p.r0 * p.contact_semi_spacing / (radius * p.conicity)
    rigid = free * (1 + MBV1.bogie_semi_wheelbase**2 * c22 / (p.contact_semi_spacing**2 * c11))
    assert -y_bogie1 == pytest.approx(rigid, rel=0.15)
    assert -y_bogie1 > 3 * free


def test_curves_do_not_add_grid_tones():
    """Regression: a coarse geometry grid put tones at V/5 m and V/2.5 m on every curve."""
    import numpy as np

    from estimator.simulation.blocks import straight_route
    from estimator.simulation.run import RunSpec, simulate_run

    run = simulate_run(RunSpec("mbv1", 1500.0, speed_kmh=200, seed=1, irregularity="low"),
                       straight_route(1500.0, 200 / 3.6, curve_radius_m=3000.0))
    x = run.truth.channels["b1.ay"][2000:]
    f = np.fft.rfftfreq(x.size, 1 / 200)
    power = np.abs(np.fft.rfft(x - x.mean())) ** 2
    total = power[f > 0.5].sum()
    for tone in (200 / 3.6 / 5.0, 200 / 3.6 / 2.5):  # 11.1 Hz and 22.2 Hz
        assert power[(f > tone - 0.6) & (f < tone + 0.6)].sum() / total < 0.05


def test_slope_exponent_reaches_the_simulated_contact():
    from estimator.simulation.run import _friction_field

    patch = ([200.0], [500.0], [0.05])
    field = _friction_field(RunSpec("mbv1", 700.0, 120.0, mu_profile=patch, slope_exponent=0.5), 0.0, 800.0, 30.0)
    table = field.table()[0]
    low, dry = table[:, 0] == 0.05, table[:, 0] == 0.4
    assert low.any() and dry.any()
    assert np.allclose(table[low, 3], 0.30 * math.sqrt(0.05 / 0.30), rtol=1e-12)
    assert np.allclose(table[dry, 3], 2.8 * 0.4 - 0.54)
    route = _route(straight=1500.0, arc=0.0, tail=0.0)
    runs = {p: simulate_run(RunSpec("mbv1", 700.0, 120.0, mu_profile=patch, irregularity="high", seed=5, slope_exponent=p), route)
            for p in (None, 0.5)}
    s_w1 = runs[None].s_m + MBV1.wheelset_positions[0]
    s_w4 = runs[None].s_m + MBV1.wheelset_positions[3]
    before, inside = s_w1 < 190.0, (s_w4 > 260.0) & (s_w1 < 490.0)
    fy = {p: r.truth.lateral_creep_force_n for p, r in runs.items()}
    assert np.array_equal(fy[None][before], fy[0.5][before])  # dry rail: the same contact, bit for bit
    rms = lambda a: float(np.sqrt(np.mean(a * a)))  # noqa: E731
    assert rms(fy[0.5][inside] - fy[None][inside]) > 0.2 * rms(fy[None][inside])  # on the leaves: a stiffer contact
    with pytest.raises(ValueError, match="not both"):
        simulate_run(RunSpec("mbv1", 700.0, 120.0, slope_factor=0.5, slope_exponent=0.5), route)
