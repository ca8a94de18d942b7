"""Sensor health on simulated sensor data: no false flags on healthy sensors, every fault found."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.health import (
    ChannelHealthMonitor,
    ChannelReference,
    HealthThresholds,
    frame_statistics,
    second_faults,
)
from estimator.simulation.run import RouteInput, RunOutput, RunSpec, simulate_run

RATE = 200


def curvy_route(speed_mps: float, length_m: float = 14_000.0, radius_m: float = 600.0) -> RouteInput:
    """Straight, a left curve, straight, a right curve, … (a polyline every 10 m)."""
    s = np.arange(0.0, length_m, 10.0)
    phase = (s // 700.0) % 4
    kappa = np.select([phase == 1, phase == 3], [1.0 / radius_m, -1.0 / radius_m], 0.0)
    heading = np.concatenate([[0.0], np.cumsum(kappa[:-1] * 10.0)])
    x = np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * 10.0)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * 10.0)])
    return RouteInput(s, x, y, lambda q: np.full(np.shape(q), speed_mps))


def simulate(seed: int, grade: str = "mems", speed_mps: float = 30.0, length_m: float = 3000.0) -> RunOutput:
    spec = RunSpec("mbv1", length_m=length_m, seed=seed, sensor_grade=grade, integrator_rate_hz=400.0)
    return simulate_run(spec, curvy_route(speed_mps, length_m + 1000.0))


def stacked(run: RunOutput, names: tuple[str, ...] | None = None) -> tuple[tuple[str, ...], np.ndarray]:
    names = names or tuple(sorted(run.channels))
    return names, np.stack([run.channels[n].astype(np.float64) for n in names])


def monitor_run(names: tuple[str, ...], data: np.ndarray, speed: np.ndarray, monitor: ChannelHealthMonitor | None = None,
                reference: dict[str, ChannelReference] | None = None) -> tuple[ChannelHealthMonitor, list[tuple[int, frozenset[str]]]]:
    """Feed one-second frames; returns the monitor and (second, unhealthy channels) after each."""
    monitor = monitor or ChannelHealthMonitor()
    history = []
    for k in range(data.shape[1] // RATE):
        cut = slice(k * RATE, (k + 1) * RATE)
        history.append((k, monitor.update(float(k), names, data[:, cut], RATE, float(speed[cut].mean()), reference=reference)))
    return monitor, history


def first_flag(history: list[tuple[int, frozenset[str]]]) -> int | None:
    return next((k for k, bad in history if bad), None)


@pytest.fixture(scope="module")
def mems_run() -> RunOutput:
    return simulate(seed=11)


# ---------------------------------------------------------------------------- no false flags


@pytest.mark.parametrize(("seed", "grade", "speed_mps", "length_m"), [
    (0, "mems", 30.0, 6000.0), (1, "fog", 30.0, 6000.0), (2, "mems", 55.0, 8000.0), (3, "mems", 12.0, 2000.0),
    (4, "fog", 55.0, 8000.0), (5, "mems", 40.0, 6000.0),
])
def test_healthy_sensors_are_never_flagged(seed: int, grade: str, speed_mps: float, length_m: float) -> None:
    run = simulate(seed, grade, speed_mps, length_m)
    names, data = stacked(run)
    monitor, history = monitor_run(names, data, run.speed_mps)
    assert len(history) >= 140
    assert first_flag(history) is None, {k: v for k, v in history if v}
    assert all(s.healthy for s in monitor.status().values())
    # the bias check ran (enough siblings and history), with room to spare
    offsets = monitor.levels.offset
    assert np.isfinite(offsets).sum() >= 12
    assert np.nanmax(np.abs(offsets)) < 0.5 * 0.35


def test_a_vehicle_with_two_gyros_is_never_flagged_over_a_long_run() -> None:
    # Two yaw-rate gyros cannot be compared with each other: the slow check against zero applies.
    run = simulate(seed=6, length_m=12_000.0)
    names, data = stacked(run, ("b1.ay", "b1.wz", "b2.ay", "b2.wz", "w1.ay"))
    monitor, history = monitor_run(names, data, run.speed_mps)
    assert len(history) > 350 and first_flag(history) is None


def test_int16_quantised_frames_are_healthy(mems_run: RunOutput) -> None:
    names, data = stacked(mems_run)
    monitor = ChannelHealthMonitor()
    for k in range(60):
        block = data[:, k * RATE:(k + 1) * RATE]
        scale = np.abs(block).max(axis=1) / 32_000  # as the simulated on-board unit encodes
        quantised = np.rint(block / scale[:, None]) * scale[:, None]
        monitor.update(float(k), names, quantised.astype(np.float32), RATE, 30.0, full_scale=32_767 * scale)
    assert monitor.unhealthy == frozenset()


# ----------------------------------------------------------------------------------- faults


def with_fault(run: RunOutput, channel: str, start_s: int, fault) -> tuple[tuple[str, ...], np.ndarray]:  # type: ignore[no-untyped-def]
    names, data = stacked(run)
    row = names.index(channel)
    data[row, start_s * RATE:] = fault(data[row, start_s * RATE:])
    return names, data


@pytest.mark.parametrize(("channel", "fault", "expected"), [
    ("w2.ay", lambda x: np.zeros_like(x), "dead"),
    ("b1.wz", lambda x: np.full_like(x, 0.0123), "stuck"),  # frozen at a level away from zero
    ("w1.wz", lambda x: np.repeat(x[::20], 20)[: x.size], "stuck"),  # sample-and-hold at 10 Hz
    ("w1.ay", lambda x: np.clip(x, -np.quantile(np.abs(x), 0.9), np.quantile(np.abs(x), 0.9)), "saturated"),
    ("b2.wz", lambda x: x + 0.05, "biased"),  # 2.9 °/s
    ("c.ay", lambda x: x - 0.8, "biased"),  # 82 mg
])
def test_each_fault_is_found_on_its_channel_only(mems_run: RunOutput, channel: str, fault, expected: str) -> None:  # type: ignore[no-untyped-def]
    names, data = with_fault(mems_run, channel, 30, fault)
    monitor, history = monitor_run(names, data, mems_run.speed_mps)
    flagged = first_flag(history)
    assert flagged is not None and flagged >= 30
    # per-second faults after 3 seconds of evidence; a bias once its level has moved (τ 20 s)
    assert flagged - 30 <= (3 if expected != "biased" else 40)
    assert monitor.unhealthy == {channel}
    status = monitor.status()[channel]
    assert (status.healthy, status.fault, status.since_s) == (False, expected, float(flagged))
    assert status.detail
    # once unhealthy it stays so while the fault lasts (no flicker)
    assert all(bad == {channel} for k, bad in history if k >= flagged)


def test_a_biased_gyro_is_found_without_siblings_by_its_long_level() -> None:
    rng = np.random.default_rng(3)
    names = ("b1.wz", "b2.wz")
    monitor = ChannelHealthMonitor()
    flagged = None
    for k in range(420):
        data = rng.normal(0.0, 2e-3, (2, RATE))
        data[0] += 0.05  # 2.9 °/s, for 7 minutes: no train turns that long
        if monitor.update(float(k), names, data, RATE, 30.0):
            flagged = flagged if flagged is not None else k
    assert flagged is not None and 300 <= flagged <= 330
    assert monitor.unhealthy == {"b1.wz"} and monitor.status()["b1.wz"].fault == "biased"


# ------------------------------------------------------------------------------- hysteresis


def noise_frames(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.normal(0.0, [[0.05], [2e-3], [0.05], [2e-3], [0.05], [2e-3]], (6, n * RATE))


NAMES6 = ("b1.ay", "b1.wz", "b2.ay", "b2.wz", "c.ay", "c.wz")


def test_two_bad_seconds_do_not_trip_and_a_fault_clears_after_30_clean_seconds() -> None:
    rng = np.random.default_rng(4)
    data = noise_frames(rng, 120)
    data[0, 10 * RATE:12 * RATE] = 0.0  # two dead seconds: a glitch, not a fault
    data[0, 40 * RATE:50 * RATE] = 0.0  # ten: a fault, then it recovers
    speed = np.full(data.shape[1], 30.0)
    monitor, history = monitor_run(NAMES6, data, speed)
    flagged = [k for k, bad in history if bad]
    assert flagged[0] == 42 and flagged[-1] == 49 + 30 - 1
    assert all(history[k][1] == {"b1.ay"} for k in flagged)
    assert len(flagged) == len(range(42, 79))


def test_restored_flags_hold_until_the_channel_proves_clean() -> None:
    rng = np.random.default_rng(5)
    monitor = ChannelHealthMonitor()
    monitor.restore({"b2.wz": ("biased", 1000.0, "stored earlier")})
    assert monitor.unhealthy == {"b2.wz"} and monitor.status()["b2.wz"].since_s == 1000.0
    data = noise_frames(rng, 40)
    _, history = monitor_run(NAMES6, data, np.full(data.shape[1], 30.0), monitor)
    assert history[28][1] == {"b2.wz"} and history[29][1] == frozenset()


# ------------------------------------------------------------------------ fleet and history


def test_fleet_reference_removes_what_is_normal_for_a_channel() -> None:
    rng = np.random.default_rng(6)
    data = noise_frames(rng, 60)
    data[4] += 0.5  # the body accelerometer reads 0.5 m/s² more than the bogies' (say, roll)
    speed = np.full(data.shape[1], 30.0)
    _, alone = monitor_run(NAMES6, data, speed)
    assert first_flag(alone) is not None  # against its siblings alone, that is a bias
    fleet = {"c.ay": ChannelReference(offset=0.5, spread=0.02)}
    _, with_fleet = monitor_run(NAMES6, data, speed, reference=fleet)
    assert first_flag(with_fleet) is None  # the whole fleet's body accelerometers read so


def test_a_channel_gone_quiet_against_its_reference_is_dead() -> None:
    rng = np.random.default_rng(7)
    data = noise_frames(rng, 100)
    data[0] *= 6.0  # a bogie accelerometer at line speed: 0.3 m/s²
    # still moving, above the flat limit (3e-4 m/s²), but 500 times less than before
    data[0, 80 * RATE:] *= 0.002
    speed = np.full(data.shape[1], 30.0)
    monitor, history = monitor_run(NAMES6, data, speed)  # its own history (60 s of it) is the reference
    assert first_flag(history) == 82 and monitor.status()["b1.ay"].fault == "dead"
    fleet = {"b1.ay": ChannelReference(moving_std=0.3)}
    monitor, history = monitor_run(NAMES6, data[:, 80 * RATE:], speed[80 * RATE:], reference=fleet)
    assert first_flag(history) == 2 and monitor.unhealthy == {"b1.ay"}
    _, history = monitor_run(NAMES6, data[:, 80 * RATE:], np.zeros(20 * RATE), reference=fleet)
    assert first_flag(history) is None  # at a standstill, a quiet sensor is no evidence


# ------------------------------------------------------------------------------ statistics


def test_frame_statistics_and_per_second_faults() -> None:
    rng = np.random.default_rng(8)
    x = rng.normal(0.0, 0.1, (5, 200))
    x[1] = 0.0  # dead
    x[2, 50:70] = x[2, 50]  # 20 identical samples
    x[3] = np.clip(x[3], -0.1, 0.1)  # ~32 % on the rails
    x[4, :10] = 3.0  # at the known full scale
    stats = frame_statistics(x.astype(np.float32), full_scale=[math.nan, 1.0, 1.0, 1.0, 3.0])
    # a flat channel sits on its own extremes: its repeats are not counted as a run
    assert stats.longest_run.tolist()[:3] == [1, 1, 20] and stats.extreme_share[1] == 1.0
    assert stats.extreme_share[3] > 0.1 and stats.extreme_share[0] == pytest.approx(1 / 200)
    assert stats.rail_share.tolist()[4] == pytest.approx(0.05) and stats.rail_share[0] == 0.0
    names = ("w1.ay", "w2.ay", "b1.wz", "c.ay", "w3.ay")
    assert second_faults(names, stats, 200.0) == [None, "dead", "stuck", "saturated", "saturated"]
    # a quantity without limits (none configured) is never judged
    only_wz = HealthThresholds(limits={"wz": HealthThresholds().limits["wz"]})
    assert second_faults(names, stats, 200.0, only_wz) == [None, None, "stuck", None, None]


def test_slowing_down_never_looks_quiet() -> None:
    # The quiet check's margin: a healthy channel's std at 15 m/s against its median at 55 m/s.
    fast, slow = simulate(seed=21, speed_mps=55.0, length_m=5000.0), simulate(seed=22, speed_mps=15.0, length_m=1400.0)
    per_second = []
    for run in (fast, slow):
        names, data = stacked(run)
        n = data.shape[1] // RATE
        per_second.append(data[:, : n * RATE].reshape(len(names), n, RATE).std(axis=2))
    ratio = np.median(per_second[0], axis=1) / per_second[1].min(axis=1)
    assert ratio.max() * 4 < 1.0 / HealthThresholds().quiet_ratio, dict(zip(names, ratio.round(1)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_frame_mean_and_std_are_numpys_bit_for_bit(dtype: type) -> None:
    """The standard deviation reuses the mean (one reduction fewer): still numpy's ``std``."""
    rng = np.random.default_rng(6)
    for n in (1, 2, 9, 129, 200, 1000):
        for order in ("C", "F"):
            x = np.asarray(rng.normal(rng.normal(), 10.0 ** rng.uniform(-5, 2), (14, n)).astype(dtype), order=order)
            stats = frame_statistics(x)
            np.testing.assert_array_equal(stats.mean, x.mean(axis=1, dtype=np.float64))
            np.testing.assert_array_equal(stats.std, x.std(axis=1, dtype=np.float64))
