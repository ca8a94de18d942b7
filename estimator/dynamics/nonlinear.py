"""Non-linear time-domain simulation of the plan-view vehicle (numba, fixed step).

Same 14 degrees of freedom and suspension as :mod:`estimator.dynamics.linear`
(the linear suspension matrices are reused), with the wheel/rail forces
evaluated non-linearly at every wheel:

* creepages of wheelset ``i`` (track alignment ``y_t`` at the wheelset's
  chainage, relative displacement ``u = y - y_t``, curvature ``kappa``)::

      xi_x,left  = -l0 (psi'/V + kappa) - Delta r(u) / (2 r0),   xi_x,right = -xi_x,left
      xi_y       =  y'/V - psi                                           (both wheels)

* Polach's creep forces per wheel (:mod:`estimator.contact.polach`, no spin,
  static wheel load and Hertz patch), with the friction condition (mu0, A, B,
  k_A, k_S) looked up at each wheelset's own chainage, so a low-adhesion patch
  is entered wheelset by wheelset;
* the non-linear rolling-radius difference, the flange spring and the
  gravitational force of :mod:`estimator.contact.profile`;
* friction (breakout) elements in the primary and secondary yaw paths as
  Jenkins elements (stiff spring + Coulomb slider): the transmitted moment is
  ``clip(k (dpsi - z), -M_b, M_b)`` with the slider position ``z`` updated
  after every step;
* Maxwell yaw dampers (damper in series with a spring) between each bogie and
  the body, where the vehicle has them (``yaw_damper_stiffness > 0``);
* curving: coordinates are relative to the track centreline at each body's
  chainage; the suspension acts on ``q - q_rig`` (``q_rig``: the configuration
  rigidly aligned with the car body's tangent), each body carries the inertial
  terms ``v^2 kappa - g phi`` (lateral) and ``v' kappa + v^2 kappa'`` (yaw),
  and the longitudinal creepage uses the absolute yaw rate ``psi' + v kappa``;
* variable speed ``v(s)`` along the run and mu along the chainage and in time.

Integration: classical 4th-order Runge-Kutta, fixed step ``dt`` (default
1 ms).  No file I/O; the kernel is compiled by numba on first use (a few
seconds) and then runs several hundred times faster than real time for one
vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..contact.kalker import STEEL_SHEAR_MODULUS, kalker_coefficients, wheel_rail_semi_axes
from ..contact.polach import PolachParams, params_for_mu
from ..track.irregularity import Irregularity
from ..vehicles.params import GRAVITY, VehicleParams
from .linear import DOF_NAMES, N_DOF, WHEELSET_BOGIE, WHEELSETS, mass_matrix, suspension_matrices

# ---------------------------------------------------------------- scalar kernels


@numba.njit(cache=True, fastmath=False, error_model="numpy")
def _half_rrd(u, lam0, lamf, knee, delta):
    """Delta r / 2 for u >= 0 (same law as estimator.contact.profile)."""
    if u <= knee:
        return lam0 * u
    span = delta - knee
    if u <= delta:
        d = u - knee
        return lam0 * u + (lamf - lam0) * d * d * d / (3.0 * span * span)
    return lam0 * delta + (lamf - lam0) * span / 3.0 + lamf * (u - delta)


@numba.njit(cache=True, error_model="numpy")
def rrd_scalar(y, lam0, lamf, knee, delta):
    """Rolling-radius difference Delta r(y) [m] (numba scalar version)."""
    if y >= 0.0:
        return 2.0 * _half_rrd(y, lam0, lamf, knee, delta)
    return -2.0 * _half_rrd(-y, lam0, lamf, knee, delta)


@numba.njit(cache=True, error_model="numpy", fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def polach_scalar(sx, sy, speed, q, a, b, c11, c22, g, mu0, aa, bb, ka, ks):
    """Polach creep forces (Fx, Fy) of one contact [N] (numba scalar version)."""
    s = math.sqrt(sx * sx + sy * sy)
    if s <= 0.0:
        return 0.0, 0.0
    ux = sx / s
    uy = sy / s
    cjj = math.sqrt((c11 * ux) ** 2 + (c22 * uy) ** 2)
    mu = mu0 * ((1.0 - aa) * math.exp(-bb * s * speed) + aa)
    eps = g * math.pi * a * b * cjj * s / (4.0 * q * mu)
    kae = ka * eps
    f = 2.0 * q * mu / math.pi * (kae / (1.0 + kae * kae) + math.atan(ks * eps))
    return -f * ux, -f * uy


@numba.njit(cache=True, error_model="numpy")
def _interp(x0, dx, values, s):
    n = values.shape[0]
    if n == 1:
        return values[0]
    r = (s - x0) / dx
    if r <= 0.0:
        return values[0]
    i = int(r)
    if i >= n - 1:
        return values[n - 1]
    f = r - i
    return values[i] * (1.0 - f) + values[i + 1] * f


@numba.njit(cache=True, error_model="numpy")
def _geo(x0, dx, tab, s, col):
    """Linear interpolation of column ``col`` of a geometry table on a uniform grid."""
    n = tab.shape[0]
    r = (s - x0) / dx
    if r <= 0.0:
        return tab[0, col]
    i = int(r)
    if i >= n - 1:
        return tab[n - 1, col]
    f = r - i
    return tab[i, col] * (1.0 - f) + tab[i + 1, col] * f


@numba.njit(cache=True, error_model="numpy")
def _geo_state(s_body, speed, acc_v, body_x, geo_x0, geo_dx, geo, grav, out):
    """Curving inputs of the 7 bodies at one instant, into ``out`` (4, 14).

    Row 0: ``q_rig`` (the configuration aligned with the car body's track
    tangent, in each body's track-relative coordinates); row 1: its time
    derivative; row 2: the curving acceleration to subtract (lateral
    ``v^2 kappa - g phi``, yaw ``v' kappa + v^2 kappa'``); row 3: the
    curvature at the body (lateral slots).
    """
    th_c = _geo(geo_x0, geo_dx, geo, s_body, 1)
    big_c = _geo(geo_x0, geo_dx, geo, s_body, 2)
    k_c = _geo(geo_x0, geo_dx, geo, s_body, 0)
    for b in range(7):
        xb = body_x[b]
        sb = s_body + xb
        kb = _geo(geo_x0, geo_dx, geo, sb, 0)
        thb = _geo(geo_x0, geo_dx, geo, sb, 1)
        phib = _geo(geo_x0, geo_dx, geo, sb, 3)
        dkb = _geo(geo_x0, geo_dx, geo, sb + 0.5, 0) - _geo(geo_x0, geo_dx, geo, sb - 0.5, 0)
        iy = 2 * b
        out[0, iy] = -(_geo(geo_x0, geo_dx, geo, sb, 2) - big_c - xb * th_c)
        out[0, iy + 1] = th_c - thb
        out[1, iy] = -speed * (thb - th_c - xb * k_c)
        out[1, iy + 1] = speed * (k_c - kb)
        out[2, iy] = speed * speed * kb - grav * phib
        out[2, iy + 1] = acc_v * kb + speed * speed * dkb
        out[3, iy] = kb
        out[3, iy + 1] = 0.0


@numba.njit(cache=True, error_model="numpy", fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def _integrate(
    q0, qd0, z0, zm0, dt, n_steps, out_every, s_arr, v_arr, a_arr,
    minv, sp_ptr, sp_col, sp_k, sp_c, fr_i, fr_j, fr_k, fr_mb, md_k, md_c,
    ws_dof, body_x, geo_x0, geo_dx, geo,
    trk_x0, trk_dx, trk_y,
    mu_tb, mu_x0, mu_dx, mu_tab,
    wq, ca, cb, c11, c22, gmod, r0, l0, lam0, lamf, knee, delta, kfl, axle_w, eps_g, grav,
    fast_every,
):
    """RK4 loop; the right-hand side is written once, evaluated per stage.

    Coordinates are relative to the track centreline at each body's own
    chainage (``geo`` columns: curvature, heading, integrated heading, cant
    angle).  Suspension deflections are those of ``q - q_rig`` where
    ``q_rig`` is the configuration rigidly aligned with the car body's track
    tangent.  Stage 0 of each step is the state at the step's start, so its
    accelerations and forces are what the output records.
    """
    n = q0.shape[0]
    n_fr = fr_i.shape[0]
    n_md = md_k.shape[0]
    n_mut = mu_tab.shape[0]
    n_mus = mu_tab.shape[1]
    n_out = n_steps // out_every + 1
    n_fast = n_steps // fast_every + 1
    q_out = np.zeros((n_out, n))
    qd_out = np.zeros((n_out, n))
    qdd_out = np.zeros((n_out, n))
    fy_out = np.zeros((n_out, 4))
    fyc_out = np.zeros((n_out, 4))
    mz_out = np.zeros((n_out, 4))
    z_out = np.zeros((n_out, n_fr))
    fast = np.zeros((n_fast, n), dtype=np.float32)  # lateral: absolute acc. in track plane; yaw: absolute rate
    q = q0.copy()
    qd = qd0.copy()
    z = z0.copy()
    zm = zm0.copy()
    qs = np.zeros(n)
    vs = np.zeros(n)
    zs = np.zeros(n_md)
    kq = np.zeros((4, n))
    kv = np.zeros((4, n))
    kz = np.zeros((4, n_md))
    force = np.zeros(n)
    qrig = np.zeros(n)
    vrig = np.zeros(n)
    acurv = np.zeros(n)
    kap = np.zeros(7)
    g_now = np.zeros((4, n))  # rows: q_rig, q_rig', curving acceleration, curvature (at the lateral slot)
    g_nxt = np.zeros((4, n))
    g_cur = np.zeros((4, n))
    fy_st = np.zeros(4)
    fyc_st = np.zeros(4)
    mz_st = np.zeros(4)
    stage_c = np.array([0.0, 0.5, 0.5, 1.0])
    rec = 0
    recf = 0
    for step in range(n_steps + 1):
        last = step == n_steps
        for stage in range(4):
            if stage == 0:
                for r in range(n):
                    qs[r] = q[r]
                    vs[r] = qd[r]
                for e in range(n_md):
                    zs[e] = zm[e]
            else:
                h = stage_c[stage] * dt
                for r in range(n):
                    qs[r] = q[r] + h * kq[stage - 1, r]
                    vs[r] = qd[r] + h * kv[stage - 1, r]
                for e in range(n_md):
                    zs[e] = zm[e] + h * kz[stage - 1, e]
            # ---- kinematics of the run at this stage: geometry at the step's start and end
            # (computed once per step), the mid stages use their mean (inputs vary slowly: <3 cm per step)
            h = stage_c[stage] * dt
            if stage == 0:
                speed = v_arr[step]
                s_body = s_arr[step]
                if step == 0:
                    _geo_state(s_body, speed, a_arr[step], body_x, geo_x0, geo_dx, geo, grav, g_now)
                if not last:
                    _geo_state(s_arr[step + 1], v_arr[step + 1], a_arr[step + 1], body_x, geo_x0, geo_dx, geo,
                               grav, g_nxt)
                for c in range(4):
                    for r in range(n):
                        g_cur[c, r] = g_now[c, r]
            elif stage == 3:
                speed = v_arr[step + 1]
                s_body = s_arr[step + 1]
                for c in range(4):
                    for r in range(n):
                        g_cur[c, r] = g_nxt[c, r]
            else:
                speed = 0.5 * (v_arr[step] + v_arr[step + 1])
                s_body = 0.5 * (s_arr[step] + s_arr[step + 1])
                for c in range(4):
                    for r in range(n):
                        g_cur[c, r] = 0.5 * (g_now[c, r] + g_nxt[c, r])
            for r in range(n):
                qrig[r] = g_cur[0, r]
                vrig[r] = g_cur[1, r]
                acurv[r] = g_cur[2, r]
            for b in range(7):
                kap[b] = g_cur[3, 2 * b]
            # ---- right-hand side: linear suspension (sparse rows) on the deflections q - q_rig
            for r in range(n):
                acc = 0.0
                for idx in range(sp_ptr[r], sp_ptr[r + 1]):
                    c = sp_col[idx]
                    acc -= sp_k[idx] * (qs[c] - qrig[c]) + sp_c[idx] * (vs[c] - vrig[c])
                force[r] = acc
            # ---- friction (Jenkins) elements in yaw paths
            for e in range(n_fr):
                i = fr_i[e]
                j = fr_j[e]
                m = fr_k[e] * ((qs[i] - qrig[i]) - (qs[j] - qrig[j]) - z[e])
                if m > fr_mb[e]:
                    m = fr_mb[e]
                elif m < -fr_mb[e]:
                    m = -fr_mb[e]
                force[i] -= m
                force[j] += m
            # ---- Maxwell yaw dampers, bogie e + 1 to body
            for e in range(n_md):
                ib = 2 * (e + 1) + 1
                m = md_k[e] * ((qs[ib] - qrig[ib]) - (qs[1] - qrig[1]) - zs[e])
                force[ib] -= m
                force[1] += m
                kz[stage, e] = m / md_c[e]
            # ---- wheel/rail forces
            kt = 0
            t_stage = step * dt + h
            for e in range(n_mut - 1):
                if t_stage >= mu_tb[e]:
                    kt = e + 1
            for w in range(4):
                iy = ws_dof[w]
                ip = iy + 1
                sw = s_body + body_x[3 + w]
                yt = _interp(trk_x0, trk_dx, trk_y, sw)
                u = qs[iy] - yt
                dr = rrd_scalar(u, lam0, lamf, knee, delta)
                k = 0
                if n_mus > 1:
                    rr = (sw - mu_x0) / mu_dx
                    if rr > 0.0:
                        k = int(rr)
                        if k > n_mus - 1:
                            k = n_mus - 1
                xi_y = vs[iy] / speed - qs[ip]
                xi_spin = l0 * (vs[ip] / speed + kap[3 + w])  # absolute yaw rate / V
                xi_xl = -xi_spin - 0.5 * dr / r0
                xi_xr = xi_spin + 0.5 * dr / r0
                fxl, fyl = polach_scalar(xi_xl, xi_y, speed, wq, ca, cb, c11, c22, gmod,
                                         mu_tab[kt, k, 0], mu_tab[kt, k, 1], mu_tab[kt, k, 2],
                                         mu_tab[kt, k, 3], mu_tab[kt, k, 4])
                fxr, fyr = polach_scalar(xi_xr, xi_y, speed, wq, ca, cb, c11, c22, gmod,
                                         mu_tab[kt, k, 0], mu_tab[kt, k, 1], mu_tab[kt, k, 2],
                                         mu_tab[kt, k, 3], mu_tab[kt, k, 4])
                fy = fyl + fyr
                fyc_st[w] = fy
                fy -= axle_w * eps_g * dr / (2.0 * lam0 * l0)  # gravitational, non-linear form
                if u > delta:  # flange contact
                    fy -= kfl * (u - delta)
                elif u < -delta:
                    fy -= kfl * (u + delta)
                mz = -l0 * fxl + l0 * fxr
                force[iy] += fy
                force[ip] += mz
                fy_st[w] = fy
                mz_st[w] = mz
            for r in range(n):
                kq[stage, r] = vs[r]
                kv[stage, r] = force[r] * minv[r] - acurv[r]
            if stage == 0:
                if step % out_every == 0:
                    for r in range(n):
                        q_out[rec, r] = q[r]
                        qd_out[rec, r] = qd[r]
                        qdd_out[rec, r] = kv[0, r]
                    for w in range(4):
                        fy_out[rec, w] = fy_st[w]
                        fyc_out[rec, w] = fyc_st[w]
                        mz_out[rec, w] = mz_st[w]
                    for e in range(n_fr):
                        z_out[rec, e] = z[e]
                    rec += 1
                if step % fast_every == 0:
                    for b in range(7):
                        fast[recf, 2 * b] = kv[0, 2 * b] + acurv[2 * b]
                        fast[recf, 2 * b + 1] = qd[2 * b + 1] + speed * kap[b]
                    recf += 1
            if last:
                break
        if last:
            break
        for r in range(n):
            q[r] += dt / 6.0 * (kq[0, r] + 2.0 * kq[1, r] + 2.0 * kq[2, r] + kq[3, r])
            qd[r] += dt / 6.0 * (kv[0, r] + 2.0 * kv[1, r] + 2.0 * kv[2, r] + kv[3, r])
        for e in range(n_md):
            zm[e] += dt / 6.0 * (kz[0, e] + 2.0 * kz[1, e] + 2.0 * kz[2, e] + kz[3, e])
        for r in range(n):
            for c in range(4):
                g_now[c, r] = g_nxt[c, r]
        # slider update of the friction elements (return mapping), on the deflections at the step's end
        for e in range(n_fr):
            i = fr_i[e]
            j = fr_j[e]
            d = (q[i] - g_now[0, i]) - (q[j] - g_now[0, j])
            lim = fr_mb[e] / fr_k[e]
            if d - z[e] > lim:
                z[e] = d - lim
            elif d - z[e] < -lim:
                z[e] = d + lim
    return q_out, qd_out, qdd_out, fy_out, fyc_out, mz_out, z_out, fast


# ---------------------------------------------------------------- Python API


def _to_csr(k: np.ndarray, c: np.ndarray):
    """Row pointers, columns and K / C values over the union sparsity pattern."""
    ptr = [0]
    cols: list[int] = []
    kv: list[float] = []
    cv: list[float] = []
    for r in range(k.shape[0]):
        for col in range(k.shape[1]):
            if k[r, col] != 0.0 or c[r, col] != 0.0:
                cols.append(col)
                kv.append(k[r, col])
                cv.append(c[r, col])
        ptr.append(len(cols))
    return (np.array(ptr, dtype=np.int64), np.array(cols, dtype=np.int64),
            np.array(kv, dtype=float), np.array(cv, dtype=float))


@dataclass(frozen=True)
class FrictionProfile:
    """Friction condition as a function of chainage (piecewise constant).

    Sample ``i`` applies on ``[x0 + i dx, x0 + (i + 1) dx)``; the first and
    last samples extend to minus / plus infinity.

    Attributes
    ----------
    x0 : float
        Chainage of the first sample [m].
    dx : float
        Sample length [m].
    params : tuple of PolachParams
        Friction condition per sample.
    """

    x0: float
    dx: float
    params: tuple[PolachParams, ...]

    def __post_init__(self) -> None:
        if not self.dx > 0:
            raise ValueError("dx must be positive")
        if len(self.params) == 0:
            raise ValueError("at least one sample is needed")
        object.__setattr__(self, "params", tuple(self.params))

    @classmethod
    def from_mu(cls, x0: float, dx: float, mu, slope_factor: float | None = None,
                slope_exponent: float | None = None) -> "FrictionProfile":
        """Build from mu0 samples via :func:`estimator.contact.polach.params_for_mu`.

        ``slope_factor`` (a constant) or ``slope_exponent`` (``(mu0 / 0.30) ** p``) is the
        low-adhesion creep-slope assumption below wet rail; neither: ``mu0 / 0.30``.
        """
        return cls(x0, dx, tuple(params_for_mu(float(m), slope_factor, slope_exponent) for m in np.atleast_1d(mu)))

    @classmethod
    def constant(cls, params: PolachParams) -> "FrictionProfile":
        """The same condition everywhere."""
        return cls(0.0, 1.0, (params,))

    def table(self) -> np.ndarray:
        """(n, 5) array of mu0, A, B, k_A, k_S."""
        return np.array([[p.mu0, p.A, p.B, p.k_A, p.k_S] for p in self.params], dtype=float)


@dataclass(frozen=True)
class FrictionField:
    """Friction condition along the chainage *and* in time (piecewise constant in both).

    ``profiles[k]`` applies for ``breaks[k-1] <= t < breaks[k]`` (times in
    seconds from the start of the run; the first profile before ``breaks[0]``,
    the last after ``breaks[-1]``).  All profiles share ``x0``, ``dx`` and
    their number of samples.
    """

    breaks: tuple[float, ...]
    profiles: tuple[FrictionProfile, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "breaks", tuple(float(b) for b in self.breaks))
        object.__setattr__(self, "profiles", tuple(self.profiles))
        if len(self.profiles) != len(self.breaks) + 1:
            raise ValueError("need one more profile than breaks")
        if any(b2 <= b1 for b1, b2 in zip(self.breaks, self.breaks[1:])):
            raise ValueError("breaks must be increasing")
        p0 = self.profiles[0]
        for p in self.profiles:
            if (p.x0, p.dx, len(p.params)) != (p0.x0, p0.dx, len(p0.params)):
                raise ValueError("all profiles of a FrictionField need the same chainage grid")

    def table(self) -> np.ndarray:
        """(n_t, n_s, 5) array of mu0, A, B, k_A, k_S."""
        return np.stack([p.table() for p in self.profiles])

    def mu_at(self, t, s) -> np.ndarray:
        """mu0 at times ``t`` [s] and chainages ``s`` [m] (broadcast), as the kernel sees it."""
        t = np.asarray(t, dtype=float)
        s = np.asarray(s, dtype=float)
        kt = np.searchsorted(np.asarray(self.breaks, dtype=float), t, side="right")
        p0 = self.profiles[0]
        mu = np.stack([np.array([q.mu0 for q in p.params]) for p in self.profiles])
        ks = np.clip(np.floor((s - p0.x0) / p0.dx), 0, mu.shape[1] - 1).astype(int)
        return mu[kt, ks]


@dataclass(frozen=True)
class SimulationResult:
    """Output of :func:`simulate` at the output rate.

    Displacements are relative to the track centreline (and its tangent) at
    each body's own chainage.

    Attributes
    ----------
    t : ndarray
        Time [s], shape (n,).
    chainage : ndarray
        Chainage of the body centre [m], shape (n,).
    q, qd, qdd : ndarray
        Displacements [m, rad], velocities [m/s, rad/s] and accelerations
        [m/s^2, rad/s^2] of the 14 DOF relative to the track, shape (n, 14),
        order :data:`DOF_NAMES`.
    wheel_rail_lateral_force : ndarray
        Total lateral wheel/rail force on each wheelset (creep + gravity +
        flange) [N], shape (n, 4).
    lateral_creep_force : ndarray
        Lateral creep force (both wheels) on each wheelset [N], shape (n, 4).
    wheel_rail_yaw_moment : ndarray
        Creep yaw moment on each wheelset [N m], shape (n, 4).
    friction_slip : ndarray
        Slider position of each friction element [rad], shape (n, n_elements):
        primary elements of wheelsets 1-4 first, then secondary of bogies 1, 2
        (only those present).  Constant while the element is stuck.
    speed : ndarray
        Forward speed [m/s], shape (n,).
    fast : ndarray (float32)
        Inertial truth for the sensor model at ``fast_rate``, shape (m, 14):
        column ``2 b`` is the absolute lateral acceleration of body ``b`` in the
        track plane (``y'' + v^2 kappa - g phi``) [m/s^2], column ``2 b + 1``
        its absolute yaw rate (``psi' + v kappa``) [rad/s]; bodies in
        :data:`DOF_NAMES` order (c, b1, b2, w1..w4).
    fast_rate : float
        Sample rate of ``fast`` [Hz].
    """

    t: np.ndarray
    chainage: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    wheel_rail_lateral_force: np.ndarray
    lateral_creep_force: np.ndarray
    wheel_rail_yaw_moment: np.ndarray
    friction_slip: np.ndarray
    speed: np.ndarray
    fast: np.ndarray
    fast_rate: float

    def dof(self, name: str) -> np.ndarray:
        """Displacement history of one DOF (e.g. ``"y_w1"``)."""
        return self.q[:, DOF_NAMES.index(name)]


def run_kinematics(speed, duration: float, dt: float, start_chainage: float = 0.0):
    """Chainage, speed and acceleration of the body centre at every step.

    ``speed`` is a constant [m/s] or a pair ``(s_grid, v_grid)``: speed as a
    function of chainage [m, m/s] (linear interpolation, held at the ends).
    Time follows from ``t(s) = int ds / v``.

    Returns
    -------
    s, v, a : ndarray, shape (n_steps + 1,)
    """
    n_steps = int(round(duration / dt))
    t = np.arange(n_steps + 1) * dt
    if np.ndim(speed) == 0:
        v0 = float(speed)
        if not v0 > 0:
            raise ValueError("speed must be positive")
        return start_chainage + v0 * t, np.full(t.size, v0), np.zeros(t.size)
    s_grid, v_grid = (np.asarray(a, dtype=float) for a in speed)
    if s_grid.ndim != 1 or s_grid.shape != v_grid.shape or s_grid.size < 2 or np.any(np.diff(s_grid) <= 0):
        raise ValueError("speed profile must be increasing s_grid and v_grid of the same length >= 2")
    if not np.all(v_grid > 0):
        raise ValueError("speed profile must be positive everywhere")
    # extend so that the run never leaves the grid
    v_end = v_grid[-1]
    s_ext = np.append(s_grid, s_grid[-1] + v_end * duration * 1.01 + 1.0)
    v_ext = np.append(v_grid, v_end)
    t_grid = np.concatenate([[0.0], np.cumsum(2.0 * np.diff(s_ext) / (v_ext[1:] + v_ext[:-1]))])
    t_grid -= np.interp(start_chainage, s_ext, t_grid)
    s = np.interp(t, t_grid, s_ext)
    v = np.interp(s, s_ext, v_ext)
    a = np.gradient(v, dt) if v.size > 1 else np.zeros_like(v)
    return s, v, a


def simulate(
    params: VehicleParams,
    speed,
    duration: float,
    friction: PolachParams | FrictionProfile | FrictionField,
    track: Irregularity | None = None,
    *,
    dt: float = 1e-3,
    output_rate: float = 200.0,
    start_chainage: float = 0.0,
    initial_q: np.ndarray | None = None,
    initial_qd: np.ndarray | None = None,
    geometry=None,
    fast_every: int = 1,
) -> SimulationResult:
    """Run the non-linear plan-view vehicle over a track.

    Parameters
    ----------
    params : VehicleParams
    speed : float or (s_grid, v_grid)
        Constant forward speed ``V > 0`` [m/s], or speed as a function of the
        body centre's chainage [m, m/s] (see :func:`run_kinematics`).
    duration : float
        Simulated time [s].
    friction : PolachParams, FrictionProfile or FrictionField
        Wheel/rail friction condition (constant, along the chainage, or along
        the chainage and in time).
    track : Irregularity, optional
        Lateral alignment irregularity as a function of chainage [m]; ``None`` = none.
    dt : float
        Integration step [s] (RK4, fixed).
    output_rate : float
        Output sample rate [Hz]; ``1/dt`` must be an integer multiple of it.
    start_chainage : float
        Chainage of the body centre at ``t = 0`` [m].
    initial_q, initial_qd : ndarray, optional
        Initial displacements / velocities (14,), default zero.
    geometry : TrackGeometry, optional
        Design geometry (curvature, heading, cant) along the chainage
        (:class:`estimator.track.geometry.TrackGeometry`); ``None`` = straight, level.
    fast_every : int
        Record the sensor truth ``fast`` every ``fast_every`` steps.

    Returns
    -------
    SimulationResult
    """
    if not duration > 0:
        raise ValueError("duration must be positive")
    ratio = 1.0 / (dt * output_rate)
    out_every = int(round(ratio))
    if out_every < 1 or abs(ratio - out_every) > 1e-6:
        raise ValueError("1/dt must be an integer multiple of output_rate")
    if int(fast_every) < 1:
        raise ValueError("fast_every must be >= 1")
    s_arr, v_arr, a_arr = run_kinematics(speed, duration, dt, float(start_chainage))
    n_steps = s_arr.size - 1
    v_min = float(v_arr.min())
    prof = params.profile
    ca, cb = wheel_rail_semi_axes(params.wheel_load, prof.r0, prof.rail_head_radius, prof.wheel_transverse_radius)
    c11, c22, _ = kalker_coefficients(ca / cb)
    f22 = STEEL_SHEAR_MODULUS * ca * cb * c22
    # stability of explicit RK4 against the creep damping (rate ~ 2 f / (m V))
    rate = max(2 * f22 / (params.wheelset_mass * v_min),
               2 * STEEL_SHEAR_MODULUS * ca * cb * c11 * prof.contact_semi_spacing**2 / (params.wheelset_yaw_inertia * v_min))
    if rate * dt > 2.5:
        raise ValueError(f"dt = {dt} s is too large for explicit RK4 at {v_min} m/s; use dt <= {2.5 / rate:.2e}")
    if isinstance(friction, FrictionField):
        ff = friction
    else:
        fp = friction if isinstance(friction, FrictionProfile) else FrictionProfile.constant(friction)
        ff = FrictionField((), (fp,))
    mu_tab = ff.table()
    p0 = ff.profiles[0]

    m = np.diag(mass_matrix(params)).copy()
    k_s, c_s = suspension_matrices(params, friction="slipping")
    sp_ptr, sp_col, sp_k, sp_c = _to_csr(k_s, c_s)
    fr_i, fr_j, fr_k, fr_mb = [], [], [], []
    pf = params.primary.yaw_friction
    if pf is not None:
        for w, ws in enumerate(WHEELSETS):
            fr_i.append(2 * ws + 1)
            fr_j.append(2 * WHEELSET_BOGIE[w] + 1)
            fr_k.append(pf.stiffness)
            fr_mb.append(pf.breakout_moment)
    sf = params.secondary.yaw_friction
    if sf is not None:
        for bogie in (1, 2):
            fr_i.append(2 * bogie + 1)
            fr_j.append(1)
            fr_k.append(sf.stiffness)
            fr_mb.append(sf.breakout_moment)
    fr_i_a = np.array(fr_i, dtype=np.int64)
    fr_j_a = np.array(fr_j, dtype=np.int64)
    fr_k_a = np.array(fr_k, dtype=float)
    fr_mb_a = np.array(fr_mb, dtype=float)
    sec = params.secondary
    if sec.maxwell_yaw_damper:
        md_k = np.full(2, float(sec.yaw_damper_stiffness))
        md_c = np.full(2, float(sec.yaw_damping))
    else:
        md_k = np.zeros(0)
        md_c = np.ones(0)

    q0 = np.zeros(N_DOF) if initial_q is None else np.asarray(initial_q, dtype=float).copy()
    qd0 = np.zeros(N_DOF) if initial_qd is None else np.asarray(initial_qd, dtype=float).copy()
    if q0.shape != (N_DOF,) or qd0.shape != (N_DOF,):
        raise ValueError("initial_q / initial_qd must have shape (14,)")
    body_x = np.array((0.0,) + tuple(params.bogie_positions) + tuple(params.wheelset_positions), dtype=float)
    if geometry is None:
        geo_x0, geo_dx, geo = 0.0, 1.0, np.zeros((2, 4))
    else:
        geo_x0, geo_dx, geo = float(geometry.x0), float(geometry.dx), np.ascontiguousarray(geometry.table(), dtype=float)
    # start with the sliders relaxed at the initial deflection (q - q_rig at the start)
    th = lambda x: 0.0 if geometry is None else float(np.interp(x, geometry.s, geometry.heading))  # noqa: E731
    rig = np.zeros(N_DOF)
    for b in range(7):
        rig[2 * b + 1] = th(s_arr[0]) - th(s_arr[0] + body_x[b])
    z0 = np.zeros(fr_i_a.size)
    for e in range(fr_i_a.size):
        z0[e] = (q0[fr_i_a[e]] - rig[fr_i_a[e]]) - (q0[fr_j_a[e]] - rig[fr_j_a[e]])
    zm0 = np.array([(q0[2 * b + 1] - rig[2 * b + 1]) - (q0[1] - rig[1]) for b in (1, 2)])[: md_k.size]

    if track is None:
        trk_x0, trk_dx, trk_y = 0.0, 1.0, np.zeros(1)
    else:
        trk_x0, trk_dx, trk_y = float(track.x0), float(track.dx), np.array(track.values, dtype=float)

    ws_dof = np.array([2 * ws for ws in WHEELSETS], dtype=np.int64)
    q_o, qd_o, qdd_o, fy_o, fyc_o, mz_o, z_o, fast = _integrate(
        q0, qd0, z0, zm0, float(dt), n_steps, out_every, s_arr, v_arr, a_arr,
        1.0 / m, sp_ptr, sp_col, sp_k, sp_c, fr_i_a, fr_j_a, fr_k_a, fr_mb_a, md_k, md_c,
        ws_dof, body_x, geo_x0, geo_dx, geo,
        trk_x0, trk_dx, trk_y,
        np.array(ff.breaks, dtype=float).reshape(-1), float(p0.x0), float(p0.dx), mu_tab,
        float(params.wheel_load), ca, cb, c11, c22, STEEL_SHEAR_MODULUS,
        prof.r0, prof.contact_semi_spacing, prof.conicity, prof.flange_conicity, prof.knee,
        prof.flangeway_clearance, prof.flange_stiffness, float(params.axle_load), prof.epsilon, GRAVITY,
        int(fast_every),
    )
    idx = np.arange(q_o.shape[0]) * out_every
    return SimulationResult(
        t=idx * dt,
        chainage=s_arr[idx],
        q=q_o,
        qd=qd_o,
        qdd=qdd_o,
        wheel_rail_lateral_force=fy_o,
        lateral_creep_force=fyc_o,
        wheel_rail_yaw_moment=mz_o,
        friction_slip=z_o,
        speed=v_arr[idx],
        fast=fast,
        fast_rate=1.0 / (dt * fast_every),
    )
