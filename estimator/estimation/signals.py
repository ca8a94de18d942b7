"""Signal helpers shared by the estimators: drift-free integration, band-pass filters, delays.

Everything here streams: an estimator is fed one second of samples at a time and must give the
same result as if it had filtered the whole run at once, so every filter keeps its state between
blocks (a cascade of biquads with carried state, :class:`SosBank`) and the delay line keeps just
enough history.

Why the yaw *angle* is band-passed and not integrated plainly
-------------------------------------------------------------
No sensor measures a bogie's yaw angle; the gyros give the yaw rate with a switch-on bias of
~0.2 °/s (3.5e-3 rad/s) and a random-walk drift (reference-values.md, "Sensors"). A plain
integral of that bias grows by 3.5e-3 rad every second, i.e. it passes the bias through a pole at
0 Hz, while the track-induced bogie yaw is ~1e-4–1e-3 rad. The curve's ``v/R`` is a slowly
varying "bias" of the same kind. Only the dynamic part (track wavelengths 1–120 m, i.e.
≈0.2–30 Hz at 30–55 m/s) carries information, so the integrator is combined with a high-pass
whose zeros at 0 Hz cancel the integrator's pole: :func:`bandpass_integrator_sos` is

    H(s) = (1/s) · HP_n(s) · LP_m(s),   HP_n(s) = s^n / B_n(s/ω_l),  n ≥ 2,

i.e. ``s^(n-1)`` over a stable polynomial: no pole at 0 Hz at all. With ``n - 1 ≥ 2`` zeros at
DC a constant bias *and* a linearly drifting bias (a ramp in rate) both decay to zero output
(final-value theorem: ``s · H(s) · b/s² → 0``), and a random-walk bias (rate PSD ∝ 1/f²) gives an
angle PSD ∝ f^(2n-4), which vanishes towards 0 Hz for n = 3. The low-pass (default 20 Hz)
removes the gyro's white noise above the band of interest (the integrated noise is dominated
by its lowest frequencies anyway, n²/(4π² f_l) in rad², so ``low_hz`` sets the MEMS noise floor).
The filter is causal, so it adds phase lag; estimators compare channels that went through the
*same* filter, so lags cancel in differences, ratios and correlations (linear time-invariant
filters commute with delays).

Discretisation: the Butterworth high-/low-pass are designed digitally (bilinear transform with
pre-warping, ``scipy.signal.butter``) and the integrator is the trapezoidal rule
``T/2 · (1 + z⁻¹)/(1 − z⁻¹)``, whose pole at z = 1 is cancelled exactly by removing one of the
high-pass's zeros at z = 1 in zero–pole–gain form before converting to second-order sections.

Fractional delay
----------------
The trailing bogie runs over the same piece of track ``τ = 2 l_c / v`` later than the leading
one (``l_c`` bogie-centre semi-spacing). ``τ·f_s`` is rarely an integer (68.4 samples at
200 km/h and 200 Hz for mbv1). Rounding to whole samples leaves up to half a sample (2.5 ms)
of timing error, i.e. a residual 2·sin(π f Δt) ≈ 8 % of a 5 Hz component in the difference of
the two bogies, which at high adhesion is itself small; so the delay is interpolated with a
4-point (cubic) Lagrange interpolator (:func:`lagrange4_weights`): error ∝ (ωT)⁴; at 200 Hz it
is 0.02 % of the amplitude at 10 Hz and 0.35 % at 20 Hz, where linear interpolation errs by 1.2 %
and 4.9 % (measured, tested).
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np
import numpy.typing as npt
from scipy import signal

FloatArray = npt.NDArray[np.float64]


def designed_once(design):  # type: ignore[no-untyped-def]
    """Cache a filter design function of hashable arguments; each call gets its own copy.

    Every vehicle's estimators design the same few filters for the same sample rates when they
    start and restart (a vehicle's first frame cost ~0.1 s of scipy design code). A copy of a
    few dozen floats keeps the cached result safe from a caller that changes it in place (and
    scipy.signal wants writeable arrays).
    """
    cached = functools.lru_cache(maxsize=256)(design)

    @functools.wraps(design)
    def wrapper(*args, **kwargs):  # type: ignore[no-untyped-def]
        return cached(*args, **kwargs).copy()

    wrapper.cache_info = cached.cache_info  # type: ignore[attr-defined]
    return wrapper


@functools.lru_cache(maxsize=1024)
def _unit_steady_state(sections: bytes, n_sections: int) -> FloatArray:
    return signal.sosfilt_zi(np.frombuffer(sections, dtype=np.float64).reshape(n_sections, 6).copy())


def unit_steady_state(sos: FloatArray) -> FloatArray:
    """``scipy.signal.sosfilt_zi(sos)`` (the state for a unit step), computed once per filter."""
    sos = np.ascontiguousarray(sos, dtype=np.float64)
    return _unit_steady_state(sos.tobytes(), sos.shape[0]).copy()


@designed_once
def bandpass_integrator_sos(
    rate_hz: float, low_hz: float = 0.2, high_hz: float = 20.0, hp_order: int = 3, lp_order: int = 2
) -> FloatArray:
    """Second-order sections of a drift-free integrator: ``(1/s)·HP(s)·LP(s)`` (see module notes).

    Parameters
    ----------
    rate_hz : float
        Sample rate [Hz].
    low_hz, high_hz : float
        Corner frequencies of the Butterworth high-pass (order ``hp_order``) and low-pass
        (order ``lp_order``) [Hz]; ``high_hz`` must be below the Nyquist frequency.
    hp_order : int
        High-pass order, at least 2 so that a drifting (ramp) bias also vanishes.
    lp_order : int
        Low-pass order (0: no low-pass).

    Returns
    -------
    ndarray (n_sections, 6)
        For ``scipy.signal.sosfilt``; input a rate [unit/s], output the band-passed angle [unit].
        In the pass band the gain is that of an integrator, 1/(2π f).
    """
    if hp_order < 2:
        raise ValueError("the high-pass needs order >= 2 to reject a drifting bias")
    if not 0 < low_hz < high_hz < rate_hz / 2:
        raise ValueError("need 0 < low_hz < high_hz < rate_hz / 2")
    z, p, k = signal.butter(hp_order, low_hz, "highpass", fs=rate_hz, output="zpk")
    at_one = int(np.argmin(np.abs(z - 1.0)))
    # trapezoidal integrator T/2 (1 + z^-1) / (1 - z^-1): its pole cancels one HP zero at z = 1
    z = np.concatenate([np.delete(z, at_one), [-1.0]])
    k = k * 0.5 / rate_hz
    if lp_order > 0:
        zl, pl, kl = signal.butter(lp_order, high_hz, "lowpass", fs=rate_hz, output="zpk")
        z, p, k = np.concatenate([z, zl]), np.concatenate([p, pl]), k * kl
    return np.asarray(signal.zpk2sos(z, p, k), dtype=np.float64)


@designed_once
def bandpass_sos(rate_hz: float, low_hz: float, high_hz: float, order: int = 2) -> FloatArray:
    """Butterworth band-pass ``low_hz``–``high_hz`` [Hz] (order ``order`` each side) as sections."""
    if not 0 < low_hz < high_hz < rate_hz / 2:
        raise ValueError("need 0 < low_hz < high_hz < rate_hz / 2")
    return np.asarray(signal.butter(order, [low_hz, high_hz], "bandpass", fs=rate_hz, output="sos"), dtype=np.float64)


@numba.njit(cache=False, fastmath=False)
def _sos_bank_kernel(sos, inputs, source, zi, out):  # pragma: no cover - compiled
    """Run filter ``f`` (sections ``sos[f]``) over ``inputs[source[f]]`` into ``out[f]``; ``zi`` updated.

    The same transposed direct form II, in the same order of operations, as
    ``scipy.signal.sosfilt`` (so the outputs are bit-identical, tested).
    """
    n_filters, n_sections = sos.shape[0], sos.shape[1]
    n = inputs.shape[1]
    for f in range(n_filters):
        c = source[f]
        if n_sections == 3:  # the estimators' filters: all three sections in one pass
            _three_sections(sos[f], inputs[c], zi[f], out[f])
            continue
        for s in range(n_sections):
            b0, b1, b2 = sos[f, s, 0], sos[f, s, 1], sos[f, s, 2]
            a1, a2 = sos[f, s, 4], sos[f, s, 5]
            z0, z1 = zi[f, s, 0], zi[f, s, 1]
            for k in range(n):
                x = inputs[c, k] if s == 0 else out[f, k]
                y = b0 * x + z0
                z0 = b1 * x - a1 * y + z1
                z1 = b2 * x - a2 * y
                out[f, k] = y
            zi[f, s, 0], zi[f, s, 1] = z0, z1


@numba.njit(cache=False, fastmath=False, inline="always")
def _three_sections(sos, x, zi, y):  # pragma: no cover - compiled
    """:func:`_sos_bank_kernel`'s cascade of three sections, sample by sample, states in registers.

    Section ``s`` at sample ``k`` needs section ``s - 1`` at ``k`` only, not its own earlier
    output, so the three recursions overlap in the CPU instead of running one after another; each
    section's operations are those of the section loop, in the same order (the same floats).
    """
    b00, b01, b02, a01, a02 = sos[0, 0], sos[0, 1], sos[0, 2], sos[0, 4], sos[0, 5]
    b10, b11, b12, a11, a12 = sos[1, 0], sos[1, 1], sos[1, 2], sos[1, 4], sos[1, 5]
    b20, b21, b22, a21, a22 = sos[2, 0], sos[2, 1], sos[2, 2], sos[2, 4], sos[2, 5]
    z00, z01, z10, z11, z20, z21 = zi[0, 0], zi[0, 1], zi[1, 0], zi[1, 1], zi[2, 0], zi[2, 1]
    for k in range(x.shape[0]):
        x0 = x[k]
        y0 = b00 * x0 + z00
        z00 = b01 * x0 - a01 * y0 + z01
        z01 = b02 * x0 - a02 * y0
        y1 = b10 * y0 + z10
        z10 = b11 * y0 - a11 * y1 + z11
        z11 = b12 * y0 - a12 * y1
        y2 = b20 * y1 + z20
        z20 = b21 * y1 - a21 * y2 + z21
        z21 = b22 * y1 - a22 * y2
        y[k] = y2
    zi[0, 0], zi[0, 1], zi[1, 0], zi[1, 1], zi[2, 0], zi[2, 1] = z00, z01, z10, z11, z20, z21


class SosBank:
    """Several streaming SOS filters (same number of sections), each on one of a block's input rows.

    One compiled call filters a whole frame: ``scipy.signal.sosfilt``'s argument checking costs
    more than filtering 200 samples, and the estimators call a dozen filters per frame. Each
    filter starts in the steady state for its input's first sample (``sosfilt_zi · x[0]``), as
    :class:`StreamingFilter` does.

    Parameters
    ----------
    sos : sequence of ndarray (n_sections, 6)
        The filters (``a0 = 1``, as ``scipy.signal`` designs them).
    source : sequence of int
        Input row each filter reads, same length as ``sos``.
    """

    def __init__(self, sos, source) -> None:  # type: ignore[no-untyped-def]
        self.sos = np.ascontiguousarray(np.stack([np.asarray(s, dtype=np.float64) for s in sos]))
        if not np.all(self.sos[:, :, 3] == 1.0):
            raise ValueError("every section needs a0 = 1")
        self.source = np.asarray(source, dtype=np.int64)
        if self.source.shape != (self.sos.shape[0],):
            raise ValueError("one input row per filter")
        self._zi_unit = np.stack([unit_steady_state(s) for s in self.sos])  # (n_filters, n_sections, 2)
        self._zi: FloatArray | None = None
        self._rows_needed = int(self.source.max()) + 1 if self.source.size else 0

    def reset(self) -> None:
        self._zi = None

    def state(self) -> FloatArray | None:
        """A copy of the filters' state (None before the first block)."""
        return None if self._zi is None else self._zi.copy()

    def set_state(self, state: FloatArray | None) -> None:
        """Continue from a :meth:`state` (of a bank of the same filters)."""
        self._zi = None if state is None else state.copy()

    def __call__(self, inputs: FloatArray) -> FloatArray:
        """Filter the next block: ``inputs`` (n_rows, n) float64 → outputs (n_filters, n)."""
        data = inputs if inputs.dtype == np.float64 and inputs.flags.c_contiguous else np.ascontiguousarray(inputs, dtype=np.float64)
        if self._rows_needed > data.shape[0]:
            raise ValueError(f"expected at least {self._rows_needed} input rows, got {data.shape[0]}")
        out = np.empty((self.sos.shape[0], data.shape[1]))
        if data.shape[1] == 0:
            return out
        if self._zi is None:
            self._zi = self._zi_unit * data[self.source, 0][:, None, None]
        _sos_bank_kernel(self.sos, data, self.source, self._zi, out)
        return out


class StreamingFilter:
    """An SOS filter that keeps its state between blocks, for one or several channels.

    On the first block the state is the steady state for that block's first sample
    (``sosfilt_zi · x[0]``): a filter with zero DC gain then starts with zero output and no
    switch-on transient from a gyro's bias. Same output as ``scipy.signal.sosfilt`` with ``zi``
    carried (tested), through :class:`SosBank`'s compiled loop.
    """

    def __init__(self, sos: FloatArray, n_channels: int = 1) -> None:
        self.sos = np.asarray(sos, dtype=np.float64)
        self.n_channels = n_channels
        self._bank = SosBank([self.sos] * n_channels, range(n_channels))

    def reset(self) -> None:
        self._bank.reset()

    def __call__(self, x: npt.ArrayLike) -> FloatArray:
        """Filter the next block, ``x`` of shape (n,) or (n_channels, n)."""
        data = np.asarray(x, dtype=np.float64)
        one = data.ndim == 1
        data2 = data[None, :] if one else data
        if data2.shape[0] != self.n_channels:
            raise ValueError(f"expected {self.n_channels} channels, got {data2.shape[0]}")
        if data2.shape[1] == 0:
            return data.copy()
        y = self._bank(data2)
        return y[0] if one else y


def integrate_bandpassed(rate: npt.ArrayLike, rate_hz: float, low_hz: float = 0.2, high_hz: float = 20.0) -> FloatArray:
    """Band-passed angle of a whole rate record (offline form of the streaming integrator).

    Parameters
    ----------
    rate : array (n,)
        Angular rate [rad/s] (or any rate).
    rate_hz : float
        Sample rate [Hz].
    low_hz, high_hz : float
        Pass band [Hz].

    Returns
    -------
    ndarray (n,)
        The angle [rad] in the pass band, bias and drift removed.
    """
    return StreamingFilter(bandpass_integrator_sos(rate_hz, low_hz, high_hz))(rate)


def lagrange4_weights(frac: float) -> FloatArray:
    """Weights of the 4-point Lagrange interpolator at ``x[i + frac]`` from ``x[i-1 .. i+2]``.

    ``0 <= frac < 1``; exact for cubic polynomials.
    """
    d = float(frac)
    return np.array(
        [
            -d * (d - 1.0) * (d - 2.0) / 6.0,
            (d + 1.0) * (d - 1.0) * (d - 2.0) / 2.0,
            -(d + 1.0) * d * (d - 2.0) / 2.0,
            (d + 1.0) * d * (d - 1.0) / 6.0,
        ]
    )


def fractional_delay(x: npt.ArrayLike, delay_samples: float) -> FloatArray:
    """``y[n] = x(n − D)`` by 4-point Lagrange interpolation; NaN where no history exists.

    Parameters
    ----------
    x : array (n,)
        Signal sampled uniformly.
    delay_samples : float
        Delay ``D = τ · f_s`` [samples], ≥ 0.

    Returns
    -------
    ndarray (n,)
        The delayed signal. Where the 4-point stencil ``x[i-1 .. i+2]`` (``i = floor(n − D)``)
        would reach before the first or past the last sample, linear interpolation between
        ``x[i]`` and ``x[i+1]`` is used instead (only for the first sample with history, and for
        delays under two samples at the end); samples with ``n − D < 0`` are NaN.
    """
    data = np.asarray(x, dtype=np.float64)
    if not delay_samples >= 0:
        raise ValueError("delay must be non-negative")
    return _delayed_tail(data, delay_samples, 0)


def _delayed_tail(data: FloatArray, delay_samples: float, start: int) -> FloatArray:
    """``fractional_delay(data, delay_samples)[start:]``, computing only those samples."""
    n = data.size
    out = np.full(n - start, np.nan)
    if n == start:
        return out
    whole = math.floor(delay_samples)
    frac = math.ceil(delay_samples) - delay_samples  # t = n - D = (n - ceil D) + frac
    base = whole if frac == 0.0 else whole + 1
    if frac == 0.0:
        i = np.arange(start, n) - base  # floor(t) for every output sample
        ok = i >= 0
        out[ok] = data[i[ok]]
        return out
    w = lagrange4_weights(frac)
    m = n - start
    first = start - base  # i[0]; i runs first .. first + m - 1
    if first >= 1 and first + m + 1 <= n - 1:  # the streaming case: every sample has its 4 points
        return _lagrange4_run(data, first - 1, m, w[0], w[1], w[2], w[3])
    i = np.arange(start, n) - base
    cubic = (i >= 1) & (i + 2 <= n - 1)
    ic = i[cubic]
    out[cubic] = w[0] * data[ic - 1] + w[1] * data[ic] + w[2] * data[ic + 1] + w[3] * data[ic + 2]
    linear = ~cubic & (i >= 0) & (i + 1 <= n - 1)
    il = i[linear]
    out[linear] = (1.0 - frac) * data[il] + frac * data[il + 1]
    return out


@numba.njit(cache=True, fastmath=False)
def _lagrange4_run(data, start, m, w0, w1, w2, w3):  # pragma: no cover - compiled
    """``w0 * data[start:start + m] + w1 * data[start + 1:…] + w2 * … + w3 * …`` (the 4-point stencil
    over ``m`` consecutive outputs), each sample's products added left to right as numpy does."""
    out = np.empty(m)
    for i in range(m):
        j = start + i
        out[i] = w0 * data[j] + w1 * data[j + 1] + w2 * data[j + 2] + w3 * data[j + 3]
    return out


class DelayLine:
    """Streaming fractional delay: each block comes out delayed by ``delay_samples`` (may change per block).

    Keeps the last ``ceil(max_delay_samples) + 3`` input samples, so that for a constant delay the
    streamed output equals :func:`fractional_delay` of the whole record (tested). Output samples
    that would need input from before the first sample (after construction or :meth:`reset`) are
    NaN. A delay that changes between blocks jumps at the block boundary (speed is given per
    block; at ±0.5 m/s² the delay changes by < 1 % per second).
    """

    def __init__(self, max_delay_samples: float) -> None:
        if not max_delay_samples >= 0:
            raise ValueError("max delay must be non-negative")
        self.max_delay_samples = float(max_delay_samples)
        self._keep = int(math.ceil(max_delay_samples)) + 3
        self._history = np.empty(0)

    def reset(self) -> None:
        self._history = np.empty(0)

    def __call__(self, x: npt.ArrayLike, delay_samples: float) -> FloatArray:
        """Return the block ``x`` delayed by ``delay_samples`` (0 … ``max_delay_samples``)."""
        block = np.asarray(x, dtype=np.float64)
        if not 0 <= delay_samples <= self.max_delay_samples:
            raise ValueError(f"delay {delay_samples} outside 0..{self.max_delay_samples}")
        h = self._history.size
        joined = np.concatenate([self._history, block])
        y = _delayed_tail(joined, delay_samples, h)  # = fractional_delay(joined, delay_samples)[h:]
        self._history = joined[-self._keep :]
        return y
