"""Model-based adhesion estimator: a Kalman–Bucy filter on the leading wheelset (seed paper 000, §2).

Chain, per vehicle, per 1 s block (travel order, ``w1`` leading):

1. **Drift-free band-pass integration** of the four inertial channels ``w1.ay``, ``w1.wz``,
   ``b1.ay``, ``b1.wz`` (paper §2.3: "positions and velocities … derived from accelerometers and
   yaw rate gyros").  One band-pass ``H(s)`` = 3rd-order Butterworth high-pass × 2nd-order
   Butterworth low-pass, applied as ``H/s²`` (acceleration → position), ``H/s`` (acceleration →
   velocity, rate → angle), ``H`` (rate → rate) and ``s H`` (rate → yaw acceleration).  The
   high-pass has three zeros at ``s = 0``, so even ``H/s²`` has zero gain at DC: a constant
   accelerometer or gyro bias gives *no* offset in any integrated signal, and a slowly drifting
   bias is attenuated by ``(f/f_low)`` or more.  Because *every* channel goes through the same
   ``H``, the wheelset's linear equations hold exactly between the band-passed signals (an LTI
   filter commutes with the LTI model): the filter then estimates ``H·F`` and ``H·M``, the
   band-passed lumped force and moment — which is what a moving RMS needs anyway (the quasi-static
   curving moment is removed, the dynamic part kept).
2. **Kalman–Bucy filter** (paper eqs. 2.3, 2.9, 2.10) on :mod:`.wheelset_model`: states
   ``[y_w, y_w', ψ_w, ψ_w', F, M]``, ``F`` and ``M`` random walks of high intensity, bogie
   positions/velocities as inputs, wheelset positions/velocities as measurements.  Steady-state
   gain from the continuous algebraic Riccati equation (``solve_continuous_are``), over a speed
   grid (the random-walk intensity scales with speed, because the excitation band does,
   ``f = V/λ``), interpolated in speed; the closed-loop filter
   ``x̂' = (A - K C) x̂ + B u + K z`` is discretised exactly (matrix exponential, inputs held
   over a sample) and run as a fixed linear recursion over the whole block in one compiled loop.
   ``gain="dare"`` instead uses the discrete-time steady-state filter of the same sampled problem
   (identical to a per-sample ``filterpy.kalman.KalmanFilter`` predict + update at steady state;
   used to check the fast path).
3. **Post-processing** (paper §2.4, Table 2): over a 5 s moving window, the RMS of the estimated
   moment ``M`` divided by the RMS of the wheelset yaw acceleration ``ψ̈_w`` (``s H`` applied to
   ``w1.wz``), looked up in the vehicle's :class:`~.calibration.CalibrationTable`.  The statistic
   is an effective yaw inertia [kg m² = N m/(rad/s²)]; it *increases* with μ.
   :class:`ModelBasedForceEstimator` is the same with the lumped lateral force ``F`` over the
   wheelset lateral acceleration ``ÿ_w`` [kg].

Why band-passed positions rather than accelerations as measurements: with ``F``, ``M`` random
walks and only accelerations/rates measured, ``(ψ_w + δ, M + k_ψ δ)`` is an unobservable
direction (and likewise laterally), so the moment estimate would carry an arbitrary drifting
offset; with band-passed positions the pair is observable and the offset is zero by
construction.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numba
import numpy as np
import numpy.typing as npt
from scipy import fft, linalg, signal

from estimator.estimation.base import MIN_RATE_HZ, Indication, SampleBlock, abstain
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation.numpy_scalars import np_clip, np_mean
from estimator.estimation.signals import SosBank
from estimator.estimation.wheelset_model import WheelsetModel, leading_wheelset_model
from estimator.estimation.windows import MovingMeanSquare
from estimator.vehicles.params import VehicleParams

FloatArray = npt.NDArray[np.float64]

#: Channels (travel order) the estimator needs.
CHANNELS: tuple[str, ...] = ("w1.ay", "w1.wz", "b1.ay", "b1.wz")
#: Denominators of the statistic: band-passed signal and the default excitation threshold (its unit).
NORMALISERS: dict[str, tuple[str, float]] = {
    "yaw_acceleration": ("w1.ddpsi", 0.02),  # rad/s², seed paper 000 §2.4
    "yaw_angle": ("w1.psi", 2e-5),  # rad
    "lateral_acceleration": ("w1.ddy", 0.02),  # m/s²
}


# --------------------------------------------------------------------------- band-pass integration
def band_pass_integrator_sos(rate_hz: float, f_low_hz: float, f_high_hz: float, power: int) -> FloatArray:
    """Second-order sections of ``s^power · H(s)`` discretised at ``rate_hz`` (bilinear transform).

    ``H(s)`` is a 3rd-order Butterworth high-pass at ``f_low_hz`` times a 2nd-order Butterworth
    low-pass at ``f_high_hz``; ``power`` = -2 (double integration), -1 (integration), 0 (band-pass)
    or +1 (differentiation).  The bilinear transform is a substitution ``s → 2 f_s (z-1)/(z+1)``,
    so the four discretised filters keep exactly the trapezoidal-integrator relation between
    each other (the model's kinematic rows stay consistent).

    Parameters
    ----------
    rate_hz : float
        Sample rate [Hz].
    f_low_hz, f_high_hz : float
        Band edges [Hz]; ``f_high_hz`` below Nyquist.
    power : int
        -2 … 1.

    Returns
    -------
    ndarray (n_sections, 6)
    """
    if not -2 <= power <= 1:
        raise ValueError("power must be -2, -1, 0 or 1")
    if not 0 < f_low_hz < f_high_hz < rate_hz / 2:
        raise ValueError("need 0 < f_low < f_high < rate/2")
    # Designed once per process: every reset of every vehicle's estimator rebuilds its filters.
    return _band_pass_integrator_sos(float(rate_hz), float(f_low_hz), float(f_high_hz), int(power)).copy()


@functools.lru_cache(maxsize=64)
def _band_pass_integrator_sos(rate_hz: float, f_low_hz: float, f_high_hz: float, power: int) -> FloatArray:
    z_hp, p_hp, k_hp = signal.butter(3, 2 * math.pi * f_low_hz, "high", analog=True, output="zpk")
    _, p_lp, k_lp = signal.butter(2, 2 * math.pi * f_high_hz, "low", analog=True, output="zpk")
    n_zeros = len(z_hp) + power  # the high-pass's zeros at s = 0, minus one per integration
    zeros = np.zeros(n_zeros)
    poles = np.concatenate([p_hp, p_lp])
    z_d, p_d, k_d = signal.bilinear_zpk(zeros, poles, k_hp * k_lp, rate_hz)
    return signal.zpk2sos(z_d, p_d, k_d)


#: Band (fractions of the sample rate) where each channel's white-noise floor is measured.
NOISE_BAND: tuple[float, float] = (0.25, 0.33)
_NOISE_FLOOR_BIAS: dict[tuple[float, int, int], float] = {}


def band_periodogram(x: FloatArray, rate_hz: float) -> FloatArray:
    """One second's periodogram in :data:`NOISE_BAND`, as per-sample white-noise variance per bin.

    The first difference is taken before the (Hann) periodogram: it whitens the large
    low-frequency motion (``|2 sin(π f/f_s)|``: ×0.13 at 4 Hz, ×1.6 at 58 Hz at 200 Hz) so that
    window leakage of the dynamics cannot fill the band; the factor is divided out per bin.  The
    one-sided density ``S`` is converted to per-sample variance ``S f_s / 2``.

    ``x`` is one channel (n,) or several, one per row (k, n): each row's result is the one it
    gives alone (bit for bit, tested); one call for the estimator's four channels saves the
    per-call cost of a dozen numpy functions on 200 samples.
    """
    x = np.asarray(x, np.float64)
    if x.ndim in (1, 2) and 8 <= x.shape[-1] - 1 <= _PAIRWISE_MAX:
        # The same floats as below in two compiled loops around the FFT (a dozen numpy calls on
        # 200 samples cost twice the FFT): difference, mean and window; the band's power.
        window, scale, band, whitening = _periodogram_plan(x.shape[-1] - 1, float(rate_hz))
        rows = x if x.ndim == 2 else x[None, :]
        power = _band_power(fft.rfft(_windowed_differences(rows, window), axis=-1), band, scale, whitening, float(rate_hz))
        return power if x.ndim == 2 else power[0]
    d = np.diff(x)
    if d.shape[-1] < 8:  # too short for a band: scipy's own handling of tiny segments
        if d.ndim > 1:
            return np.array([band_periodogram(row, rate_hz) for row in x])
        f, p = signal.welch(d, fs=rate_hz, nperseg=d.size, detrend="constant")
        band = (f >= NOISE_BAND[0] * rate_hz) & (f <= NOISE_BAND[1] * rate_hz)
        return p[band] / (2 * np.sin(np.pi * f[band] / rate_hz)) ** 2 * rate_hz / 2
    # The same one-segment Welch estimate (Hann, constant detrend, one-sided density), computed
    # directly: scipy.signal.welch's set-up costs ten times the FFT of 200 samples.
    window, scale, band, whitening = _periodogram_plan(d.shape[-1], float(rate_hz))
    spectrum = fft.rfft((d - d.mean(axis=-1, keepdims=True)) * window, axis=-1)[..., band]
    return (spectrum.real**2 + spectrum.imag**2) * scale / whitening * rate_hz / 2


#: Longest segment whose mean the compiled periodogram sums as numpy does (one pairwise sum per row;
#: numpy may split much longer rows into buffers).
_PAIRWISE_MAX = 4096


@numba.njit(cache=True, fastmath=False)
def _pairwise_sum(a, lo, n):  # pragma: no cover - compiled
    """numpy's ``pairwise_sum`` of ``a[lo:lo + n]`` (as :func:`.numpy_scalars._pairwise`).

    numpy halves a segment longer than 128 (at a multiple of 8) and adds the halves' sums; the
    halving runs here on an explicit stack, because numba cannot cache a recursive function.
    """
    seg_lo = np.empty(64, np.int64)
    seg_n = np.empty(64, np.int64)
    left = np.empty(64)  # per pending split: its left half's sum, once done
    left_done = np.zeros(64, np.bool_)
    top = 0
    seg_lo[0], seg_n[0] = lo, n
    while True:
        while seg_n[top] > 128:  # descend to the segment's first leaf
            half = seg_n[top] // 2
            half -= half % 8
            left_done[top] = False
            seg_lo[top + 1], seg_n[top + 1] = seg_lo[top], half
            top += 1
        value = _pairwise_leaf(a, seg_lo[top], seg_n[top])
        while True:  # climb: a left half waits for its right half, a right half completes its split
            if top == 0:
                return value
            top -= 1
            if not left_done[top]:
                left[top], left_done[top] = value, True
                half = seg_n[top] // 2
                half -= half % 8
                seg_lo[top + 1], seg_n[top + 1] = seg_lo[top] + half, seg_n[top] - half
                top += 1
                break
            value = left[top] + value


@numba.njit(cache=True, fastmath=False)
def _pairwise_leaf(a, lo, n):  # pragma: no cover - compiled
    """numpy's ``pairwise_sum`` of at most 128 values: a plain loop below 8, else eight partial sums."""
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    end = lo + n - (n % 8)
    for i in range(lo + 8, end, 8):
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(end, lo + n):
        res += a[i]
    return res


@numba.njit(cache=True, fastmath=False)
def _windowed_differences(x, window):  # pragma: no cover - compiled
    """``(d - d.mean(axis=-1, keepdims=True)) * window`` with ``d = np.diff(x)``, row by row."""
    k, n = x.shape[0], x.shape[1] - 1
    out = np.empty((k, n))
    d = np.empty(n)
    for r in range(k):
        for i in range(n):
            d[i] = x[r, i + 1] - x[r, i]
        mean = (0.0 + _pairwise_sum(d, 0, n)) / n  # np.mean: 0.0 + the pairwise sum, over the count
        for i in range(n):
            out[r, i] = (d[i] - mean) * window[i]
    return out


@numba.njit(cache=True, fastmath=False)
def _band_power(spectrum, band, scale, whitening, rate_hz):  # pragma: no cover - compiled
    """``(|spectrum[:, band]|²) * scale / whitening * rate_hz / 2`` in numpy's order of operations."""
    out = np.empty((spectrum.shape[0], band.shape[0]))
    for r in range(spectrum.shape[0]):
        for b in range(band.shape[0]):
            z = spectrum[r, band[b]]
            out[r, b] = (z.real * z.real + z.imag * z.imag) * scale / whitening[b] * rate_hz / 2.0
    return out


@functools.lru_cache(maxsize=32)
def _periodogram_plan(n: int, rate_hz: float) -> tuple[FloatArray, float, FloatArray, FloatArray]:
    """Window, density scale (one-sided: the band holds neither DC nor Nyquist), band bins, whitening."""
    window = signal.get_window("hann", n)
    f = fft.rfftfreq(n, 1.0 / rate_hz)
    band = np.flatnonzero((f >= NOISE_BAND[0] * rate_hz) & (f <= NOISE_BAND[1] * rate_hz))
    return window, 2.0 / (rate_hz * float(window @ window)), band, (2 * np.sin(np.pi * f[band] / rate_hz)) ** 2


def noise_floor(periodograms: list[FloatArray] | FloatArray, rate_hz: float) -> float:
    """Per-sample variance of the white-noise floor from one or more seconds' band periodograms.

    The seconds are averaged bin by bin, then the **median over bins** is taken: a few tonal
    lines (wheel harmonics, corrugation, a simulator's grid frequency) fill a few bins and do not
    raise it.  The median's bias for white noise (it depends on the number of seconds and bins)
    is removed with a factor computed once, deterministically, by the same procedure on white
    noise.
    """
    stack = np.atleast_2d(np.asarray(periodograms, np.float64))
    k, n_bins = stack.shape
    return float(np.median(stack.mean(axis=0))) / _noise_floor_bias(rate_hz, k, n_bins)


def noise_floors(stack: FloatArray, rate_hz: float) -> list[float]:
    """:func:`noise_floor` of several channels at once: ``stack`` (channels, seconds, bins).

    The same floats as ``[noise_floor(stack[c], rate_hz) for c ...]`` (tested): the seconds are
    averaged in the same order, and the median of a row of a few dozen bins is taken in Python
    (``np.median``'s set-up is most of its cost at this size).
    """
    _, k, n_bins = stack.shape
    bias = _noise_floor_bias(rate_hz, k, n_bins)
    out = []
    for row in stack.mean(axis=1).tolist():
        if any(map(math.isnan, row)):  # NaN: np.median's answer
            out.append(math.nan)
            continue
        row.sort()
        half = n_bins // 2
        # np.median: the middle value, or the mean of the two middle ones (0.0 + a + b) / 2
        median = row[half] if n_bins % 2 else (0.0 + (row[half - 1] + row[half])) / 2
        out.append(median / bias)
    return out


def window_noise_floors(seconds: list[FloatArray], rate_hz: float) -> list[float]:
    """:func:`noise_floors` of a window of seconds, each second's band periodograms (channels, bins).

    The same floats as ``noise_floors`` of the stack (channels, seconds, bins) (tested): with two
    bins or more numpy's mean over the seconds adds them one after another, as the compiled loop
    does, which also takes each channel's median (no stack of the window built per call).
    """
    first = seconds[0]
    if first.ndim != 2 or first.shape[1] < 2:  # one bin: numpy sums the seconds pairwise
        return noise_floors(np.array([[second[c] for second in seconds] for c in range(first.shape[0])]), rate_hz)
    bias = _noise_floor_bias(rate_hz, len(seconds), first.shape[1])
    return [m if math.isnan(m) else m / bias for m in _window_medians(np.array(seconds)).tolist()]


@numba.njit(cache=True, fastmath=False)
def _window_medians(stack):  # pragma: no cover - compiled
    """Per channel, the median over bins of the mean over seconds of ``stack`` (seconds, channels, bins).

    NaN where a mean is NaN (as np.median); the means add the seconds in order, then divide.
    """
    k, n_channels, n_bins = stack.shape
    out = np.empty(n_channels)
    row = np.empty(n_bins)
    half = n_bins // 2
    for c in range(n_channels):
        nan = False
        for b in range(n_bins):
            acc = stack[0, c, b]
            for t in range(1, k):
                acc += stack[t, c, b]
            row[b] = acc / k
            nan = nan or math.isnan(row[b])
        if nan:
            out[c] = math.nan
            continue
        for i in range(1, n_bins):  # insertion sort: a few dozen bins (np.sort compiles for seconds)
            v = row[i]
            j = i - 1
            while j >= 0 and row[j] > v:
                row[j + 1] = row[j]
                j -= 1
            row[j + 1] = v
        out[c] = row[half] if n_bins % 2 else (0.0 + (row[half - 1] + row[half])) / 2.0
    return out


def _noise_floor_bias(rate_hz: float, k: int, n_bins: int) -> float:
    """The median's bias for white noise of ``k`` seconds and ``n_bins`` bins (computed once)."""
    key = (float(rate_hz), k, n_bins)
    if key not in _NOISE_FLOOR_BIAS:
        n = int(round(rate_hz))  # blocks are 1 s long; the factor depends only weakly on the length
        rng = np.random.default_rng(12345)
        meds = []
        for _ in range(64):
            white = np.array([band_periodogram(rng.normal(size=n), rate_hz)[:n_bins] for _ in range(k)])
            meds.append(np.median(white.mean(axis=0)))
        _NOISE_FLOOR_BIAS[key] = float(np.mean(meds))
    return _NOISE_FLOOR_BIAS[key]


class BandPassIntegrator:
    """Positions, velocities and accelerations of one body from its lateral accelerometer and gyro.

    Parameters
    ----------
    rate_hz : float
        Sample rate [Hz].
    band_hz : (float, float)
        Band edges of ``H`` [Hz].
    derivative : bool
        Also produce the yaw acceleration ``s H · wz`` [rad/s²].
    """

    #: Outputs, in the order of the filter bank's rows: (name, input row 0 = ay / 1 = wz, power of s).
    OUTPUTS: ClassVar[tuple[tuple[str, int, int], ...]] = (
        ("y", 0, -2), ("dy", 0, -1), ("ddy", 0, 0), ("psi", 1, -1), ("dpsi", 1, 0), ("ddpsi", 1, 1))

    def __init__(self, rate_hz: float, band_hz: tuple[float, float], derivative: bool) -> None:
        lo, hi = band_hz
        hi = min(hi, 0.45 * rate_hz)
        outputs = self.OUTPUTS if derivative else self.OUTPUTS[:-1]
        self.names = tuple(name for name, _, _ in outputs)
        #: Each output's filter (n_sections, 6) and input row (0 = ay, 1 = wz).
        self.sos = [band_pass_integrator_sos(rate_hz, lo, hi, power) for _, _, power in outputs]
        self.source = [row for _, row, _ in outputs]
        # All five or six filters of the body in one compiled call per block.
        self._bank = SosBank(self.sos, self.source)

    def filter_rows(self, ay: FloatArray, wz: FloatArray) -> FloatArray:
        """The outputs of :meth:`__call__` as rows (n_outputs, n), in the order of :attr:`names`."""
        return self._bank(np.array([ay, wz]))

    def __call__(self, ay: FloatArray, wz: FloatArray) -> dict[str, FloatArray]:
        """Band-passed ``y, y', y'', ψ, ψ'`` (and ``ψ''``) [m, m/s, m/s², rad, rad/s, rad/s²]."""
        return dict(zip(self.names, self.filter_rows(ay, wz), strict=True))


# --------------------------------------------------------------------------- filter design
@dataclass(frozen=True)
class NoiseModel:
    """Spectral densities of the Kalman–Bucy design (one-sided, as sensor data sheets quote them).

    Attributes
    ----------
    accel_density : float
        Accelerometer noise density assumed for the gain design [m/s²/√Hz].
    gyro_density : float
        Gyro noise density assumed [rad/s/√Hz].
    reference_hz : float
        Frequency at which the integrated noise is referred to white noise for ``R`` [Hz].
    force_bandwidth_per_mps : float
        Estimation bandwidth of ``F`` and ``M`` per unit speed [Hz/(m/s)] = 1 / shortest
        wavelength tracked [1/m].
    min_bandwidth_hz, max_bandwidth_hz : float
        Clamp of that bandwidth [Hz].
    """

    accel_density: float = 500e-6 * 9.80665
    gyro_density: float = 0.01 * math.pi / 180.0
    reference_hz: float = 30.0
    force_bandwidth_per_mps: float = 0.5
    min_bandwidth_hz: float = 10.0
    max_bandwidth_hz: float = 25.0

    def bandwidth_hz(self, speed_mps: float) -> float:
        return float(np.clip(self.force_bandwidth_per_mps * speed_mps, self.min_bandwidth_hz, self.max_bandwidth_hz))

    def measurement_density(self) -> FloatArray:
        """``R`` [unit²/Hz] of ``z = [y, y', ψ, ψ', y'', ψ'']``: sensor noise integrated or differentiated,
        referred to white noise at the reference frequency."""
        w = 2 * math.pi * self.reference_hz
        na, ng = self.accel_density, self.gyro_density
        # one-sided density n² ↔ two-sided n²/2 (the Riccati equation uses two-sided intensities)
        return 0.5 * np.array([(na / w**2) ** 2, (na / w) ** 2, (ng / w) ** 2, ng**2, na**2, (ng * w) ** 2])

    def process_density(self, model: WheelsetModel, speed_mps: float) -> FloatArray:
        """``Q`` of the random walks ``F``, ``M`` for the bandwidth at this speed.

        Two ways the filter sees a force: quasi-statically through the suspension deflection
        (``M ≈ k_ψ ψ_w`` below the wheelset–bogie resonance, a random walk observed directly with
        density ``k_ψ² r_ψ``: bandwidth ``√(q / (k_ψ² r_ψ))``) and dynamically through the
        velocity (``ψ_w' `` with ``ψ_w'' = M/I``: bandwidth ``(q / (I² r_ψ'))^{1/4}``).  ``q`` is
        the larger of the two intensities that put the bandwidth at ``2π`` × :meth:`bandwidth_hz`.
        """
        r = self.measurement_density()
        w = 2 * math.pi * self.bandwidth_hz(speed_mps)
        q = np.zeros(6)
        q[4] = max(model.lateral_stiffness**2 * r[0] * w**2, model.mass**2 * r[1] * w**4)
        q[5] = max(model.yaw_stiffness**2 * r[2] * w**2, model.yaw_inertia**2 * r[3] * w**4)
        return q


def continuous_gain(model: WheelsetModel, q: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Steady-state Kalman–Bucy gain ``K = P Cᵀ R⁻¹`` from the CARE ``AP + PAᵀ - PCᵀR⁻¹CP + Q = 0``.

    Returns
    -------
    K : ndarray (6, 4)
    P : ndarray (6, 6)
        Steady-state error covariance (model units).
    """
    c = model.C_meas
    p = linalg.solve_continuous_are(model.A.T, c.T, np.diag(q), np.diag(r))
    return p @ c.T @ np.diag(1.0 / r), p


@dataclass(frozen=True)
class DiscreteFilter:
    """A fixed-gain filter as one linear recursion ``x[k] = Φ x[k-1] + G0 w[k] + G1 w[k-1]``.

    ``w = [u; z]``: bogie inputs then wheelset measurements (4 + 6 values per sample).
    """

    phi: FloatArray
    g0: FloatArray
    g1: FloatArray


def discretise_closed_loop(model: WheelsetModel, gain: FloatArray, rate_hz: float) -> DiscreteFilter:
    """Exact (zero-order-hold) discretisation of ``x̂' = (A - K C) x̂ + (B - K D) u + K z`` (paper eq. 2.9)."""
    a_cl = model.A - gain @ model.C_meas
    b_w = np.hstack([model.B - gain @ model.D_meas, gain])
    n, m = b_w.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a_cl
    aug[:n, n:] = b_w
    e = linalg.expm(aug / rate_hz)
    return DiscreteFilter(e[:n, :n].copy(), np.zeros((n, m)), e[:n, n:].copy())


def discrete_problem(model: WheelsetModel, q: FloatArray, r: FloatArray, rate_hz: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The sampled plant of the same problem: ``Φ = e^{AT}``, ``Γ`` (ZOH), ``Q_d`` (Van Loan), ``R_d = R f_s``."""
    t = 1.0 / rate_hz
    n = model.A.shape[0]
    aug = np.zeros((n + 4, n + 4))
    aug[:n, :n] = model.A
    aug[:n, n:] = model.B
    e = linalg.expm(aug * t)
    phi, gam = e[:n, :n].copy(), e[:n, n:].copy()
    vl = np.zeros((2 * n, 2 * n))
    vl[:n, :n] = -model.A
    vl[:n, n:] = np.diag(q)
    vl[n:, n:] = model.A.T
    ev = linalg.expm(vl * t)
    qd = phi @ ev[:n, n:]
    qd = 0.5 * (qd + qd.T)
    return phi, gam, qd, np.diag(r * rate_hz)


def discrete_steady_state(model: WheelsetModel, q: FloatArray, r: FloatArray, rate_hz: float) -> tuple[DiscreteFilter, FloatArray, FloatArray]:
    """Discrete-time steady-state predict/update filter (what ``filterpy`` converges to).

    ``x⁻ = Φ x[k-1] + Γ u[k]``; ``x[k] = x⁻ + K_d (z[k] - D u[k] - C x⁻)`` with ``K_d`` from the DARE.

    Returns
    -------
    DiscreteFilter, K_d (6, 4), P⁻ (6, 6)
    """
    phi, gam, qd, rd = discrete_problem(model, q, r, rate_hz)
    c = model.C_meas
    p = linalg.solve_discrete_are(phi.T, c.T, qd, rd)
    k = p @ c.T @ np.linalg.inv(c @ p @ c.T + rd)
    ikc = np.eye(phi.shape[0]) - k @ c
    g0 = np.hstack([ikc @ gam - k @ model.D_meas, k])
    return DiscreteFilter(ikc @ phi, g0, np.zeros_like(g0)), k, p


@numba.njit(cache=False, fastmath=False)
def _recursion(phi, g0, g1, rows, cols, x0, w_prev):  # pragma: no cover - compiled
    """``x[k] = Φ x[k-1] + G0 w[k] + G1 w[k-1]`` over a block, with ``w[k, j] = rows[cols[j], k]``.

    Reading ``w`` from the filter bank's output rows saves gathering and transposing them per
    block.  Every state row adds its terms in the same order (Φ, then G0 and G1 per input); the
    six states' sums are interleaved (independent chains the CPU overlaps) when there are six.
    """
    n_s = rows.shape[1]
    n = phi.shape[0]
    n_w = cols.shape[0]
    out = np.empty((n_s, n))
    x = x0.copy()
    wp = w_prev.copy()
    wk = np.empty(n_w)
    if n == 6:
        for k in range(n_s):
            for j in range(n_w):
                wk[j] = rows[cols[j], k]
            a0 = a1 = a2 = a3 = a4 = a5 = 0.0
            for j in range(6):
                xj = x[j]
                a0 += phi[0, j] * xj
                a1 += phi[1, j] * xj
                a2 += phi[2, j] * xj
                a3 += phi[3, j] * xj
                a4 += phi[4, j] * xj
                a5 += phi[5, j] * xj
            for j in range(n_w):
                wj, pj = wk[j], wp[j]
                a0 += g0[0, j] * wj + g1[0, j] * pj
                a1 += g0[1, j] * wj + g1[1, j] * pj
                a2 += g0[2, j] * wj + g1[2, j] * pj
                a3 += g0[3, j] * wj + g1[3, j] * pj
                a4 += g0[4, j] * wj + g1[4, j] * pj
                a5 += g0[5, j] * wj + g1[5, j] * pj
            x[0], x[1], x[2], x[3], x[4], x[5] = a0, a1, a2, a3, a4, a5
            out[k, 0], out[k, 1], out[k, 2], out[k, 3], out[k, 4], out[k, 5] = a0, a1, a2, a3, a4, a5
            for j in range(n_w):
                wp[j] = wk[j]
        return out
    xn = np.empty(n)
    for k in range(n_s):
        for j in range(n_w):
            wk[j] = rows[cols[j], k]
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += phi[i, j] * x[j]
            for j in range(n_w):
                acc += g0[i, j] * wk[j] + g1[i, j] * wp[j]
            xn[i] = acc
        for i in range(n):
            x[i] = xn[i]
            out[k, i] = xn[i]
        for j in range(n_w):
            wp[j] = wk[j]
    return out


def run_filter(filt: DiscreteFilter, w: FloatArray, x0: FloatArray, w_prev: FloatArray) -> FloatArray:
    """Run the fixed-gain recursion over a block (the fast path).

    Parameters
    ----------
    filt : DiscreteFilter
    w : ndarray (n, 10)
        ``[u; z]`` per sample.
    x0 : ndarray (6,)
        State after the previous sample.
    w_prev : ndarray (10,)
        Input of the previous sample.

    Returns
    -------
    ndarray (n, 6)
        State estimates after each sample.
    """
    rows = np.ascontiguousarray(np.asarray(w, dtype=np.float64).T)
    return _recursion(filt.phi, filt.g0, filt.g1, rows, _all_columns(rows.shape[0]),
                      np.asarray(x0, np.float64), np.asarray(w_prev, np.float64))


@functools.lru_cache(maxsize=8)
def _all_columns(n: int) -> npt.NDArray[np.intp]:
    return np.arange(n, dtype=np.intp)


class GainSchedule:
    """Steady-state gains over a speed grid, interpolated linearly in speed (continuous or discrete design)."""

    def __init__(self, model: WheelsetModel, noise: NoiseModel, speeds_mps: FloatArray, kind: str = "care") -> None:
        if kind not in ("care", "dare"):
            raise ValueError("gain must be 'care' or 'dare'")
        self.model, self.noise, self.kind = model, noise, kind
        self.speeds = np.asarray(speeds_mps, dtype=np.float64)
        self.r = noise.measurement_density()
        self.q = np.array([noise.process_density(model, v) for v in self.speeds])
        self.gains = np.array([continuous_gain(model, qi, self.r)[0] for qi in self.q]) if kind == "care" else None

    def filter_at(self, speed_mps: float, rate_hz: float) -> DiscreteFilter:
        v = float(np.clip(speed_mps, self.speeds[0], self.speeds[-1]))
        if self.kind == "care":
            assert self.gains is not None
            k = np.empty_like(self.gains[0])
            for i in range(k.shape[0]):
                for j in range(k.shape[1]):
                    k[i, j] = np.interp(v, self.speeds, self.gains[:, i, j])
            return discretise_closed_loop(self.model, k, rate_hz)
        q = np.array([np.interp(v, self.speeds, self.q[:, i]) for i in range(6)])
        return discrete_steady_state(self.model, q, self.r, rate_hz)[0]


#: Columns of ``w = [u; z]``: bogie inputs, then wheelset measurements.
INPUT_SIGNALS: tuple[str, ...] = ("b1.y", "b1.dy", "b1.psi", "b1.dpsi", "w1.y", "w1.dy", "w1.psi", "w1.dpsi", "w1.ddy", "w1.ddpsi")


def _chain(w_int: BandPassIntegrator, b_int: BandPassIntegrator, filt: DiscreteFilter, x0: FloatArray,
           w_prev: FloatArray, channels: dict[str, FloatArray]) -> tuple[FloatArray, dict[str, FloatArray]]:
    """Band-pass integration of the four :data:`CHANNELS` (a mapping), then the filter (the whole linear chain)."""
    names = _chain_names(w_int.names, b_int.names)
    inputs = np.array([channels[c] for c in CHANNELS], dtype=np.float64)
    x, rows = _chain_rows(_chain_bank(w_int, b_int), _input_rows(names), filt, x0, w_prev, inputs)
    return x, dict(zip(names, rows, strict=True))


def _chain_bank(w_int: BandPassIntegrator, b_int: BandPassIntegrator) -> SosBank:
    """Both bodies' filters in one bank over the rows of :data:`CHANNELS` (one compiled call per block);
    its outputs are the rows named by :func:`_chain_names`."""
    return SosBank(w_int.sos + b_int.sos, w_int.source + [2 + row for row in b_int.source])


def _chain_rows(bank: SosBank, cols: npt.NDArray[np.intp], filt: DiscreteFilter, x0: FloatArray, w_prev: FloatArray,
                inputs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The states and the band-passed signals (rows of :func:`_chain_bank`) of the rows ``inputs`` (4, n).

    ``cols``: the positions of :data:`INPUT_SIGNALS` among the rows (:func:`_input_rows`): the
    recursion reads ``w = [u; z]`` per sample from them in place.
    """
    rows = bank(inputs)
    return _recursion(filt.phi, filt.g0, filt.g1, rows, cols, x0, w_prev), rows


@functools.lru_cache(maxsize=8)
def _chain_names(w_names: tuple[str, ...], b_names: tuple[str, ...]) -> tuple[str, ...]:
    """Names of :func:`_chain_rows`' rows: the wheelset's outputs, then the bogie's."""
    return _signal_names("w1", w_names) + _signal_names("b1", b_names)


@functools.lru_cache(maxsize=8)
def _signal_names(body: str, names: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"{body}.{k}" for k in names)


@functools.lru_cache(maxsize=8)
def _input_rows(names: tuple[str, ...]) -> npt.NDArray[np.intp]:
    """Positions of :data:`INPUT_SIGNALS` among ``names``."""
    return np.array([names.index(name) for name in INPUT_SIGNALS], dtype=np.intp)


# --------------------------------------------------------------------------- the estimator
#: Per-process caches shared by all instances with the same design inputs (they only grow by one
#: entry per vehicle class and speed step): gain schedules, discretised filters per
#: (rate, speed), noise gains per (rate, speed).
_SCHEDULES: dict[tuple, GainSchedule] = {}
_DESIGNS: dict[tuple, dict[tuple[float, float], DiscreteFilter]] = {}
_NOISE_GAINS: dict[tuple, dict[tuple[float, float], dict[str, tuple[float, float]]]] = {}


class ModelBasedEstimator:
    """Kalman–Bucy creep-moment estimator of the leading wheelset (seed paper 000, §2).

    Parameters
    ----------
    vehicle : VehicleParams
        Vehicle class (the filter model is built from it).
    table : CalibrationTable or None
        Statistic → μ per speed; ``None``: statistic only, ``mu`` NaN, reason ``"uncalibrated"``.
    band_hz : (float, float)
        Band of the drift-free integration [Hz].  The low edge trades drift/noise against the
        lowest dynamics kept: integrated gyro noise on the yaw angle grows as ``1/√f_low``.
    window_s : int
        Moving-RMS window (paper: 5 s).
    settle_s : int
        Seconds after a reset before samples enter the window (filter transients).
    min_speed_mps : float
        Abstain (``"speed"``) below this speed.
    min_curve_radius_m : float
        Abstain (``"curve"``) while the bogie's mean yaw rate / speed says the curve is sharper.
    soft_curve_radius_m : float
        Quality falls as ``1 - (R_soft / R)²`` in gentler curves: the statistic was calibrated on
        straight track and falls in curves (docs/estimators/model_based.md).
    min_excitation : float, optional
        Abstain (``"excitation"``) when the RMS of the denominator is below this [its unit;
        default from :data:`NORMALISERS`], or when more than half of its power is sensor noise.
    normaliser : str, optional
        Denominator of the statistic (:data:`NORMALISERS`): ``"yaw_acceleration"`` (the paper's,
        default for the moment), ``"yaw_angle"`` (the band-passed wheelset yaw angle: a yaw
        "creep stiffness" [N m/rad], far less sensitive to curving than the yaw acceleration),
        ``"lateral_acceleration"`` (default for the force).
    gain : {"care", "dare"}
        Continuous Kalman–Bucy gain (discretised exactly) or the discrete steady-state filter.
    noise : NoiseModel
        Noise densities and bandwidth of the gain design.
    friction : {"stuck", "slipping"}
        Linearisation of a wheelset–bogie yaw friction element (mk3-bt10).
    debias : bool
        Subtract the sensor-noise power from the numerator and denominator mean squares before the
        ratio (see :meth:`noise_power`); the noise density is measured on line, so the statistic
        does not depend on the sensor grade it was calibrated with.
    """

    name: ClassVar[str] = "model"
    required_channels: ClassVar[tuple[str, ...]] = CHANNELS
    #: Which lumped quantity the statistic uses: "moment" (M) or "force" (F).
    quantity: ClassVar[str] = "moment"
    #: Default denominator (seed paper 000: the wheelset yaw acceleration).
    default_normaliser: ClassVar[str] = "yaw_acceleration"
    #: Speed grid of the gain schedule [m/s].
    SPEED_GRID: ClassVar[tuple[float, ...]] = (8.0, 16.0, 24.0, 32.0, 40.0, 48.0, 56.0, 64.0)
    #: Quantisation of the speed at which a block's filter is designed [m/s].
    SPEED_STEP: ClassVar[float] = 1.0

    def __init__(
        self,
        vehicle: VehicleParams,
        table: CalibrationTable | None = None,
        *,
        band_hz: tuple[float, float] = (1.0, 20.0),
        window_s: int = 5,
        settle_s: int = 3,
        min_speed_mps: float = 12.0,
        min_curve_radius_m: float = 2000.0,
        soft_curve_radius_m: float = 5000.0,
        min_excitation: float | None = None,
        normaliser: str | None = None,
        gain: str = "care",
        noise: NoiseModel | None = None,
        friction: str = "stuck",
        debias: bool = True,
    ) -> None:
        self.vehicle = vehicle
        self.debias = bool(debias)
        self.table = table
        self.band_hz = band_hz
        self.window_s = int(window_s)
        self.settle_s = int(settle_s)
        self.min_speed_mps = float(min_speed_mps)
        self.min_curve_radius_m = float(min_curve_radius_m)
        self.soft_curve_radius_m = float(soft_curve_radius_m)
        self.normaliser = normaliser if normaliser is not None else self.default_normaliser
        if self.normaliser not in NORMALISERS:
            raise ValueError(f"normaliser must be one of {', '.join(NORMALISERS)}")
        self.min_excitation = NORMALISERS[self.normaliser][1] if min_excitation is None else float(min_excitation)
        self.noise = noise if noise is not None else NoiseModel()
        self.model = leading_wheelset_model(vehicle, friction)
        # Designs depend only on these, so every instance (every vehicle of the class) shares them:
        # a Riccati solution per grid speed, a discretisation per speed step, the noise gains.
        design_key = (repr(vehicle), friction, repr(self.noise), gain, tuple(self.SPEED_GRID))
        if design_key not in _SCHEDULES:
            _SCHEDULES[design_key] = GainSchedule(self.model, self.noise, np.array(self.SPEED_GRID), gain)
        self.schedule = _SCHEDULES[design_key]
        self._num = MovingMeanSquare(self.window_s)
        self._den = MovingMeanSquare(self.window_s)
        # per second of the window: the band periodograms of the CHANNELS (4, bins), one array
        self._hf: deque[FloatArray] = deque(maxlen=self.window_s)
        self._designs = _DESIGNS.setdefault(design_key, {})
        self._gains_cache = _NOISE_GAINS.setdefault((*design_key, tuple(band_hz), self.quantity, self.normaliser), {})
        self._speeds: list[float] = []
        self._curve: list[bool] = []
        self._kappa: list[float] = []
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self._rate: float | None = None
        self._next_t0: float | None = None
        self._bank: SosBank | None = None
        self._filter: DiscreteFilter | None = None
        self._filter_speed = math.nan
        self._x = np.zeros(6)
        self._w_prev = np.zeros(10)
        self._seconds = 0
        self._num.reset()
        self._den.reset()
        self._hf.clear()
        self._noise_gain: dict[str, tuple[float, float]] = {}
        self._speeds.clear()
        self._curve.clear()
        self._kappa.clear()

    def _start(self, rate_hz: float) -> None:
        self._rate = rate_hz
        w_int = BandPassIntegrator(rate_hz, self.band_hz, derivative=True)
        b_int = BandPassIntegrator(rate_hz, self.band_hz, derivative=False)
        self._bank = _chain_bank(w_int, b_int)
        names = _chain_names(w_int.names, b_int.names)
        self._names = names
        self._input_cols = _input_rows(names)
        self._den_row = names.index(NORMALISERS[self.normaliser][0])

    def noise_gains(self, speed_mps: float, rate_hz: float) -> dict[str, tuple[float, float]]:
        """Noise-power gains of each input channel to the numerator and denominator signals.

        For white noise of per-sample variance ``σ²`` on channel ``c`` alone, the numerator
        (``M`` or ``F``) and denominator (``ψ̈_w`` or ``ÿ_w``) get variances ``σ² Σ h_c²`` (the
        energies of their impulse responses through the whole chain: band-pass integration and
        Kalman filter).  Computed by running unit impulses through a fresh copy of the chain.

        Returns
        -------
        dict
            ``channel -> (Σ h_num², Σ h_den²)``.
        """
        n = int(round(8.0 * rate_hz))  # 8 s: the slowest filter pole decays over ~1 s
        filt = self.schedule.filter_at(speed_mps, rate_hz)
        out: dict[str, tuple[float, float]] = {}
        for channel in CHANNELS:
            data = {c: np.zeros(n) for c in CHANNELS}
            data[channel][1] = 1.0  # sample 0 stays 0: the filters start in steady state at 0
            x, signals = _chain(BandPassIntegrator(rate_hz, self.band_hz, derivative=True),
                                BandPassIntegrator(rate_hz, self.band_hz, derivative=False),
                                filt, np.zeros(6), np.zeros(10), data)
            num, den = self._pair(x, signals)
            out[channel] = (float(num @ num), float(den @ den))
        return out

    def noise_power(self) -> tuple[float, float]:
        """Sensor-noise mean squares of the numerator and denominator over the current window.

        Each channel's white-noise floor is measured over the window with :func:`noise_floor`
        (the median over bins of the window-averaged periodogram in 0.25–0.33 ``f_s``, where
        dynamics are far below sensor noise and the anti-alias filter is still flat), and
        propagated with :meth:`noise_gains`.
        """
        num = den = 0.0
        seconds = list(self._hf)
        rate = self._rate or 1.0
        floors: list[float] | None = None
        if seconds and all(second.shape == seconds[0].shape for second in seconds):
            # the usual case, every second's periodograms of the same length: all four floors at once
            floors = window_noise_floors(seconds, rate)
        for index, channel in enumerate(CHANNELS):
            if floors is not None:
                sigma2 = floors[index]
            else:
                window = [second[index] for second in seconds]
                lengths = {w.size for w in window}
                # per-sample variance of the white noise (blocks of unequal length: their mean instead)
                sigma2 = (noise_floor(window, rate) if len(lengths) == 1
                          else float(np.mean([noise_floor(w, rate) for w in window]))) if window else 0.0
            g_num, g_den = self._noise_gain.get(channel, (0.0, 0.0))
            num += sigma2 * g_num
            den += sigma2 * g_den
        return num, den

    # ------------------------------------------------------------------ core
    def estimate_states(self, block: SampleBlock) -> tuple[FloatArray, dict[str, FloatArray]]:
        """Run the band-pass integration and the filter over one block.

        Returns
        -------
        x : ndarray (n, 6)
            Estimated ``[y_w, y_w', ψ_w, ψ_w', F, M]`` (band-passed) per sample.
        signals : dict
            The band-passed wheelset signals ``"w1.*"`` and bogie inputs ``"b1.*"``.
        """
        x, rows = self._states(block)
        return x, dict(zip(self._names, rows, strict=True))

    def _states(self, block: SampleBlock) -> tuple[FloatArray, FloatArray]:
        """:meth:`estimate_states` with the signals as rows (n_signals, n) in the order of ``self._names``."""
        if self._rate != block.rate_hz or self._bank is None:
            self._start(block.rate_hz)
        assert self._bank is not None
        # Gains are designed at speeds quantised to SPEED_STEP (cached), so a speed that wanders
        # by a few per cent does not redesign the filter every second.
        v = self.SPEED_STEP * max(round(block.speed_mps / self.SPEED_STEP), 1)
        if self._filter is None or v != self._filter_speed:
            key = (block.rate_hz, v)
            if key not in self._designs:
                self._designs[key] = self.schedule.filter_at(v, block.rate_hz)
            self._filter = self._designs[key]
            self._filter_speed = v
            self._noise_gain = {}
        # the four channels as rows of one array: the filters and the noise monitor read them
        self._inputs = np.array([block.channels[c] for c in CHANNELS], dtype=np.float64)
        x, rows = _chain_rows(self._bank, self._input_cols, self._filter, self._x, self._w_prev, self._inputs)
        self._x = x[-1].copy()
        self._w_prev = rows[self._input_cols, -1]
        return x, rows

    def _pair(self, x: FloatArray, signals: dict[str, FloatArray]) -> tuple[FloatArray, FloatArray]:
        """Numerator (estimated M or F) and denominator (the normalising measured signal) per sample."""
        num = x[:, 5] if self.quantity == "moment" else x[:, 4]
        return num, signals[NORMALISERS[self.normaliser][0]]

    def push(self, block: SampleBlock) -> list[Indication]:
        """Consume one block; one :class:`Indication` per block once the window is full."""
        t_end = block.t0_s + block.duration_s
        centre = t_end - self.window_s / 2.0
        if block.n_samples == 0:
            return []
        if not block.has(self.required_channels):
            self.reset()
            return [abstain(centre, "channels", speed_mps=block.speed_mps)]
        if block.rate_hz < MIN_RATE_HZ:
            self.reset()
            return [abstain(centre, "rate", speed_mps=block.speed_mps)]
        if self._next_t0 is not None and abs(block.t0_s - self._next_t0) > 0.5 / block.rate_hz + 1e-6:
            self.reset()  # a gap or time running backwards: never bridge it
        self._next_t0 = t_end
        if not (block.speed_mps >= self.min_speed_mps):
            self.reset()
            self._next_t0 = t_end
            return [abstain(centre, "speed", speed_mps=block.speed_mps)]
        x, rows = self._states(block)
        self._seconds += 1
        if self._seconds <= self.settle_s:
            return [abstain(centre, "window", speed_mps=block.speed_mps)]
        self._num.push(x[:, 5] if self.quantity == "moment" else x[:, 4])  # as _pair, without the dict
        self._den.push(rows[self._den_row])
        self._hf.append(band_periodogram(self._inputs, block.rate_hz))
        if not self._noise_gain:
            key = (block.rate_hz, self._filter_speed)
            if key not in self._gains_cache:
                self._gains_cache[key] = self.noise_gains(self._filter_speed, block.rate_hz)
            self._noise_gain = self._gains_cache[key]
        kappa = abs(block.mean("b1.wz")) / block.speed_mps
        self._speeds.append(block.speed_mps)
        self._curve.append(kappa > 1.0 / self.min_curve_radius_m)
        self._kappa.append(kappa)
        del self._speeds[: -self.window_s], self._curve[: -self.window_s], self._kappa[: -self.window_s]
        if not self._num.full:
            return [abstain(centre, "window", speed_mps=block.speed_mps)]
        return [self._indication(centre)]

    def _indication(self, centre: float) -> Indication:
        speed = np_mean(self._speeds)
        num2, den2 = self._num.value, self._den.value
        noise_num, noise_den = self.noise_power() if self.debias else (0.0, 0.0)
        snr = 1.0 - noise_num / num2 if num2 > 0 else 0.0
        den_snr = 1.0 - noise_den / den2 if den2 > 0 else 0.0
        # Never subtract more than 90 % of the power: below that the window is noise (quality ~0).
        num2 = max(num2 - noise_num, 0.1 * num2)
        den2 = max(den2 - noise_den, 0.1 * den2)
        den = math.sqrt(den2) if den2 > 0 else 0.0
        stat = math.sqrt(num2) / den if den > 0 else math.nan
        if any(self._curve):
            return abstain(centre, "curve", stat, speed)
        if not (den >= self.min_excitation and den_snr >= 0.5):
            return abstain(centre, "excitation", stat, speed)
        if self.table is None:
            return Indication(centre, stat, math.nan, 0.0, "uncalibrated", speed)
        if not self.table.in_speed_range(speed):
            return abstain(centre, "speed", stat, speed)
        found = self.table.lookup(stat, speed)
        if not math.isfinite(found.mu):
            return abstain(centre, "excitation", stat, speed)
        quality = self.quality(speed, snr) * (0.5 if found.extrapolated else 1.0)
        return Indication(centre, stat, found.mu, quality, None, speed)

    def quality(self, speed_mps: float, snr: float) -> float:
        """0…1 trust of the current window.

        ``snr`` = 1 - (measured sensor-noise power / power) of the numerator (0: the window is
        no louder than the sensors' own noise), times the steadiness of speed over the window
        (1 at constant speed, 0 at a 20 % spread), times ``1 - (κ R_soft)²`` for the window's
        largest curvature ``κ`` (a gyro bias of 0.2 °/s reads as R ≈ 16 km at 200 km/h, 8 km at
        100 km/h: 0.9 and 0.6).
        """
        spread = (max(self._speeds) - min(self._speeds)) / max(speed_mps, 1e-9) if self._speeds else 1.0
        steady = np_clip(1.0 - spread / 0.2, 0.0, 1.0)
        kappa = max(self._kappa) if self._kappa else 0.0
        straight = np_clip(1.0 - (kappa * self.soft_curve_radius_m) ** 2, 0.0, 1.0)
        return np_clip(snr, 0.0, 1.0) * steady * straight


class ModelBasedForceEstimator(ModelBasedEstimator):
    """The same filter, statistic = RMS of the lumped lateral force ``F`` / RMS of ``ÿ_w`` [kg]."""

    name: ClassVar[str] = "model_force"
    quantity: ClassVar[str] = "force"
    default_normaliser: ClassVar[str] = "lateral_acceleration"
