"""Lateral-force estimator: the force observer against the simulator's truth, drift rejection,
abstention, and separation of adhesion levels over seeds."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from estimator.contact.polach import DRY, initial_slope_ratio
from estimator.estimation.base import SampleBlock
from estimator.estimation.calibration import CalibrationTable
from estimator.estimation.lateral_force import (
    WARMUP_S,
    WINDOW_S,
    LateralForceEstimator,
    WheelsetObserver,
    _integrator_chain_sos,
)
from estimator.estimation.signals import StreamingFilter
from estimator.simulation.blocks import blocks_from_run, simulate_blocks
from estimator.sensors import get_grade
from estimator.simulation.run import RunSpec
from estimator.vehicles import get_vehicle

MBV1 = get_vehicle("mbv1")
#: The simulated vehicle starts centred on the track; its motion settles over the first seconds.
SETTLE_S = 9.0


@lru_cache(maxsize=None)
def _sim(vehicle: str, kmh: float, mu: float, seed: int, grade: str = "mems", length_s: float = 28.0):
    return simulate_blocks(RunSpec(vehicle, kmh / 3.6 * length_s, speed_kmh=kmh, mu_default=mu,
                                   irregularity="high", sensor_grade=grade, seed=seed))


def _truth_blocks(run) -> list[SampleBlock]:
    """The run's error-free channels (same anti-aliasing) cut into blocks."""
    blocks = list(blocks_from_run(run))
    per = blocks[0].n_samples
    return [SampleBlock(b.t0_s, b.rate_hz, b.speed_mps,
                        {k: np.asarray(run.truth.channels[k][i * per:(i + 1) * per], dtype=np.float64) for k in b.channels})
            for i, b in enumerate(blocks)]


@pytest.mark.parametrize("vehicle", ["mbv1", "mk3-bt10"])
def test_force_observer_reproduces_the_simulated_wheel_rail_force(vehicle: str) -> None:
    run, _ = _sim(vehicle, 120.0, 0.56, 1)
    params = get_vehicle(vehicle)
    obs = WheelsetObserver(params)
    force = np.concatenate([obs.process(b).force for b in _truth_blocks(run)])
    # the simulator's own lateral wheel-rail force on w1, through the same band-pass
    truth = StreamingFilter(_integrator_chain_sos(run.output_rate_hz, 0))(run.truth.lateral_wheel_rail_force_n[:, 0])
    keep = slice(int(3 * run.output_rate_hz), force.size)
    f, t = force[keep], truth[: force.size][keep]
    assert np.corrcoef(f, t)[0, 1] > 0.97
    assert np.std(f) / np.std(t) == pytest.approx(1.0, abs=0.08)


def test_dry_rail_apparent_creep_slope_is_polachs_initial_slope_on_error_free_channels() -> None:
    """On dry rail the creep force dominates and is linear: RMS(F)/(2 f22 RMS(ξ)) → (k_A + k_S)/2."""
    run, _ = _sim("mbv1", 120.0, 0.56, 2)
    est = LateralForceEstimator(MBV1, None)
    slopes = []
    for b in _truth_blocks(run):
        if any(i.reason == "uncalibrated" for i in est.push(b)):
            slopes.append(est.apparent_creep_slope)
    assert len(slopes) > 10
    assert np.median(slopes) == pytest.approx(initial_slope_ratio(DRY), rel=0.12)


def test_double_integration_rejects_a_drifting_bias() -> None:
    fs = 200.0
    t = np.arange(0, 30, 1 / fs)
    bias = 0.05 + 0.002 * t  # 5 mg and a 0.2 mg/s ramp
    filt = StreamingFilter(_integrator_chain_sos(fs, 2))
    pos = np.concatenate([filt(bias[k:k + 200]) for k in range(0, t.size, 200)])
    # a plain double integral would reach ~20 m; the band-passed one settles to nothing
    assert np.max(np.abs(pos[t > 10])) < 1e-6


def test_position_velocity_acceleration_filters_are_consistent() -> None:
    fs = 200.0
    t = np.arange(0, 20, 1 / fs)
    f0 = 3.0
    acc = np.sin(2 * np.pi * f0 * t)
    pos = StreamingFilter(_integrator_chain_sos(fs, 2))(acc)
    band = StreamingFilter(_integrator_chain_sos(fs, 0))(acc)
    steady = t > 5
    # in steady state the filtered position of a sine is −(filtered acceleration)/ω²
    np.testing.assert_allclose(pos[steady], -band[steady] / (2 * np.pi * f0) ** 2, atol=2e-3 / (2 * np.pi * f0) ** 2)


def _median(vehicle: str, kmh: float, mu: float, seed: int, grade: str = "mems") -> float:
    est = LateralForceEstimator(get_vehicle(vehicle), None, grade=get_grade(grade))
    stats = [i.statistic for b in _sim(vehicle, kmh, mu, seed, grade)[1] for i in est.push(b) if i.reason == "uncalibrated" and i.time_s > SETTLE_S]
    assert len(stats) >= 10
    return float(np.median(stats))


@pytest.mark.parametrize("vehicle", ["mbv1", "mk3-bt10"])
@pytest.mark.parametrize("kmh", [100.0, 200.0])
def test_dry_and_low_adhesion_separate_on_every_seed(vehicle: str, kmh: float) -> None:
    dry = [_median(vehicle, kmh, 0.56, s) for s in (1, 2, 3)]
    low = [_median(vehicle, kmh, 0.072, s) for s in (1, 2, 3)]
    # the wheelset slides several times more on low adhesion, on every seed
    assert min(low) > 2.5 * max(dry)


@pytest.mark.parametrize("vehicle", ["mbv1", "mk3-bt10"])
@pytest.mark.parametrize("kmh", [100.0, 200.0])
def test_slip_grows_monotonically_as_adhesion_falls(vehicle: str, kmh: float) -> None:
    """Dry → wet → damp → low: each level slides more (seed means); 0.038 only where it separates."""
    mus = (0.56, 0.3, 0.15, 0.072) + ((0.038,) if kmh == 200.0 else ())
    means = [np.mean([_median(vehicle, kmh, mu, s) for s in (1, 2, 3)]) for mu in mus]
    assert all(b > 1.1 * a for a, b in zip(means, means[1:])), means


def test_wet_rail_is_not_read_as_low_adhesion() -> None:
    """μ = 0.15 (the lower end of a 'dry' pass in the scoring) against 0.072, every seed, 100 km/h."""
    for vehicle in ("mbv1", "mk3-bt10"):
        damp = [_median(vehicle, 100.0, 0.15, s) for s in (1, 2, 3)]
        low = [_median(vehicle, 100.0, 0.072, s) for s in (1, 2, 3)]
        assert min(low) > 1.1 * max(damp)


def test_noise_corrected_statistic_does_not_depend_on_the_sensor_grade() -> None:
    for mu in (0.56, 0.072):
        mems = [_median("mbv1", 120.0, mu, s) for s in (1, 2)]
        fog = [_median("mbv1", 120.0, mu, s, "fog") for s in (1, 2)]
        assert np.mean(mems) == pytest.approx(np.mean(fog), rel=0.15)


def _blocks(n: int = 10, rate: float | None = None, speed: float | None = None, drop: str | None = None) -> list[SampleBlock]:
    out = []
    for b in _sim("mbv1", 144.0, 0.3, 5)[1][:n]:
        ch = {k: v for k, v in b.channels.items() if k != drop}
        r = b.rate_hz
        if rate is not None:
            step = int(round(b.rate_hz / rate))
            ch = {k: v[::step] for k, v in ch.items()}
            r = rate
        out.append(SampleBlock(b.t0_s, r, b.speed_mps if speed is None else speed, ch))
    return out


def test_window_fills_then_estimates_and_reset_restarts() -> None:
    est = LateralForceEstimator(MBV1, None)
    blocks = _blocks(12)
    reasons = [est.push(b)[0].reason for b in blocks]
    first = WARMUP_S + WINDOW_S - 1  # index of the first block completing a window
    assert reasons[:first] == ["window"] * first
    assert set(reasons[first:]) == {"uncalibrated"}
    est.reset()
    assert est.push(blocks[-1])[0].reason == "window"


def test_calibrated_output_and_window_centre() -> None:
    table = CalibrationTable(np.array([30.0, 50.0]), np.array([0.04, 0.07, 0.5]),
                             np.array([[1.5, 1.0, 0.2], [1.5, 1.0, 0.2]]))
    est = LateralForceEstimator(MBV1, table)
    blocks = _blocks(9)
    last = [est.push(b)[0] for b in blocks][-1]
    assert last.time_s == pytest.approx(blocks[-1].t0_s + 1.0 - WINDOW_S / 2.0)
    assert math.isfinite(last.mu) and 0.04 <= last.mu <= 0.5 and 0.0 < last.quality <= 1.0
    assert last.speed_mps == pytest.approx(40.0, rel=0.01)


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [({"drop": "w1.ay"}, "channels"), ({"drop": "b1.wz"}, "channels"), ({"speed": 5.0}, "speed"), ({"rate": 50.0}, "rate")],
)
def test_abstains(kwargs, reason: str) -> None:
    est = LateralForceEstimator(MBV1, None)
    out = [est.push(b)[0] for b in _blocks(9, **kwargs)]
    assert all(i.reason == reason and i.abstained and i.quality == 0.0 for i in out)


def test_abstains_outside_the_calibrated_speeds() -> None:
    table = CalibrationTable(np.array([50.0, 55.0]), np.array([0.04, 0.5]), np.array([[1.5, 0.2], [1.5, 0.2]]))
    est = LateralForceEstimator(MBV1, table)
    out = [est.push(b)[0] for b in _blocks(9)]
    assert out[-1].reason == "speed" and math.isfinite(out[-1].statistic)


def test_abstains_on_a_sharp_curve() -> None:
    est = LateralForceEstimator(MBV1, None)
    blocks = _blocks(9)
    v = blocks[0].speed_mps
    curved = [SampleBlock(b.t0_s, b.rate_hz, b.speed_mps,
                          {k: (x + v / 300.0 if k.endswith(".wz") else x) for k, x in b.channels.items()}) for b in blocks]
    assert [est.push(b)[0].reason for b in curved][-1] == "curve"


def test_abstains_when_the_lateral_axis_is_mirrored() -> None:
    """ay with the wrong sign (a leading-end mapping error) must not read as extreme sliding."""
    est = LateralForceEstimator(MBV1, None)
    mirrored = [SampleBlock(b.t0_s, b.rate_hz, b.speed_mps, {k: (-x if k.endswith(".ay") else x) for k, x in b.channels.items()})
                for b in _blocks(9)]
    assert [est.push(b)[0].reason for b in mirrored][-1] == "channels"


def _noise_blocks(seed: int, n_blocks: int = 12) -> list[SampleBlock]:
    rng = np.random.default_rng(seed)
    names = ("w1.ay", "w1.wz", "b1.ay", "b1.wz")
    return [SampleBlock(float(k), 200.0, 40.0 + k, {c: rng.normal(0.1, 0.3, 200) for c in names}) for k in range(n_blocks)]


def _copies(blocks: list[SampleBlock]) -> list[SampleBlock]:
    """The same samples in new block objects (nothing shared through a block's memo)."""
    return [SampleBlock(b.t0_s, b.rate_hz, b.speed_mps, dict(b.channels)) for b in blocks]


def _signals_equal(a, b) -> bool:  # type: ignore[no-untyped-def]
    fields = ("force", "creepage", "y_w", "v_w", "psi_w", "y_bp", "v_bp", "a_w")
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields)


def test_observers_share_a_blocks_filtering_only_when_their_histories_agree() -> None:
    """The slip-ratio and multiple-model observers filter a block once between them, never across histories."""
    vehicle = get_vehicle("mbv1")
    blocks = _noise_blocks(1)
    solo = WheelsetObserver(vehicle)
    alone = [solo.process(b) for b in _copies(blocks)]
    restarted = WheelsetObserver(vehicle)
    late = [restarted.process(b) for b in _copies(blocks)[5:]]  # what a reset at block 5 must give
    first, second = WheelsetObserver(vehicle), WheelsetObserver(vehicle)
    computed = []
    original = WheelsetObserver._filter
    try:
        def counted(self, block):  # type: ignore[no-untyped-def]
            computed.append(block)
            return original(self, block)

        WheelsetObserver._filter = counted  # type: ignore[method-assign]
        for k, block in enumerate(blocks):
            if k == 5:
                second.reset()  # histories part: second now starts again, first carries on
            a, b = first.process(block), second.process(block)
            assert _signals_equal(a, alone[k])
            assert _signals_equal(b, alone[k] if k < 5 else late[k - 5])
    finally:
        WheelsetObserver._filter = original  # type: ignore[method-assign]
    # one filtering per block while the histories agree, two from the reset on
    assert len(computed) == 5 + 2 * 7
    # and once both restart, they share again
    first.reset()
    second.reset()
    again = _copies(blocks)[:2]
    assert all(_signals_equal(first.process(b), second.process(b)) for b in again)
    assert len(again[0].memo) == 1 and len(again[1].memo) == 1
