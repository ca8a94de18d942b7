"""A bad sensor on a simulated vehicle: flagged, its estimators abstain, no false lows."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from backend.codec import Frame
from backend.pipeline.calibrations import shipped_calibration
from backend.pipeline.estimators import production_specs
from backend.pipeline.sensor_health import FleetHealthReference, VehicleHealthTracker, travel_name
from backend.pipeline.vehicle_stream import VehicleStream
from backend.simulate.frames import I2_FULL_SCALE, frame_channels
from estimator.estimation.vehicle import SENSOR_HEALTH, VehicleEstimators
from estimator.simulation.run import RouteInput, RunOutput, RunSpec, simulate_run
from estimator.vehicles import VEHICLE_CLASSES

from .conftest import T0_NS

MU = 0.4
LOW = 0.09
Fault = Callable[[np.ndarray], np.ndarray]


@pytest.fixture(scope="module")
def run() -> RunOutput:
    """87 s of an mbv1 at 144 km/h on dry rail: straight, a 1500 m curve, straight (MEMS sensors)."""
    s = np.arange(0.0, 8000.0, 10.0)
    kappa = np.where((s > 1500) & (s < 3000), 1.0 / 1500.0, 0.0)
    heading = np.concatenate([[0.0], np.cumsum(kappa[:-1] * 10.0)])
    x = np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * 10.0)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * 10.0)])
    route = RouteInput(s, x, y, lambda q: np.full(np.shape(q), 40.0))
    return simulate_run(RunSpec("mbv1", length_m=3500.0, speed_kmh=144.0, mu_default=MU, seed=3, integrator_rate_hz=400.0), route)


def frames(run: RunOutput, channel: str | None = None, fault: Fault | None = None, start_s: int = 20,
           leading_end: str = "A") -> Iterator[Frame]:
    """The run as int16 frames, as the simulated on-board unit sends them; ``channel`` (the
    frame's own end-A name) gets ``fault`` from ``start_s`` on."""
    named = frame_channels(run.channels, leading_end)
    names = tuple(sorted(named))
    data = np.stack([named[n].astype(np.float64) for n in names])
    if channel is not None and fault is not None:
        row = names.index(channel)
        data[row, start_s * 200:] = fault(data[row, start_s * 200:])
    for seq in range(data.shape[1] // 200):
        block = data[:, seq * 200:(seq + 1) * 200]
        scale = tuple(float(max(p / I2_FULL_SCALE, 1e-9)) for p in np.abs(block).max(axis=1))
        quantised = (np.rint(block / np.array(scale)[:, None]) * np.array(scale)[:, None]).astype(np.float32)
        yield Frame(fleet="chiltern", vehicle_id="168110", vehicle_class="mbv1", boot_id="b", seq=seq,
                    t0_ns=T0_NS + seq * 1_000_000_000, rate_hz=200.0, channels=names, samples=quantised,
                    speed_mps=float(run.speed_mps[seq * 200:(seq + 1) * 200].mean()), lat=51.6, lon=-0.55,
                    dtype="i2", scale=scale, leading_end=leading_end)


def stream(with_health: bool) -> VehicleStream:
    estimators = VehicleEstimators(VEHICLE_CLASSES["mbv1"], shipped_calibration("mbv1"), production_specs())
    health = VehicleHealthTracker("mbv1", ("chiltern", "168110"), FleetHealthReference()) if with_health else None
    return VehicleStream("chiltern", "168110", estimators, None, health=health)


def drive(vehicle: VehicleStream, source: Iterator[Frame]) -> tuple[np.ndarray, dict[str, list[str | None]]]:
    """Fused μ per second, and each estimator's abstention reasons per frame."""
    mu, reasons = [], {name: [] for name in vehicle.estimators.names}  # type: dict[str, list[str | None]]
    for frame in source:
        mu.extend(r.mu for r in vehicle.push(frame))
        for name, indications in vehicle.estimators.latest.items():
            reasons[name].append(indications[-1].reason if indications else None)
    return np.array(mu), reasons


def low_share(mu: np.ndarray) -> float:
    finite = mu[np.isfinite(mu)]
    return float(np.mean(finite < LOW)) if finite.size else 0.0


def test_healthy_vehicle_is_ok_and_estimates_dry_rail(run: RunOutput) -> None:
    vehicle = stream(with_health=True)
    mu, _ = drive(vehicle, frames(run))
    assert vehicle.health is not None and vehicle.health.as_json() == {"status": "ok", "channels": {}}
    assert low_share(mu) == 0.0 and np.nanmedian(mu) > 0.2


def test_a_stuck_wheelset_gyro_paints_false_lows_unless_flagged(run: RunOutput) -> None:
    hold: Fault = lambda x: np.repeat(x[::20], 20)[: x.size]  # noqa: E731 - a sample-and-hold at 10 Hz
    unguarded, _ = drive(stream(with_health=False), frames(run, "w1.wz", hold))
    assert low_share(unguarded) > 0.15  # what one bad gyro does to the map
    vehicle = stream(with_health=True)
    guarded, reasons = drive(vehicle, frames(run, "w1.wz", hold))
    assert vehicle.health is not None
    flags = vehicle.health.as_json()
    assert flags["status"] == "degraded" and list(flags["channels"]) == ["w1.wz"]
    assert flags["channels"]["w1.wz"]["fault"] == "stuck"
    assert low_share(guarded) == 0.0 and np.nanmedian(guarded) > 0.2
    # every estimator that reads w1.wz abstains from the flag on; the others carry on
    for name in ("model", "mm", "lateral_force"):
        assert set(reasons[name][25:]) == {SENSOR_HEALTH}, name
    assert SENSOR_HEALTH not in reasons["direct"] and SENSOR_HEALTH not in reasons["yaw_correlation"]


def test_a_biased_trailing_bogie_gyro_leaves_the_fused_mu_near_truth(run: RunOutput) -> None:
    # End B leads: the frame's b1 is the trailing bogie in travel (the estimators' b2).
    assert travel_name("b1.wz", "B") == "b2.wz"
    bias: Fault = lambda x: x + 0.05  # noqa: E731 - 2.9 °/s
    vehicle = stream(with_health=True)
    mu, reasons = drive(vehicle, frames(run, "b1.wz", bias, leading_end="B"))
    assert vehicle.health is not None
    flags = vehicle.health.as_json()["channels"]
    assert list(flags) == ["b1.wz"] and flags["b1.wz"]["fault"] == "biased"
    flagged_at = reasons["direct"].index(SENSOR_HEALTH)
    assert 20 < flagged_at <= 60
    assert set(reasons["direct"][flagged_at:]) == {SENSOR_HEALTH} == set(reasons["yaw_correlation"][flagged_at:])
    assert SENSOR_HEALTH not in reasons["model"] + reasons["mm"] + reasons["lateral_force"]
    late = mu[-20:]
    assert np.isfinite(late).all() and low_share(mu) == 0.0
    assert abs(math.log(float(np.median(late)) / MU)) < math.log(2.0)


def test_a_biased_leading_bogie_gyro_makes_the_whole_estimate_abstain(run: RunOutput) -> None:
    # Every production estimator reads the leading bogie's gyro: nothing valid remains.
    vehicle = stream(with_health=True)
    mu, reasons = drive(vehicle, frames(run, "b1.wz", lambda x: x - 0.05))
    flagged_at = reasons["model"].index(SENSOR_HEALTH)
    assert all(set(r[flagged_at:]) == {SENSOR_HEALTH} for r in reasons.values())
    assert np.isnan(mu[-20:]).all()  # abstained, not low
    assert low_share(mu) == 0.0
