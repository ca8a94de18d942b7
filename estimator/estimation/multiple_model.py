"""Multiple-model estimator: a bank of Kalman filters, one per lateral creep-coefficient hypothesis.

Seed paper 001 (Soomro) runs one Kalman filter of the wheelset's lateral motion with linear creep
``F_y = f22 λ_y`` (its eqs. 9–12) at f22 = 1e7, 1e6, 1e5 N and finds that the estimate of the
lateral motion drifts away from the truth, and the estimation error grows, as the assumed
coefficient becomes wrong; its reference [xvi] (Hussain, *multiple model based real-time
estimation of wheel–rail contact conditions*) turns that into a bank of filters. This module is
that bank, as a multiple-model adaptive estimator (MMAE): every filter is a steady-state Kalman
filter of the same linear model with its own f22, and the hypothesis probabilities come from the
likelihood of each filter's innovations.

Model of one hypothesis (leading wheelset w1, lateral; seed paper 000 eq. 2.1 with the creep force
modelled and the rest of the wheel–rail force lumped into a state, as paper 000 does for all of it)::

    m ÿ_w = −2 f22_h (ẏ_w / V − ψ_w) − 2 k_y (y_w − y_bp) − 2 c_y (ẏ_w − ẏ_bp) + F_nc + w_1
    Ḟ_nc  = −F_nc / τ + w_2

* state ``x = [y_w, ẏ_w, F_nc]``: absolute lateral position and velocity of w1, and the
  non-creep lateral force (gravitational stiffness, flange, non-linear creep, model error) as a
  first-order Gauss–Markov process (τ = 10 ms, σ = 8 kN: a hunting wheelset's flange and
  gravitational forces change within a cycle and reach kN),
* inputs ``u = [ψ_w, y_bp, ẏ_bp]``: w1's yaw angle (integrated w1 gyro) and the bogie frame's
  lateral position/velocity at the axle, ``y_b + a ψ_b`` (integrated b1 accelerometer and gyro),
* measurement ``z = [y_w, ẏ_w]`` from the w1 accelerometer, integrated twice / once.

Without the F_nc state (white unmodelled force only) the bank put dry mk3-bt10 at 200 km/h, which
runs on its flanges, at the lowest hypothesis: the flange force, which drives the wheelset's
lateral slip, was read as "no creep stiffness". With a fast, large F_nc the likelihood rests on
what the creep law adds: an instantaneous force proportional to the creepage.

No displacement is measured: every signal is the same drift-free 2–15 Hz band-pass of an IMU
channel (:class:`estimator.estimation.lateral_force.WheelsetObserver`); the model is linear and
time-invariant, so it holds for the filtered signals exactly. The lateral creepage ẏ_w/V − ψ_w
uses absolute quantities (the rail's misalignment enters only at second order), so the track's
irregularity does not appear; the wheelset *yaw* equation would need the unmeasured
wheelset–track displacement and the wheelset–bogie yaw (~1e-5 rad, below MEMS gyro noise, see
reference-values.md) and is not used.

Hypotheses: f22_h = s_h · f22_Kalker with s_h log-spaced over 0.005–1 (Polach's initial slope is
0.70 of Kalker on dry rail, 0.20 wet, ~0.048 at μ0 = 0.072 and ~0.025 at 0.038 with the default
low-adhesion slope assumption). reference-values.md suggests 0.05–1; the bank goes lower because
at low adhesion its estimate is biased low (the non-creep force drives the very creepage the
creep law is identified from, a closed loop), and values below the physical range still order
the low-adhesion levels.

Per-sample work is a numba kernel over the whole bank with precomputed steady-state gains
(discrete algebraic Riccati equation per hypothesis and speed, cached per 0.5 m/s); filterpy's
``IMMEstimator`` with an identity switching matrix is the reference implementation in the tests
(an IMM that never switches is the MMAE).

Indicator: over a 5 s window the log-likelihood of each hypothesis, with the innovation scale
profiled out (the real unmodelled force is not the model's σ_F) and tempered to the number of
independent samples in the band (2·B·T, the innovations are strongly correlated at 200 Hz), gives
the hypothesis probabilities p_h; the ``statistic`` is the probability-weighted creep
coefficient (geometric mean) ``exp(Σ p_h ln s_h)``, i.e. effective f22 / Kalker f22, increasing
with μ. The paper's "innovation error" of the nominal (dry, s = 0.7) filter is kept as
:attr:`MultipleModelEstimator.innovation_ratio` (RMS normalised innovation, ≈1 when the dry model
fits).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numba
import numpy as np
import numpy.typing as npt
from scipy import linalg

from estimator.estimation.base import Indication, SampleBlock, abstain, screen
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation.lateral_force import (
    BAND_HZ,
    MIN_RADIUS_M,
    MIN_SIGNAL_SHARE,
    MIN_SPEED_MPS,
    WARMUP_S,
    WheelsetObserver,
    _calibrated,
    curve_radius,
    kalker_f22,
    snr_quality,
)
from estimator.sensors import MEMS, SensorGrade
from estimator.vehicles.params import VehicleParams

FloatArray = npt.NDArray[np.float64]

#: Creep-coefficient hypotheses, f22_h / f22_Kalker [-]: 12 log-spaced over 0.005–1 (ratio 1.62).
SLOPE_FACTORS: FloatArray = np.geomspace(0.005, 1.0, 12)
#: Nominal dry-rail hypothesis for the innovation error (Polach's dry initial slope, 0.70 of Kalker).
NOMINAL_SLOPE = 0.70
#: Window of the likelihoods [s].
WINDOW_S = 5
#: Non-creep lateral force (gravitational, flange, model error): first-order Gauss–Markov state,
#: standard deviation [N] and correlation time [s]. Short and large: flange and gravitational
#: forces of a hunting wheelset change within one 4 Hz cycle and reach kN.
SIGMA_NONCREEP_N = 8000.0
TAU_NONCREEP_S = 0.01
#: White unmodelled force on top, expressed per 5 ms sample [N] (intensity σ² · 5 ms).
SIGMA_FORCE_N = 50.0
#: Speed resolution of the cached banks [m/s].
SPEED_STEP_MPS = 0.5
#: Number of states (y_w, ẏ_w, F_nc) and measurements (y_w, ẏ_w).
N_STATES = 3
N_MEAS = 2


@dataclass(frozen=True)
class FilterBank:
    """Steady-state Kalman filters of every hypothesis at one speed and sample rate.

    Attributes
    ----------
    slope_factors : ndarray (h,)
        f22_h / f22_Kalker [-].
    phi : ndarray (h, 3, 3)
        Discrete state transition (zero-order hold).
    gamma : ndarray (h, 3, 3)
        Discrete input matrix for ``u = [ψ_w, y_bp, ẏ_bp]``.
    q : ndarray (h, 3, 3)
        Discrete process-noise covariance (Van Loan).
    h : ndarray (2, 3)
        Measurement matrix (``z = [y_w, ẏ_w]``).
    r : ndarray (2, 2)
        Measurement-noise covariance [m², m²/s²].
    p_prior, p_post : ndarray (h, 3, 3)
        Steady-state prior / posterior covariances.
    gain : ndarray (h, 3, 2)
        Steady-state Kalman gains.
    s_inv : ndarray (h, 2, 2)
        Inverse innovation covariances.
    logdet_s : ndarray (h,)
        ln det S_h.
    speed_mps, rate_hz : float
    """

    slope_factors: FloatArray
    phi: FloatArray
    gamma: FloatArray
    q: FloatArray
    h: FloatArray
    r: FloatArray
    p_prior: FloatArray
    p_post: FloatArray
    gain: FloatArray
    s_inv: FloatArray
    logdet_s: FloatArray
    speed_mps: float
    rate_hz: float


def continuous_model(vehicle: VehicleParams, speed_mps: float, slope_factor: float, f22_kalker: float | None = None,
                     sigma_noncreep: float = SIGMA_NONCREEP_N,
                     tau_noncreep: float = TAU_NONCREEP_S) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Continuous-time model of one hypothesis: ẋ = A x + B u + G w, noise intensity Q_c.

    ``x = [y_w, ẏ_w, F_nc]``, ``u = [ψ_w, y_bp, ẏ_bp]``::

        m ÿ_w = −2 f22_h (ẏ_w/V − ψ_w) − 2 k_y (y_w − y_bp) − 2 c_y (ẏ_w − ẏ_bp) + F_nc + w_1
        Ḟ_nc  = −F_nc / τ + w_2                        (Gauss–Markov, stationary σ_nc)

    Parameters
    ----------
    vehicle : VehicleParams
    speed_mps : float
        Forward speed V [m/s].
    slope_factor : float
        f22 / f22_Kalker of the hypothesis [-].
    f22_kalker : float, optional
        Kalker's f22 per wheel [N]; default from the vehicle's static Hertz patch.
    sigma_noncreep, tau_noncreep : float
        Stationary standard deviation [N] and correlation time [s] of F_nc.

    Returns
    -------
    A (3, 3), B (3, 3), G (3, 2), Q_c (2, 2)
        ``w = [w_1, w_2]``: white force [N] and the Gauss–Markov driving noise [N/s].
    """
    f22 = slope_factor * (kalker_f22(vehicle) if f22_kalker is None else f22_kalker)
    m = vehicle.wheelset_mass
    k = 2.0 * vehicle.primary.k_y
    c = 2.0 * vehicle.primary.c_y
    cc = 2.0 * f22 / speed_mps  # creep damping of the two wheels [N s/m]
    a = np.array([[0.0, 1.0, 0.0], [-k / m, -(c + cc) / m, 1.0 / m], [0.0, 0.0, -1.0 / tau_noncreep]])
    b = np.array([[0.0, 0.0, 0.0], [2.0 * f22 / m, k / m, c / m], [0.0, 0.0, 0.0]])
    g = np.array([[0.0, 0.0], [1.0 / m, 0.0], [0.0, 1.0]])
    qc = np.diag([SIGMA_FORCE_N**2 * 0.005, 2.0 * sigma_noncreep**2 / tau_noncreep])
    return a, b, g, qc


def _discretise(a: FloatArray, b: FloatArray, g: FloatArray, qc: FloatArray,
                dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Zero-order hold ``(Φ, Γ)`` and Van Loan's process-noise covariance ``Q_d``."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a * dt, b * dt
    e = linalg.expm(big)
    phi, gam = e[:n, :n], e[:n, n:]
    vl = np.zeros((2 * n, 2 * n))  # Van Loan (1978): expm([[-A, G Qc G^T], [0, A^T]] dt)
    vl[:n, :n], vl[:n, n:], vl[n:, n:] = -a * dt, g @ qc @ g.T * dt, a.T * dt
    ev = linalg.expm(vl)
    qd = ev[n:, n:].T @ ev[:n, n:]
    return phi, gam, 0.5 * (qd + qd.T)


def build_bank(vehicle: VehicleParams, speed_mps: float, rate_hz: float, slope_factors: FloatArray = SLOPE_FACTORS,
               sigma_y: float = 3e-5, sigma_v: float = 6e-4, sigma_noncreep: float = SIGMA_NONCREEP_N,
               tau_noncreep: float = TAU_NONCREEP_S) -> FilterBank:
    """Discretise every hypothesis and solve its steady-state Kalman filter (DARE).

    Parameters
    ----------
    vehicle : VehicleParams
    speed_mps, rate_hz : float
        Speed [m/s] and sample rate [Hz].
    slope_factors : ndarray
        Hypotheses f22_h / f22_Kalker.
    sigma_y, sigma_v : float
        Measurement noise of the band-passed position [m] and velocity [m/s].
    sigma_noncreep, tau_noncreep : float
        The non-creep force state's standard deviation [N] and correlation time [s].
    """
    dt = 1.0 / rate_hz
    f22k = kalker_f22(vehicle)
    hs = np.asarray(slope_factors, dtype=np.float64)
    nh = hs.size
    phi = np.empty((nh, N_STATES, N_STATES))
    gamma = np.empty((nh, N_STATES, 3))
    q = np.empty((nh, N_STATES, N_STATES))
    pp = np.empty((nh, N_STATES, N_STATES))
    pq = np.empty((nh, N_STATES, N_STATES))
    gain = np.empty((nh, N_STATES, N_MEAS))
    s_inv = np.empty((nh, N_MEAS, N_MEAS))
    logdet = np.empty(nh)
    r = np.diag([sigma_y**2, sigma_v**2])
    h_mat = np.eye(N_MEAS, N_STATES)
    for i, s in enumerate(hs):
        a, b, g, qc = continuous_model(vehicle, speed_mps, float(s), f22k, sigma_noncreep, tau_noncreep)
        phi[i], gamma[i], q[i] = _discretise(a, b, g, qc, dt)
        p = linalg.solve_discrete_are(phi[i].T, h_mat.T, q[i], r)  # prior covariance
        s_cov = h_mat @ p @ h_mat.T + r
        kk = p @ h_mat.T @ np.linalg.inv(s_cov)
        pp[i] = p
        pq[i] = (np.eye(N_STATES) - kk @ h_mat) @ p
        gain[i] = kk
        s_inv[i] = np.linalg.inv(s_cov)
        logdet[i] = float(np.linalg.slogdet(s_cov)[1])
    return FilterBank(hs, phi, gamma, q, h_mat, r, pp, pq, gain, s_inv, logdet, float(speed_mps), float(rate_hz))


@numba.njit(cache=False)
def _bank_kernel(z: np.ndarray, u: np.ndarray, phi: np.ndarray, gamma: np.ndarray, gain: np.ndarray,
                 s_inv: np.ndarray, x: np.ndarray, quad: np.ndarray, steps: np.ndarray) -> None:  # pragma: no cover - jitted
    """Run every steady-state filter over one block, in place.

    ``x`` (h, n): posterior states, updated; ``quad`` (h,): += Σ νᵀ S⁻¹ ν; ``steps`` (n_samples, h):
    νᵀ S⁻¹ ν per sample. Per sample and hypothesis (H = [I₂ 0]):
    x⁻ = Φ x + Γ u, ν = z − H x⁻, x = x⁻ + K ν.
    """
    n = z.shape[0]
    nh = phi.shape[0]
    ns = phi.shape[1]
    nu = gamma.shape[2]
    xp = np.empty(ns)
    for k in range(n):
        for h in range(nh):
            for i in range(ns):
                acc = 0.0
                for j in range(ns):
                    acc += phi[h, i, j] * x[h, j]
                for j in range(nu):
                    acc += gamma[h, i, j] * u[k, j]
                xp[i] = acc
            n0 = z[k, 0] - xp[0]
            n1 = z[k, 1] - xp[1]
            for i in range(ns):
                x[h, i] = xp[i] + gain[h, i, 0] * n0 + gain[h, i, 1] * n1
            d = n0 * (s_inv[h, 0, 0] * n0 + s_inv[h, 0, 1] * n1) + n1 * (s_inv[h, 1, 0] * n0 + s_inv[h, 1, 1] * n1)
            quad[h] += d
            steps[k, h] = d


#: Hypotheses per group of :func:`_bank_quad_kernel`'s inner loop (a compile-time trip count).
_LANES = 16


@numba.njit(cache=True)
def _bank_quad_kernel(y_w: np.ndarray, v_w: np.ndarray, psi_w: np.ndarray, y_bp: np.ndarray, v_bp: np.ndarray,
                      phi: np.ndarray, gamma: np.ndarray, gain: np.ndarray, s_inv: np.ndarray, x: np.ndarray,
                      quad: np.ndarray) -> None:  # pragma: no cover - jitted
    """:func:`_bank_kernel` for 3 states and 3 inputs, without the per-sample terms: ``x`` and ``quad`` only.

    ``z = [y_w, v_w]`` and ``u = [psi_w, y_bp, v_bp]`` come as the observer's signals (n,), so
    that no (n, 2) and (n, 3) copies are stacked per block.

    The same operations in the same order for every hypothesis and sample (the floats are
    identical, tested).  The hypotheses are independent, so each sample updates all of them in
    one loop over hypotheses (coefficients ``c[j, h]`` and states copied in once per block): the
    CPU overlaps their chains of dependent additions, where one hypothesis over the whole block
    after another left it waiting on a single chain (1.5× faster on 12 hypotheses).  That loop
    has :data:`_LANES` iterations, a count known when compiling, so the compiler turns it into
    vector instructions, one lane per hypothesis (it did not for a run-time count of 12: 3× faster).
    The hypotheses go through the block in groups of that many, the last padded with zero
    coefficients (its spare lanes are not copied out).
    """
    n = y_w.shape[0]
    nh = phi.shape[0]
    groups = -(-nh // _LANES)
    c = np.zeros((groups, 28, _LANES))
    state = np.zeros((groups, 4, _LANES))  # x0, x1, x2, quad per lane
    for h in range(nh):
        g, lane = divmod(h, _LANES)
        for i in range(3):
            for j in range(3):
                c[g, 3 * i + j, lane] = phi[h, i, j]
                c[g, 9 + 3 * i + j, lane] = gamma[h, i, j]
            c[g, 18 + 2 * i, lane] = gain[h, i, 0]
            c[g, 19 + 2 * i, lane] = gain[h, i, 1]
        c[g, 24, lane], c[g, 25, lane] = s_inv[h, 0, 0], s_inv[h, 0, 1]
        c[g, 26, lane], c[g, 27, lane] = s_inv[h, 1, 0], s_inv[h, 1, 1]
        state[g, 0, lane], state[g, 1, lane], state[g, 2, lane], state[g, 3, lane] = x[h, 0], x[h, 1], x[h, 2], quad[h]
    for g in range(groups):
        cg = c[g]
        s0, s1, s2, sq = state[g, 0], state[g, 1], state[g, 2], state[g, 3]
        for k in range(n):
            u0, u1, u2 = psi_w[k], y_bp[k], v_bp[k]
            w0, w1 = y_w[k], v_w[k]
            for h in range(_LANES):
                x0, x1, x2 = s0[h], s1[h], s2[h]
                a0 = 0.0
                a0 += cg[0, h] * x0
                a0 += cg[1, h] * x1
                a0 += cg[2, h] * x2
                a0 += cg[9, h] * u0
                a0 += cg[10, h] * u1
                a0 += cg[11, h] * u2
                a1 = 0.0
                a1 += cg[3, h] * x0
                a1 += cg[4, h] * x1
                a1 += cg[5, h] * x2
                a1 += cg[12, h] * u0
                a1 += cg[13, h] * u1
                a1 += cg[14, h] * u2
                a2 = 0.0
                a2 += cg[6, h] * x0
                a2 += cg[7, h] * x1
                a2 += cg[8, h] * x2
                a2 += cg[15, h] * u0
                a2 += cg[16, h] * u1
                a2 += cg[17, h] * u2
                n0 = w0 - a0
                n1 = w1 - a1
                s0[h] = a0 + cg[18, h] * n0 + cg[19, h] * n1
                s1[h] = a1 + cg[20, h] * n0 + cg[21, h] * n1
                s2[h] = a2 + cg[22, h] * n0 + cg[23, h] * n1
                sq[h] += n0 * (cg[24, h] * n0 + cg[25, h] * n1) + n1 * (cg[26, h] * n0 + cg[27, h] * n1)
    for h in range(nh):
        g, lane = divmod(h, _LANES)
        x[h, 0], x[h, 1], x[h, 2], quad[h] = state[g, 0, lane], state[g, 1, lane], state[g, 2, lane], state[g, 3, lane]


def run_bank(bank: FilterBank, z: FloatArray, u: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Fast path: all hypotheses over one block.

    Parameters
    ----------
    bank : FilterBank
    z : ndarray (n, 2)
        Measurements [y_w, ẏ_w].
    u : ndarray (n, 3)
        Inputs [ψ_w, y_bp, ẏ_bp].
    x : ndarray (h, 3)
        Posterior states at the start; updated in place.

    Returns
    -------
    quad : ndarray (h,)
        Σ_k ν_kᵀ S_h⁻¹ ν_k over the block.
    loglik_steps : ndarray (n, h)
        Gaussian log-likelihood of every sample's innovation, −½(νᵀS⁻¹ν + ln det 2πS).
    """
    zz = np.ascontiguousarray(z, dtype=np.float64)
    uu = np.ascontiguousarray(u, dtype=np.float64)
    quad = np.zeros(bank.phi.shape[0])
    steps = np.empty((zz.shape[0], bank.phi.shape[0]))
    _bank_kernel(zz, uu, bank.phi, bank.gamma, bank.gain, bank.s_inv, x, quad, steps)
    loglik = -0.5 * (steps + bank.logdet_s[None, :] + 2.0 * math.log(2.0 * math.pi))
    return quad, loglik


def mmae_probabilities(loglik_steps: FloatArray, prior: FloatArray | None = None) -> FloatArray:
    """Exact MMAE recursion p_h ∝ p_h,0 Π_k N(ν_k; 0, S_h) (= IMM with an identity switching matrix).

    Parameters
    ----------
    loglik_steps : ndarray (n, h)
        Per-sample log-likelihoods from :func:`run_bank`.
    prior : ndarray (h,), optional
        Initial probabilities (default uniform).

    Returns
    -------
    ndarray (n, h)
        Probabilities after each sample.
    """
    nh = loglik_steps.shape[1]
    p0 = np.full(nh, 1.0 / nh) if prior is None else np.asarray(prior, dtype=np.float64)
    cum = np.log(p0)[None, :] + np.cumsum(loglik_steps, axis=0)
    cum -= cum.max(axis=1, keepdims=True)
    w = np.exp(cum)
    return w / w.sum(axis=1, keepdims=True)


def tempered_probabilities(quad: FloatArray, n_samples: int, logdet_sum: FloatArray, n_effective: float) -> FloatArray:
    """Window probabilities with the innovation scale profiled out and the likelihood tempered.

    ln L_h = −(N d / 2) ln(Q_h / (N d)) − ½ Σ ln det S_h (the maximum over a common scale factor of
    every S_h), multiplied by ``n_effective / N`` (independent samples in the band over the window).

    Parameters
    ----------
    quad : ndarray (h,)
        Σ νᵀ S⁻¹ ν over the window.
    n_samples : int
        N, samples in the window.
    logdet_sum : ndarray (h,)
        Σ ln det S_h over the window's samples.
    n_effective : float
        Independent samples, 2·bandwidth·duration.
    """
    d = 2.0
    ll = -(n_samples * d / 2.0) * np.log(np.maximum(quad, 1e-300) / (n_samples * d)) - 0.5 * logdet_sum
    ll *= n_effective / n_samples
    ll -= np.maximum.reduce(ll)  # ll.max() and w.sum() without their Python wrappers (12 values)
    w = np.exp(ll)
    return w / np.add.reduce(w)


def _window_sum(terms: tuple[FloatArray, ...]) -> FloatArray:
    """``np.sum(terms, axis=0)`` of a few equal arrays of two elements or more, without stacking them.

    numpy adds them one after another from 0.0 (the reduction runs along the other axis), as here.
    """
    total = 0.0 + terms[0]
    for term in terms[1:]:
        total += term
    return total


#: Filter banks per (vehicle, hypotheses), then per (speed step, rate, σ_y, σ_v): per process.
_BANKS: dict[tuple, dict[tuple[float, float, float, float], FilterBank]] = {}


class MultipleModelEstimator:
    """Bank of steady-state Kalman filters over lateral creep-coefficient hypotheses (module notes).

    Parameters
    ----------
    vehicle : VehicleParams
        The vehicle class's parameters.
    table : CalibrationTable or None
        Statistic → μ; ``None``: statistic only, mu NaN with reason ``"uncalibrated"``.
    grade : SensorGrade
        Noise densities for the noise floors (default MEMS).
    slope_factors : ndarray
        Hypotheses f22_h / f22_Kalker (default :data:`SLOPE_FACTORS`).

    Notes
    -----
    ``statistic`` = exp(Σ p_h ln s_h), the probability-weighted f22 / f22_Kalker over the last
    :data:`WINDOW_S` s (increasing with μ). ``quality`` = (½ + ½ · concentration of p) × the shares
    of ẏ_w/V's and ψ_w's power above the sensor noise × (½ + ½ · the force's share), halved where
    the calibration is extrapolated. Abstains ("excitation") when less than half of ẏ_w/V's or
    ψ_w's power is signal.
    """

    name: ClassVar[str] = "mm"
    required_channels: ClassVar[tuple[str, ...]] = WheelsetObserver.CHANNELS
    window_s: ClassVar[int] = WINDOW_S

    def __init__(self, vehicle: VehicleParams, table: CalibrationTable | None = None, grade: SensorGrade = MEMS,
                 slope_factors: FloatArray = SLOPE_FACTORS) -> None:
        self.vehicle = vehicle
        self.table = table
        self.slope_factors = np.asarray(slope_factors, dtype=np.float64)
        self.observer = WheelsetObserver(vehicle, grade)
        # Banks depend only on the vehicle, the hypotheses and the noise (in the key of each bank):
        # shared by every instance of the class, so a new vehicle does not solve them again.
        self._banks = _BANKS.setdefault((repr(vehicle), tuple(self.slope_factors.tolist())), {})
        self._x = np.zeros((self.slope_factors.size, N_STATES))
        # per second: [Σ νᵀS⁻¹ν; N ln det S] per hypothesis (2, h), N, Σ ξ², Σ F², distance, duration, Σ (ẏ/V)², Σ ψ²
        self._sums: deque[tuple[FloatArray, int, float, float, float, float, float, float]] = deque(maxlen=WINDOW_S)
        self._warm = 0
        self._rate: float | None = None
        self._nominal = int(np.argmin(np.abs(np.log(self.slope_factors / NOMINAL_SLOPE))))
        self._log_slopes = np.log(self.slope_factors)
        #: Hypothesis probabilities of the last full window.
        self.probabilities: FloatArray = np.full(self.slope_factors.size, np.nan)
        #: RMS normalised innovation of the nominal dry filter over the last window (paper 001's error).
        self.innovation_ratio: float = math.nan

    def reset(self) -> None:
        self.observer.reset()
        self._x[:] = 0.0
        self._sums.clear()
        self._warm = 0

    def bank(self, speed_mps: float, rate_hz: float) -> FilterBank:
        """The cached filter bank for a speed (rounded to :data:`SPEED_STEP_MPS`) and rate."""
        pos_noise, vel_noise = self.observer.kinematic_noise()
        sigma_y, sigma_v = max(pos_noise, 1e-6), max(vel_noise, 1e-5)
        key = (round(speed_mps / SPEED_STEP_MPS) * SPEED_STEP_MPS, float(rate_hz), sigma_y, sigma_v)
        if key not in self._banks:
            self._banks[key] = build_bank(self.vehicle, key[0], rate_hz, self.slope_factors, sigma_y=sigma_y, sigma_v=sigma_v)
        return self._banks[key]

    def push(self, block: SampleBlock) -> list[Indication]:
        t_mid = block.t0_s + 0.5 * block.duration_s
        if block.n_samples == 0:
            return []
        problem = screen(block, self.required_channels, MIN_SPEED_MPS)
        if problem is not None:
            self.reset()
            return [abstain(t_mid, problem, speed_mps=block.speed_mps)]
        if self._rate is not None and block.rate_hz != self._rate:
            self.reset()
        self._rate = block.rate_hz
        sig = self.observer.process(block)
        bank = self.bank(block.speed_mps, block.rate_hz)
        nh, n_block = bank.phi.shape[0], sig.force.size
        terms = np.zeros((2, nh))  # run_bank without the per-sample log-likelihoods (unused here)
        quad = terms[0]
        if bank.phi.shape[1:] == (3, 3) and bank.gamma.shape[2] == 3:
            _bank_quad_kernel(sig.y_w, sig.v_w, sig.psi_w, sig.y_bp, sig.v_bp, bank.phi, bank.gamma, bank.gain,
                              bank.s_inv, self._x, quad)
        else:
            z = np.column_stack([sig.y_w, sig.v_w])
            u = np.column_stack([sig.psi_w, sig.y_bp, sig.v_bp])
            _bank_kernel(z, u, bank.phi, bank.gamma, bank.gain, bank.s_inv, self._x, quad, np.empty((n_block, nh)))
        self._warm += 1
        if self._warm <= WARMUP_S:
            return [abstain(t_mid, "window", speed_mps=block.speed_mps)]
        kin = sig.v_w / block.speed_mps
        np.multiply(bank.logdet_s, n_block, out=terms[1])
        self._sums.append((terms, n_block, float(sig.creepage @ sig.creepage), float(sig.force @ sig.force),
                           block.speed_mps * block.duration_s, block.duration_s, float(kin @ kin),
                           float(sig.psi_w @ sig.psi_w)))
        t_end = block.t0_s + block.duration_s
        columns = list(zip(*self._sums))  # each window sum adds the seconds in order, as sum() over them did
        duration = sum(columns[5])
        t_centre = t_end - 0.5 * duration
        speed = sum(columns[4]) / duration
        if len(self._sums) < WINDOW_S:
            return [abstain(t_centre, "window", speed_mps=speed)]
        if curve_radius(block) < MIN_RADIUS_M:
            return [abstain(t_centre, "curve", speed_mps=speed)]
        n = sum(columns[1])
        quad_w, logdet_w = _window_sum(columns[0])
        ms_f = sum(columns[3]) / n
        ms_kin = sum(columns[6]) / n
        ms_psi = sum(columns[7]) / n
        floor_f, _ = self.observer.noise_floor(speed)
        floor_kin, floor_psi = self.observer.kinematic_floors(speed)
        # gate on the excitation of the wheelset's motion, not on the creepage: a tiny creepage with
        # a well-excited wheelset is what high creep stiffness looks like
        q_kin, q_psi = snr_quality(ms_kin, floor_kin), snr_quality(ms_psi, floor_psi)
        if q_kin < MIN_SIGNAL_SHARE or q_psi < MIN_SIGNAL_SHARE:
            return [abstain(t_centre, "excitation", speed_mps=speed)]
        n_eff = 2.0 * (BAND_HZ[1] - BAND_HZ[0]) * duration
        p = tempered_probabilities(quad_w, n, logdet_w, n_eff)
        self.probabilities = p
        self.innovation_ratio = float(math.sqrt(quad_w[self._nominal] / (2.0 * n)))
        stat = float(math.exp(np.dot(p, self._log_slopes)))
        positive = p[p > 0]
        entropy = -float(np.add.reduce(positive * np.log(positive)))  # np.sum without its wrapper
        concentration = 1.0 - entropy / math.log(p.size)
        quality = (0.5 + 0.5 * concentration) * q_kin * q_psi * (0.5 + 0.5 * snr_quality(ms_f, floor_f))
        return [_calibrated(t_centre, stat, quality, speed, self.table)]
