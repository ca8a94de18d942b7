"""Signal helpers against closed-form expectations (integrator gain, bias rejection, exact delays)."""

import math

import numpy as np
import pytest

from estimator.estimation.signals import (
    DelayLine,
    StreamingFilter,
    bandpass_integrator_sos,
    fractional_delay,
    integrate_bandpassed,
    lagrange4_weights,
)

FS = 200.0
T = np.arange(int(60 * FS)) / FS


@pytest.mark.parametrize("f_hz", [1.0, 2.0, 5.0])
def test_integrator_gain_in_the_pass_band_is_one_over_omega(f_hz: float) -> None:
    amplitude = 0.01  # rad/s
    angle = integrate_bandpassed(amplitude * np.cos(2 * math.pi * f_hz * T), FS)
    steady = angle[int(20 * FS) :]
    expected_rms = amplitude / (2 * math.pi * f_hz) / math.sqrt(2)
    # Butterworth corners at 0.2 and 20 Hz: within 4 % of an ideal integrator at 1-5 Hz
    assert np.sqrt(np.mean(steady**2)) == pytest.approx(expected_rms, rel=0.04)


def test_biased_drifting_gyro_does_not_leak_into_the_angle() -> None:
    signal_rate = 0.004 * np.sin(2 * math.pi * 1.3 * T) + 0.002 * np.sin(2 * math.pi * 3.1 * T + 1.0)
    clean = integrate_bandpassed(signal_rate, FS)
    keep = slice(int(10 * FS), None)
    signal_rms = np.sqrt(np.mean(clean[keep] ** 2))
    bias = 0.3 * math.pi / 180  # switch-on bias 0.3 deg/s, larger than the MEMS figure
    ramp = 2e-4 * T  # a steady thermal drift of 0.7 deg/s per minute on top
    dirty = integrate_bandpassed(signal_rate + bias + ramp, FS)
    # constant and ramp bias: two zeros at 0 Hz, nothing left after the transient
    assert np.sqrt(np.mean((dirty - clean)[keep] ** 2)) < 1e-3 * signal_rms
    # a plain integral would have run away by bias * t
    plain = np.cumsum(signal_rate + bias + ramp) / FS
    assert np.ptp(plain[keep] - np.cumsum(signal_rate)[keep] / FS) > 100 * signal_rms
    # the switch-on bias alone gives no transient at all (filter starts in its steady state)
    assert np.max(np.abs(integrate_bandpassed(np.full(2000, bias), FS))) < 1e-12


def test_random_walk_bias_leaks_less_than_the_white_noise_floor() -> None:
    """MEMS bias walk (0.005 deg/s/sqrt(s)) vs the same gyro's white noise (0.01 deg/s/sqrt(Hz))."""
    deg = math.pi / 180
    leaks = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        walk = np.cumsum(rng.normal(0, 0.005 * deg / math.sqrt(FS), T.size))
        leaks.append(np.sqrt(np.mean(integrate_bandpassed(walk, FS)[int(10 * FS) :] ** 2)))
    # white noise n integrated over 0.2-20 Hz: n / (2 pi) sqrt(1/0.2 - 1/20) [rad]
    floor = 0.01 * deg / (2 * math.pi) * math.sqrt(1 / 0.2 - 1 / 20)
    assert np.mean(leaks) < 0.6 * floor
    # while the walk itself wanders far more than the floor
    assert np.ptp(np.cumsum(walk) / FS) > 10 * floor


def test_hp_order_below_two_is_refused() -> None:
    with pytest.raises(ValueError):
        bandpass_integrator_sos(FS, hp_order=1)


def test_streaming_filter_equals_filtering_the_whole_record() -> None:
    rng = np.random.default_rng(4)
    x = rng.normal(size=(2, 2000)) + 0.5
    sos = bandpass_integrator_sos(FS)
    whole = StreamingFilter(sos, 2)(x)
    stream = StreamingFilter(sos, 2)
    parts = np.hstack([stream(x[:, k : k + 200]) for k in range(0, 2000, 200)])
    assert np.allclose(parts, whole, atol=1e-14)


def test_lagrange_weights_are_exact_for_cubics() -> None:
    for frac in (0.0, 0.25, 0.5, 0.9):
        w = lagrange4_weights(frac)
        nodes = np.array([-1.0, 0.0, 1.0, 2.0])
        for p in (lambda x: 1 + 0 * x, lambda x: x, lambda x: x**2 - 3 * x, lambda x: x**3 + 2 * x**2):
            assert w @ p(nodes) == pytest.approx(p(frac), abs=1e-12)


@pytest.mark.parametrize(("f_hz", "tolerance"), [(5.0, 3e-5), (10.0, 4e-4), (20.0, 4e-3)])
@pytest.mark.parametrize("delay", [68.5, 68.25, 137.1])
def test_fractional_delay_of_a_sine(f_hz: float, tolerance: float, delay: float) -> None:
    x = np.sin(2 * math.pi * f_hz * T[:4000])
    y = fractional_delay(x, delay)
    expected = np.sin(2 * math.pi * f_hz * (T[:4000] - delay / FS))
    ok = np.isfinite(y)
    assert not ok[: int(delay)].any() and ok[int(delay) + 2 :].all()
    cubic = slice(int(delay) + 3, None)  # the first sample with history is linear
    assert np.max(np.abs(y[cubic] - expected[cubic])) < tolerance
    # linear interpolation is several times worse
    linear = np.interp(T[:4000] - delay / FS, T[:4000], x)
    assert np.max(np.abs(linear - expected)[int(delay) + 2 :]) > 3 * tolerance


def test_integer_delay_is_a_pure_shift() -> None:
    x = np.arange(10.0)
    y = fractional_delay(x, 3)
    assert np.all(np.isnan(y[:3])) and np.array_equal(y[3:], x[:7])


def test_delay_line_streams_like_the_whole_record() -> None:
    rng = np.random.default_rng(5)
    x = rng.normal(size=3000)
    line = DelayLine(150.0)
    streamed = np.concatenate([line(x[k : k + 200], 100.4) for k in range(0, 3000, 200)])
    assert np.allclose(streamed, fractional_delay(x, 100.4), equal_nan=True)
    with pytest.raises(ValueError):
        line(x[:200], 151.0)
    line.reset()
    assert np.isnan(line(x[:200], 100.4)[:100]).all()


def _masked_fractional_delay(x: np.ndarray, delay: float) -> np.ndarray:
    """The delay as first written (masks over every sample), for the bit-for-bit comparison."""
    n = x.size
    out = np.full(n, np.nan)
    frac = math.ceil(delay) - delay
    base = math.floor(delay) if frac == 0.0 else math.floor(delay) + 1
    i = np.arange(n) - base
    if frac == 0.0:
        out[i >= 0] = x[i[i >= 0]]
        return out
    w = lagrange4_weights(frac)
    cubic = (i >= 1) & (i + 2 <= n - 1)
    ic = i[cubic]
    out[cubic] = w[0] * x[ic - 1] + w[1] * x[ic] + w[2] * x[ic + 1] + w[3] * x[ic + 2]
    linear = ~cubic & (i >= 0) & (i + 1 <= n - 1)
    out[linear] = (1.0 - frac) * x[i[linear]] + frac * x[i[linear] + 1]
    return out


def test_the_delay_line_gives_the_whole_record_delay_bit_for_bit() -> None:
    """Only the new block's samples are computed (and without masks where all have 4 points): the same floats."""
    from estimator.estimation.signals import _delayed_tail

    rng = np.random.default_rng(4)
    for delay in (0.0, 0.3, 1.0, 1.7, 2.5, 68.4, 149.99, 150.0):
        x = rng.normal(size=1000)
        reference = _masked_fractional_delay(x, delay)
        np.testing.assert_array_equal(fractional_delay(x, delay), reference)
        for start in (0, 1, 2, 3, 150, 151, 153, 997, 999, 1000):
            np.testing.assert_array_equal(_delayed_tail(x, delay, start), reference[start:])
        if delay < 2.0:
            continue  # shorter delays interpolate linearly at each block's end: not the whole record's
        line = DelayLine(150.0)
        edges = np.cumsum([0, 200, 1, 199, 200, 400])  # blocks of unequal length, one of a single sample
        streamed = np.concatenate([line(x[a:b], delay) for a, b in zip(edges[:-1], edges[1:])])
        np.testing.assert_array_equal(streamed, reference)
