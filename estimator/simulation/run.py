"""One simulated vehicle run over a route: the entry point the backend calls.

:func:`simulate_run` takes a :class:`RunSpec` (vehicle, speed, mu, track
quality, sensors, seed) and a :class:`RouteInput` (the route polyline in
local metres and its line speeds) and returns a :class:`RunOutput`: the
wire-format channels as the on-board unit would measure them, GNSS and
odometer errors, and the ground truth.  Pure computation: no files, no
frames, no lon/lat (the backend's job).

Chain:

1. design geometry from the polyline (:mod:`estimator.track.geometry`):
   smoothed curvature, design cant for the line speed;
2. speed profile along the route: target = ``speed_kmh`` (if given) or the
   line speed, capped where the cant deficiency would exceed 110 mm, with
   acceleration and braking limited to +-0.5 m/s^2 (forward/backward passes),
   and never below 5 m/s (the creep model needs rolling);
3. lateral alignment irregularity (German low/high spectrum, seeded);
4. non-linear time-domain simulation with curving, cant, variable speed and
   mu per wheelset position (and time), RK4 at 1 kHz (``integrator_rate_hz``)
   (:func:`estimator.dynamics.nonlinear.simulate`);
5. sensor model (:mod:`estimator.sensors`) from the 1 kHz inertial truth to
   the output rate; GNSS (1 Hz) and odometer.

Distances ``s`` are along the route polyline from its first vertex (the
route's ``s_m[0]`` is taken as the start); the body centre starts at
``s_m[0]`` and runs ``length_m``.  Geometry before the start / after the end
of the polyline is held at its end values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import sensors as sens
from ..contact.polach import params_for_mu
from ..dynamics.linear import DOF_NAMES
from ..dynamics.nonlinear import FrictionField, FrictionProfile, simulate
from ..track.geometry import TrackGeometry, cant_deficiency, curving_speed_limit, route_geometry
from ..track.irregularity import synthesize_alignment
from ..vehicles import get_vehicle
from ..vehicles.params import VehicleParams

#: Acceleration / braking limit of the speed profile [m/s^2].
MAX_ACCELERATION = 0.5
#: Lowest speed of a run [m/s].
MIN_SPEED = 5.0
#: Chainage resolution of the mu grid [m].
MU_DX = 1.0
#: Resolution of the design geometry grid (curvature, heading, cant) [m].
GEOMETRY_DX = 1.0


@dataclass(frozen=True)
class RouteInput:
    """The route, in travel order.

    Attributes
    ----------
    s_m, x_m, y_m : ndarray
        Vertices of the route polyline: distance from the start [m] and local
        coordinates [m] (x east, y north).
    speed_limit_mps : callable or (s, v) arrays
        Permitted line speed [m/s] as a function of ``s`` [m]: a callable
        taking an array of ``s``, or a step function ``(s_from, v)``: ``v[i]``
        applies from ``s_from[i]`` to the next break (``v[0]`` also before).
    """

    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    speed_limit_mps: Callable[[np.ndarray], np.ndarray] | tuple[np.ndarray, np.ndarray]

    def speed_limit(self, s) -> np.ndarray:
        """Line speed [m/s] at ``s`` [m]."""
        s = np.asarray(s, dtype=float)
        if callable(self.speed_limit_mps):
            return np.broadcast_to(np.asarray(self.speed_limit_mps(s), dtype=float), s.shape).copy()
        s_from, v = (np.asarray(a, dtype=float) for a in self.speed_limit_mps)
        idx = np.clip(np.searchsorted(s_from, s, side="right") - 1, 0, v.size - 1)
        return v[idx]


@dataclass(frozen=True)
class RunSpec:
    """What to simulate.

    Attributes
    ----------
    vehicle_class : str
        ``"mbv1"`` or ``"mk3-bt10"``.
    length_m : float
        Distance the body centre runs [m].
    speed_kmh : float or None
        Fixed target speed [km/h] (ignores line speed, still capped by the
        110 mm cant-deficiency limit and the acceleration limit); ``None``:
        run at line speed.
    mu_profile : tuple of arrays, optional
        ``(from_s, to_s, mu)`` [m, m, -]: mu on ``from_s <= s < to_s`` (route
        distance of the wheelset), or ``(from_s, to_s, mu, from_t, to_t)``
        with a time window [s from the start of the run] per entry (NaN =
        unbounded).  Later entries override earlier ones.
    mu_default : float
        mu outside the profile's entries (default 0.4).
    irregularity : str
        ``"low"`` or ``"high"`` (German spectra).
    sensor_grade : str
        ``"mems"`` or ``"fog"``.
    seed : int
        Seed of every random draw (track, sensors, GNSS, odometer).
    output_rate_hz : float
        Channel rate [Hz]; 1000 / output_rate_hz must be an integer (default 200).
    slope_factor : float or None
        Low-adhesion creep-slope assumption (see :mod:`estimator.contact.polach`):
        a constant factor relative to wet rail for every mu0 < 0.30, 0 < sf <= 1;
        ``None`` = the rule of ``slope_exponent``.
    slope_exponent : float or None
        The continuous alternative to ``slope_factor`` (exclusive with it):
        sf = (mu0 / 0.30) ** p, 0 <= p <= 2 (:func:`estimator.contact.polach.low_slope_factor`);
        ``None`` = p = 1, the default ``mu0 / 0.30``.  0.5 is the "mild, continuous" setting.
    integrator_rate_hz : float
        RK4 rate, also the sensor model's input rate [Hz]; a multiple of
        ``output_rate_hz``.  Default 1000 (the reference).  400 is the fleet /
        batch setting: 2.7x faster, statistics within 0.5 % of 1 kHz off the
        flange but up to ~15 % different in flange contact, and it needs
        speeds above ~10 m/s (explicit-stability check).
    """

    vehicle_class: str
    length_m: float
    speed_kmh: float | None = None
    mu_profile: tuple | None = None
    mu_default: float = 0.4
    irregularity: str = "low"
    sensor_grade: str = "mems"
    seed: int = 0
    output_rate_hz: float = 200.0
    slope_factor: float | None = None
    integrator_rate_hz: float = 1000.0
    vehicle: VehicleParams | None = None
    slope_exponent: float | None = None


@dataclass(frozen=True)
class RunTruth:
    """Ground truth at the output rate (n samples; wheelsets w1..w4 in columns).

    Attributes
    ----------
    mu : ndarray (n, 4)
        mu0 under each wheelset [-].
    lateral_creep_force_n : ndarray (n, 4)
        Lateral creep force on each wheelset (both wheels) [N].
    lateral_wheel_rail_force_n : ndarray (n, 4)
        Total lateral wheel/rail force (creep + gravitational + flange) [N].
    yaw_creep_moment_nm : ndarray (n, 4)
        Creep yaw moment on each wheelset [N m].
    wheelset_bogie_yaw_rad : ndarray (n, 4)
        Yaw of each wheelset relative to its bogie frame (suspension
        deflection, curving geometry removed) [rad].
    wheelset_track_lateral_m : ndarray (n, 4)
        Lateral displacement of each wheelset relative to the (irregular) track [m].
    curvature_1pm : ndarray (n,)
        Design curvature at the body centre [1/m], + = left.
    cant_m : ndarray (n,)
        Design cant at the body centre [m].
    cant_deficiency_m : ndarray (n,)
        Cant deficiency at the body centre at the running speed [m].
    channels : dict
        The channels without sensor errors (same anti-aliasing and
        decimation), float32.
    """

    mu: np.ndarray
    lateral_creep_force_n: np.ndarray
    lateral_wheel_rail_force_n: np.ndarray
    yaw_creep_moment_nm: np.ndarray
    wheelset_bogie_yaw_rad: np.ndarray
    wheelset_track_lateral_m: np.ndarray
    curvature_1pm: np.ndarray
    cant_m: np.ndarray
    cant_deficiency_m: np.ndarray
    channels: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class RunOutput:
    """Result of :func:`simulate_run`.

    Attributes
    ----------
    time_s : ndarray (n,)
        Time from the start at the output rate [s].
    s_m : ndarray (n,)
        Route distance of the body centre [m].
    speed_mps : ndarray (n,)
        Forward speed [m/s].
    channels : dict[str, ndarray float32 (n,)]
        Measured channels (:data:`estimator.sensors.CHANNELS`): ``*.ay`` [m/s^2],
        ``*.wz`` [rad/s], body-fixed frame of end A (end A runs first).
    odometer_m : ndarray (n,)
        Odometer distance since the start [m] (with its scale error).
    gnss_time_s, gnss_along_m, gnss_cross_m : ndarray (m,)
        GNSS error samples at 1 Hz: times [s], along-track and cross-track
        (+ = left) position errors [m].
    truth : RunTruth
    output_rate_hz : float
    vehicle_class : str
    """

    time_s: np.ndarray
    s_m: np.ndarray
    speed_mps: np.ndarray
    channels: dict[str, np.ndarray]
    odometer_m: np.ndarray
    gnss_time_s: np.ndarray
    gnss_along_m: np.ndarray
    gnss_cross_m: np.ndarray
    truth: RunTruth
    output_rate_hz: float
    vehicle_class: str


def speed_profile(s: np.ndarray, target: np.ndarray, v_start: float | None = None,
                  max_acc: float = MAX_ACCELERATION, v_min: float = MIN_SPEED) -> np.ndarray:
    """Speed [m/s] on the grid ``s`` [m] following ``target`` with |dv/dt| <= ``max_acc``.

    Forward pass (acceleration) then backward pass (braking) on ``v^2``:
    ``v_{i+1}^2 <= v_i^2 + 2 a ds``.  Starts at ``v_start`` (default the target there).
    """
    v = np.maximum(np.asarray(target, dtype=float).copy(), v_min)
    ds = np.diff(s)
    if v_start is not None:
        v[0] = min(v[0], max(float(v_start), v_min))
    for i in range(ds.size):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2 * max_acc * ds[i]))
    for i in range(ds.size - 1, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * max_acc * ds[i]))
    return v


def _friction_field(spec: RunSpec, s_lo: float, s_hi: float, duration: float) -> FrictionField:
    n = int(math.ceil((s_hi - s_lo) / MU_DX)) + 1
    centres = s_lo + (np.arange(n) + 0.5) * MU_DX
    cache: dict[float, object] = {}

    def prm(mu: float):
        if mu not in cache:
            cache[mu] = params_for_mu(mu, spec.slope_factor, spec.slope_exponent)
        return cache[mu]

    entries = []
    breaks: list[float] = []
    if spec.mu_profile is not None:
        arrs = [np.atleast_1d(np.asarray(a, dtype=float)) for a in spec.mu_profile]
        if len(arrs) not in (3, 5) or len({a.size for a in arrs}) != 1:
            raise ValueError("mu_profile must be (from_s, to_s, mu) or (from_s, to_s, mu, from_t, to_t) of equal length")
        if len(arrs) == 3:
            arrs += [np.full(arrs[0].size, np.nan), np.full(arrs[0].size, np.nan)]
        for fs, ts, mu, ft, tt in zip(*arrs):
            if not (0 < mu <= 1.0):
                raise ValueError(f"mu must lie in (0, 1], got {mu}")
            entries.append((fs, ts, mu, -np.inf if np.isnan(ft) else ft, np.inf if np.isnan(tt) else tt))
            for b in (ft, tt):
                if np.isfinite(b) and 0 < b < duration:
                    breaks.append(float(b))
    breaks = sorted(set(breaks))
    slice_mid = [(a + b) / 2 for a, b in zip([-1.0] + breaks, breaks + [duration + 1.0])]
    profiles = []
    for tm in slice_mid:
        mu = np.full(n, float(spec.mu_default))
        for fs, ts, m, ft, tt in entries:
            if ft <= tm < tt:
                mu[(centres >= fs) & (centres < ts)] = m
        profiles.append(FrictionProfile(s_lo, MU_DX, tuple(prm(float(m)) for m in mu)))
    return FrictionField(tuple(breaks), tuple(profiles))


def simulate_run(spec: RunSpec, route: RouteInput) -> RunOutput:
    """Simulate one vehicle run (see the module docstring).

    Raises
    ------
    KeyError
        Unknown vehicle class or sensor grade.
    ValueError
        Bad lengths, rates, mu profile or route.
    """
    params = spec.vehicle if spec.vehicle is not None else get_vehicle(spec.vehicle_class)
    grade = sens.get_grade(spec.sensor_grade)
    if not spec.length_m > 0:
        raise ValueError("length_m must be positive")
    if spec.irregularity not in ("low", "high"):
        raise ValueError("irregularity must be 'low' or 'high'")
    dt = 1.0 / float(spec.integrator_rate_hz)
    ratio = 1.0 / (dt * spec.output_rate_hz)
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError("integrator_rate_hz must be an integer multiple of output_rate_hz")
    s_route = np.asarray(route.s_m, dtype=float)
    s0 = float(s_route[0])
    seeds = np.random.SeedSequence(int(spec.seed)).spawn(4)
    rng_track, rng_sens, rng_gnss, rng_odo = (np.random.default_rng(sq) for sq in seeds)

    # A 1 m grid: the integrator interpolates the track centreline linearly, and on a coarser grid
    # the kinks at the grid points excite the vehicle at V / dx (a tone at 11 Hz at 200 km/h for 5 m).
    geo0 = route_geometry(route.x_m, route.y_m, lambda s: route.speed_limit(s + s0), dx=GEOMETRY_DX)
    geo = TrackGeometry(s=geo0.s + s0, curvature=geo0.curvature, heading=geo0.heading,
                        heading_integral=geo0.heading_integral, cant=geo0.cant,
                        cant_angle=geo0.cant_angle).padded(100.0)
    # speed profile on a 5 m grid over the run (+ the vehicle's length)
    s_grid = np.arange(s0, s0 + spec.length_m + 50.0, 5.0)
    g = geo.at(s_grid)
    if spec.speed_kmh is None:  # the lowest limit within one grid step either side (steps are not missed)
        target = np.minimum.reduce([route.speed_limit(s_grid + d) for d in (-5.0, -2.5, 0.0, 2.5, 5.0)])
    else:
        target = np.full(s_grid.size, spec.speed_kmh / 3.6)
    target = np.minimum(target, curving_speed_limit(g["curvature"], g["cant"]))
    v_grid = speed_profile(s_grid, target)
    t_grid = np.concatenate([[0.0], np.cumsum(2 * np.diff(s_grid) / (v_grid[1:] + v_grid[:-1]))])
    out_dt = 1.0 / spec.output_rate_hz
    duration = math.floor(float(np.interp(s0 + spec.length_m, s_grid, t_grid)) / out_dt) * out_dt
    if duration < out_dt:
        raise ValueError("run too short")

    reach = max(abs(x) for x in params.wheelset_positions) + 5.0
    s_lo, s_hi = s0 - reach, s0 + spec.length_m + reach + 10.0
    if s_hi - 10.0 > geo.s[-1] or s0 + spec.length_m > float(s_route[-1]) + 1.0:
        raise ValueError("length_m runs beyond the end of the route")
    track = synthesize_alignment(s_hi - s_lo, rng_track, spec.irregularity, x0=s_lo)
    ff = _friction_field(spec, s_lo, s_hi, duration)
    res = simulate(params, (s_grid, v_grid), duration, ff, track, dt=dt, output_rate=spec.output_rate_hz,
                   start_chainage=s0, geometry=geo, fast_every=1)

    truth_fast = sens.truth_channels(res.fast)
    channels = sens.measure(truth_fast, res.fast_rate, grade, rng_sens, spec.output_rate_hz)
    names = list(truth_fast)
    channels_true = {}
    for b0 in range(0, len(sens.BODIES), 2):  # body pairs: small temporaries on long runs
        cols = slice(2 * b0, 2 * min(b0 + 2, len(sens.BODIES)))
        filtered = sens.anti_alias_decimate(np.ascontiguousarray(res.fast[:, cols].T, dtype=float),
                                            res.fast_rate, spec.output_rate_hz, axis=-1)
        for i, b in enumerate(sens.BODIES[b0:b0 + 2]):
            channels_true[f"{b}.ay"] = filtered[2 * i].astype(np.float32)
            channels_true[f"{b}.wz"] = filtered[2 * i + 1].astype(np.float32)
    channels_true = {k: channels_true[k] for k in names}
    n = res.t.size
    channels = {k: v[:n] for k, v in channels.items()}
    channels_true = {k: v[:n] for k, v in channels_true.items()}
    gt, ga, gc = sens.gnss_errors(float(res.t[-1]), grade, rng_gnss)
    odo = sens.odometer(res.chainage, grade, rng_odo)

    ws_x = np.array(params.wheelset_positions)
    s_ws = res.chainage[:, None] + ws_x[None, :]
    mu = ff.mu_at(res.t[:, None], s_ws)
    i = {name: j for j, name in enumerate(DOF_NAMES)}
    # wheelset-bogie yaw deflection: relative yaw minus the curve's geometric share (theta(s_b) - theta(s_w))
    head = lambda s: np.interp(s, geo.s, geo.heading)  # noqa: E731
    rel_yaw = np.empty((n, 4))
    for w in range(4):
        bogie = 1 if w < 2 else 2
        xb = params.bogie_positions[bogie - 1]
        geo_rel = head(res.chainage + ws_x[w]) - head(res.chainage + xb)
        rel_yaw[:, w] = res.q[:, i[f"psi_w{w + 1}"]] - res.q[:, i[f"psi_b{bogie}"]] + geo_rel
    y_trk = track(s_ws)
    g_body = geo.at(res.chainage)
    truth = RunTruth(
        mu=mu,
        lateral_creep_force_n=res.lateral_creep_force,
        lateral_wheel_rail_force_n=res.wheel_rail_lateral_force,
        yaw_creep_moment_nm=res.wheel_rail_yaw_moment,
        wheelset_bogie_yaw_rad=rel_yaw,
        wheelset_track_lateral_m=res.q[:, [i[f"y_w{w}"] for w in range(1, 5)]] - y_trk,
        curvature_1pm=g_body["curvature"],
        cant_m=g_body["cant"],
        cant_deficiency_m=cant_deficiency(g_body["curvature"], res.speed, g_body["cant"]),
        channels=channels_true,
    )
    return RunOutput(
        time_s=res.t,
        s_m=res.chainage,
        speed_mps=res.speed,
        channels=channels,
        odometer_m=odo,
        gnss_time_s=gt,
        gnss_along_m=ga,
        gnss_cross_m=gc,
        truth=truth,
        output_rate_hz=float(spec.output_rate_hz),
        vehicle_class=spec.vehicle_class,
    )
