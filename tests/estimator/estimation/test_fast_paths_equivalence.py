"""The estimators' fast paths give the results of the straightforward implementation.

The live ingest runs every estimator on every vehicle's frame, so the hot parts are compiled or
shared: the band-pass filters run as one numba cascade of biquads per frame
(:class:`~estimator.estimation.signals.SosBank`) instead of ``scipy.signal.sosfilt`` per channel,
the model-based noise monitor computes its one-segment periodogram directly instead of through
``scipy.signal.welch``, and gain schedules, discretised filters, noise gains and the multiple-model
filter banks are designed once per process and shared by every vehicle of a class.

Reference, kept here: ``scipy.signal.sosfilt`` per filter with its state carried, ``welch`` as
the estimator first used it, and empty design caches for every instance. Both runs feed the same
simulated runs of both vehicle classes (with a speed profile, a gap and a slow block, so filters
restart and designs change) to every production estimator, and every indication must agree.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal

from estimator.estimation import model_based, multiple_model, signals
from estimator.estimation.base import Indication, SampleBlock
from estimator.estimation.baseline import BaselineEstimator
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation.direct import BogieYawEstimator
from estimator.estimation.lateral_force import LateralForceEstimator
from estimator.estimation.model_based import NOISE_BAND, ModelBasedEstimator, ModelBasedForceEstimator
from estimator.estimation.multiple_model import MultipleModelEstimator
from estimator.estimation.signals import SosBank, StreamingFilter, bandpass_integrator_sos, bandpass_sos
from estimator.estimation.yaw_correlation import WheelsetYawCorrelationEstimator
from estimator.simulation.blocks import simulate_blocks
from estimator.simulation.run import RunSpec
from estimator.vehicles import VEHICLE_CLASSES

RTOL = 1e-9
#: Every estimator the service fuses (backend/pipeline/estimators.py), the baseline and the force variant.
ESTIMATORS = {
    "model": (ModelBasedEstimator, {}),
    "model_force": (ModelBasedForceEstimator, {}),
    "direct": (BogieYawEstimator, {}),
    "mm": (MultipleModelEstimator, {}),
    "lateral_force": (LateralForceEstimator, {}),
    "yaw_correlation": (WheelsetYawCorrelationEstimator, {"variant": "bogie"}),
    "baseline": (BaselineEstimator, {}),
}


class ReferenceSosBank:
    """What :class:`SosBank` replaces: one ``scipy.signal.sosfilt`` call per filter, state carried."""

    def __init__(self, sos, source) -> None:  # type: ignore[no-untyped-def]
        self.sos = [np.asarray(s, dtype=np.float64) for s in sos]
        self.source = list(source)
        self._zi: list[np.ndarray] | None = None

    def reset(self) -> None:
        self._zi = None

    def state(self) -> list[np.ndarray] | None:
        return None if self._zi is None else list(self._zi)  # sosfilt returns new arrays: a shallow copy holds

    def set_state(self, state: list[np.ndarray] | None) -> None:
        self._zi = None if state is None else list(state)

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        x = np.asarray(inputs, dtype=np.float64)
        if x.shape[1] == 0:
            return np.empty((len(self.sos), 0))
        if self._zi is None:
            self._zi = [signal.sosfilt_zi(s) * x[c, 0] for s, c in zip(self.sos, self.source, strict=True)]
        out = []
        for i, (s, c) in enumerate(zip(self.sos, self.source, strict=True)):
            y, self._zi[i] = signal.sosfilt(s, x[c], zi=self._zi[i])
            out.append(y)
        return np.array(out)


def reference_band_periodogram(x: np.ndarray, rate_hz: float) -> np.ndarray:
    """The noise monitor's periodogram through ``scipy.signal.welch`` (its first implementation).

    Several channels (one per row): one ``welch`` per channel.
    """
    x = np.asarray(x, np.float64)
    if x.ndim > 1:
        return np.array([reference_band_periodogram(row, rate_hz) for row in x])
    f, p = signal.welch(np.diff(x), fs=rate_hz, nperseg=x.size - 1, detrend="constant")
    band = (f >= NOISE_BAND[0] * rate_hz) & (f <= NOISE_BAND[1] * rate_hz)
    return p[band] / (2 * np.sin(np.pi * f[band] / rate_hz)) ** 2 * rate_hz / 2


def _recorded_run(vehicle_class: str, seed: int) -> list[SampleBlock]:
    """A simulated 36 s run (MEMS sensors, 14 channels), with speeds varied, a gap and a slow block."""
    _, blocks = simulate_blocks(RunSpec(vehicle_class, 36 * 45.0, speed_kmh=162.0, mu_default=0.12,
                                        irregularity="high", sensor_grade="mems", seed=seed))
    out = []
    for k, block in enumerate(blocks):
        if k == 20:
            continue  # a gap: every estimator restarts
        speed = 10.0 if k == 27 else block.speed_mps * (1.0 + 0.2 * math.sin(k / 4.0))  # 10 m/s: below most minimum speeds
        out.append(dataclasses.replace(block, speed_mps=speed))
    return out


@pytest.fixture(scope="module")
def runs() -> dict[str, list[SampleBlock]]:
    return {"mbv1": _recorded_run("mbv1", 11), "mk3-bt10": _recorded_run("mk3-bt10", 12)}


def _table(statistics: list[float]) -> CalibrationTable | None:
    """A table spanning the middle of the statistics seen, so that lookups, quality and extrapolation all run."""
    finite = [s for s in statistics if math.isfinite(s) and s > 0]
    if len(finite) < 2:
        return None
    lo, hi = np.quantile(finite, [0.25, 0.75])
    if not hi > lo:
        hi = lo * 1.5
    return CalibrationTable(np.array([15.0, 70.0]), np.array([0.05, 0.4]), np.array([[lo, hi], [lo * 1.1, hi * 1.1]]))


def _run_all(blocks: list[SampleBlock], vehicle_class: str, tables: dict[str, CalibrationTable | None]) -> dict[str, list[Indication]]:
    vehicle = VEHICLE_CLASSES[vehicle_class]
    out = {}
    for name, (cls, options) in ESTIMATORS.items():
        estimator = cls(vehicle, tables.get(name), **options)
        out[name] = [i for block in blocks for i in estimator.push(block)]
    return out


def _reference(monkeypatch: pytest.MonkeyPatch, blocks: list[SampleBlock], vehicle_class: str,
               tables: dict[str, CalibrationTable | None]) -> dict[str, list[Indication]]:
    with monkeypatch.context() as patch:
        patch.setattr(signals, "SosBank", ReferenceSosBank)  # StreamingFilter builds its bank from here
        patch.setattr(model_based, "SosBank", ReferenceSosBank)
        patch.setattr(model_based, "band_periodogram", reference_band_periodogram)
        patch.setattr(model_based, "_band_pass_integrator_sos", model_based._band_pass_integrator_sos.__wrapped__)
        for module, cache in ((model_based, "_SCHEDULES"), (model_based, "_DESIGNS"), (model_based, "_NOISE_GAINS"),
                              (model_based, "_NOISE_FLOOR_BIAS"), (multiple_model, "_BANKS")):
            patch.setattr(module, cache, {})  # nothing shared: every instance designs its own
        return _run_all(blocks, vehicle_class, tables)


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=RTOL, abs_tol=0.0)


def _assert_same(fast: list[Indication], reference: list[Indication], label: str) -> None:
    assert len(fast) == len(reference), label
    for k, (f, r) in enumerate(zip(fast, reference, strict=True)):
        assert f.reason == r.reason, f"{label} #{k}: reason {f.reason} != {r.reason}"
        for field in ("time_s", "statistic", "mu", "quality", "speed_mps"):
            assert _same(getattr(f, field), getattr(r, field)), f"{label} #{k}: {field} {getattr(f, field)} != {getattr(r, field)}"


@pytest.mark.parametrize("vehicle_class", ["mbv1", "mk3-bt10"])
def test_every_estimator_matches_the_reference_implementation(vehicle_class: str, runs, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = runs[vehicle_class]
    uncalibrated = _reference(monkeypatch, blocks, vehicle_class, {})
    tables = {name: _table([i.statistic for i in indications]) for name, indications in uncalibrated.items()}
    reference = _reference(monkeypatch, blocks, vehicle_class, tables)
    first = _run_all(blocks, vehicle_class, tables)
    second = _run_all(blocks, vehicle_class, tables)  # a second vehicle of the class: every design cached
    for name in ESTIMATORS:
        values = [i for i in reference[name] if not i.abstained]
        assert values or name == "baseline", f"{name}: no value on the run, nothing compared"
        _assert_same(first[name], reference[name], f"{vehicle_class} {name}")
        _assert_same(second[name], reference[name], f"{vehicle_class} {name} (shared designs)")


@pytest.mark.parametrize("channels", [1, 3])
def test_streaming_filter_is_bit_identical_to_sosfilt(channels: int) -> None:
    rng = np.random.default_rng(5)
    for sos in (bandpass_sos(200.0, 1.0, 20.0), bandpass_integrator_sos(200.0, 0.2, 20.0)):
        fast = StreamingFilter(sos, channels)
        zi = None
        for n in (200, 1, 0, 150, 200):
            x = rng.normal(size=(channels, n)) + 0.5  # a bias: the steady-state start matters
            y = fast(x[0] if channels == 1 else x)
            if n == 0:
                assert y.size == 0
                continue
            if zi is None:
                zi = signal.sosfilt_zi(sos)[:, None, :] * x[:, 0][None, :, None]
            expected, zi = signal.sosfilt(sos, x, axis=-1, zi=zi)
            np.testing.assert_array_equal(y, expected[0] if channels == 1 else expected)


def test_sos_bank_checks_its_inputs() -> None:
    sos = bandpass_sos(200.0, 1.0, 20.0)
    with pytest.raises(ValueError, match="one input row per filter"):
        SosBank([sos, sos], [0])
    with pytest.raises(ValueError, match="input rows"):
        SosBank([sos, sos], [0, 2])(np.zeros((2, 10)))
    bad = sos.copy()
    bad[0, 3] = 2.0
    with pytest.raises(ValueError, match="a0 = 1"):
        SosBank([bad], [0])


@pytest.mark.parametrize("n", [200, 201, 57])
def test_band_periodogram_matches_welch(n: int) -> None:
    rng = np.random.default_rng(n)
    x = np.cumsum(rng.normal(size=n)) + rng.normal(size=n)
    np.testing.assert_allclose(model_based.band_periodogram(x, 200.0), reference_band_periodogram(x, 200.0), rtol=RTOL, atol=0)


@pytest.mark.parametrize("n", [200, 201, 57, 8])
def test_band_periodograms_of_several_channels_are_each_channels_own(n: int) -> None:
    """One call for the model estimator's four channels: each row bit-identical to its own call."""
    rng = np.random.default_rng(n)
    for _ in range(50):
        x = np.cumsum(rng.normal(size=(4, n)), axis=1) * 10.0 ** rng.uniform(-4, 1, (4, 1)) + rng.normal(size=(4, n))
        rows = model_based.band_periodogram(x, 200.0)
        for k in range(4):
            np.testing.assert_array_equal(rows[k], model_based.band_periodogram(x[k], 200.0))


def test_noise_floors_of_several_channels_are_each_channels_own() -> None:
    rng = np.random.default_rng(2)
    for seconds, bins in ((5, 16), (3, 17), (1, 16), (5, 1)):
        for _ in range(100):
            stack = rng.exponential(size=(4, seconds, bins)) * 10.0 ** rng.uniform(-8, 0, (4, 1, 1))
            if rng.random() < 0.1:
                stack[rng.integers(4), 0, rng.integers(bins)] = math.nan
            floors = model_based.noise_floors(stack, 200.0)
            for k in range(4):
                expected = model_based.noise_floor(stack[k], 200.0)
                assert floors[k] == expected or (math.isnan(floors[k]) and math.isnan(expected))


def test_a_calibration_row_is_bit_identical_to_interpolating_each_column() -> None:
    """CalibrationTable.row interpolates every column at once; np.interp per column is the reference."""
    from estimator.estimation.calibration import CalibrationTable

    rng = np.random.default_rng(1)
    speeds = np.array([16.7, 25.0, 33.3, 41.7, 55.6])
    mu = np.array([0.02, 0.05, 0.1, 0.3, 0.56])
    statistic = np.sort(rng.uniform(1.0, 10.0, (speeds.size, mu.size)), axis=1)
    table = CalibrationTable(speeds, mu, statistic)
    logs = np.log(statistic)
    for x in [*rng.uniform(5.0, 70.0, 500), *speeds, 0.0, 1e9, float("nan")]:
        expected = np.exp(np.array([np.interp(x, speeds, logs[:, j]) for j in range(mu.size)]))
        np.testing.assert_array_equal(table.row(x), expected)


def _numpy_lookup(table: CalibrationTable, statistic: float, speed_mps: float) -> tuple[float, bool]:
    """CalibrationTable.lookup as its docstring says, in numpy: ln statistic by np.interp over speed, column by column, then ln μ by np.interp."""
    if not (math.isfinite(statistic) and statistic > 0) or math.isnan(speed_mps):
        return math.nan, False
    logs = np.log(table.statistic)
    row = np.array([np.interp(speed_mps, table.speed_mps, logs[:, j]) for j in range(table.mu.size)])
    log_mu = np.log(table.mu)
    if not table.increasing:
        row, log_mu = row[::-1], log_mu[::-1]
    x = math.log(statistic)
    return float(np.exp(np.interp(x, row, log_mu))), bool(x < row[0] or x > row[-1])


@pytest.mark.parametrize("increasing", [True, False])
def test_a_calibration_lookup_is_bit_identical_to_numpy(increasing: bool) -> None:
    """Speeds between, on and beyond the rows (and NaN); statistics inside, on the knots, beyond and invalid."""
    rng = np.random.default_rng(7 + increasing)
    speeds = np.array([16.7, 27.8, 38.9, 50.0, 55.6])
    mu = np.array([0.025, 0.038, 0.05, 0.072, 0.09, 0.15, 0.3, 0.56])
    for _ in range(20):
        statistic = np.sort(10.0 ** rng.uniform(-3, 3, (speeds.size, mu.size)), axis=1)
        table = CalibrationTable(speeds, mu, statistic if increasing else statistic[:, ::-1])
        for v in [*rng.uniform(10.0, 65.0, 30), *speeds, 0.0, 1e9, math.nan]:
            row = table.row(v)
            knots = [*row, *row * (1 + 1e-15), *row * (1 - 1e-15)] if math.isfinite(row[0]) else []
            span = np.log(row[np.isfinite(row)]) if math.isfinite(row[0]) else np.array([0.0, 1.0])
            inside = np.exp(rng.uniform(span.min() - 1.0, span.max() + 1.0, 40))
            for x in [*inside, *knots, 0.0, -1.0, math.inf, math.nan]:
                found = table.lookup(float(x), float(v))
                mu_ref, extrapolated_ref = _numpy_lookup(table, float(x), float(v))
                assert found.extrapolated is extrapolated_ref
                assert found.mu == mu_ref or (math.isnan(found.mu) and math.isnan(mu_ref)), (x, v)


def _numpy_band_periodogram(x: np.ndarray, rate_hz: float) -> np.ndarray:
    """The numpy expression the compiled periodogram replaces (segments of 8 samples or more)."""
    from scipy import fft

    d = np.diff(x)
    window, scale, band, whitening = model_based._periodogram_plan(d.shape[-1], float(rate_hz))
    spectrum = fft.rfft((d - d.mean(axis=-1, keepdims=True)) * window, axis=-1)[..., band]
    return (spectrum.real**2 + spectrum.imag**2) * scale / whitening * rate_hz / 2


@pytest.mark.parametrize("n", [200, 201, 57, 9, 137, 1000])
def test_compiled_band_periodogram_is_bit_identical_to_numpy(n: int) -> None:
    """Difference, pairwise mean, window and band power in numba: numpy's floats exactly."""
    rng = np.random.default_rng(n + 1)
    for _ in range(50):
        x = np.cumsum(rng.normal(size=(4, n)), axis=1) * 10.0 ** rng.uniform(-6, 3, (4, 1)) + rng.normal(size=(4, n))
        rate = float(rng.choice([100.0, 200.0, 256.0]))
        np.testing.assert_array_equal(model_based.band_periodogram(x, rate), _numpy_band_periodogram(x, rate))
        np.testing.assert_array_equal(model_based.band_periodogram(x[2], rate), _numpy_band_periodogram(x[2], rate))


def test_window_noise_floors_are_the_noise_floors_of_the_stacked_window() -> None:
    rng = np.random.default_rng(3)
    for seconds, bins in ((5, 16), (5, 17), (3, 2), (1, 16), (9, 16), (5, 1)):
        for _ in range(100):
            stack = rng.exponential(size=(4, seconds, bins)) * 10.0 ** rng.uniform(-8, 0, (4, 1, 1))
            if rng.random() < 0.1:
                stack[rng.integers(4), rng.integers(seconds), rng.integers(bins)] = math.nan
            window = [np.ascontiguousarray(stack[:, t]) for t in range(seconds)]  # what the estimator keeps
            floors = model_based.window_noise_floors(window, 200.0)
            expected = model_based.noise_floors(stack, 200.0)
            assert all(f == e or (math.isnan(f) and math.isnan(e)) for f, e in zip(floors, expected, strict=True))


def _plain_recursion(filt: model_based.DiscreteFilter, w: np.ndarray, x0: np.ndarray, w_prev: np.ndarray) -> np.ndarray:
    """The fixed-gain recursion in plain Python floats, one state row after another (the original order)."""
    phi, g0, g1 = filt.phi.tolist(), filt.g0.tolist(), filt.g1.tolist()
    x, wp, out = list(x0), list(w_prev), []
    for row in w.tolist():
        xn = []
        for i in range(len(x)):
            acc = 0.0
            for j in range(len(x)):
                acc += phi[i][j] * x[j]
            for j in range(len(row)):
                acc += g0[i][j] * row[j] + g1[i][j] * wp[j]
            xn.append(acc)
        x, wp = xn, row
        out.append(xn)
    return np.array(out)


@pytest.mark.parametrize("gain", ["care", "dare"])
def test_compiled_recursion_is_bit_identical_to_the_plain_loop(gain: str) -> None:
    """run_filter interleaves the six state rows (and reads w from rows): the same floats."""
    rng = np.random.default_rng(4)
    filt = ModelBasedEstimator(VEHICLE_CLASSES["mbv1"], None, gain=gain).schedule.filter_at(37.0, 200.0)
    x0, w_prev = rng.normal(size=6) * 1e-3, rng.normal(size=10) * 1e-3
    for n in (200, 1, 57):
        w = rng.normal(size=(n, 10)) * 10.0 ** rng.uniform(-5, 0, 10)
        np.testing.assert_array_equal(model_based.run_filter(filt, w, x0, w_prev), _plain_recursion(filt, w, x0, w_prev))
    # another number of states takes the general loop
    small = model_based.DiscreteFilter(rng.normal(size=(3, 3)) * 0.3, rng.normal(size=(3, 4)), rng.normal(size=(3, 4)))
    w = rng.normal(size=(50, 4))
    expected = _plain_recursion(small, w, np.ones(3), np.zeros(4))
    np.testing.assert_array_equal(model_based.run_filter(small, w, np.ones(3), np.zeros(4)), expected)


@pytest.mark.parametrize("order", [1, 3, 4])
def test_sos_bank_of_several_sections_is_bit_identical_to_sosfilt(order: int) -> None:
    """Three sections run in one pass over the samples; other counts section after section."""
    rng = np.random.default_rng(order)
    sos = [signal.butter(2 * order, 0.1 + 0.05 * k, output="sos") for k in range(3)]
    bank = SosBank(sos, [0, 1, 1])
    x = rng.normal(size=(2, 300)) + 0.5
    zi = [signal.sosfilt_zi(s) * x[c, 0] for s, c in zip(sos, [0, 1, 1], strict=True)]
    for start, stop in ((0, 200), (200, 201), (201, 300)):
        y = bank(np.ascontiguousarray(x[:, start:stop]))
        for f, (s, c) in enumerate(zip(sos, [0, 1, 1], strict=True)):
            expected, zi[f] = signal.sosfilt(s, x[c, start:stop], zi=zi[f])
            np.testing.assert_array_equal(y[f], expected)

