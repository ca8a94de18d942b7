"""Per-frame cost of the sensor-health checks against the estimators' own cost (16 channels, 200 Hz).

    .venv/bin/python tests/bench/bench_sensor_health.py

Both are timed in the same run (best of 3), so the printed share holds on a noisy machine.
"""

from __future__ import annotations

import timeit

import numpy as np

from backend.codec import Frame
from backend.pipeline.calibrations import shipped_calibration
from backend.pipeline.estimators import production_specs
from backend.pipeline.sensor_health import FleetHealthReference, VehicleHealthTracker
from estimator.estimation.base import SampleBlock
from estimator.estimation.vehicle import VehicleEstimators
from estimator.vehicles import VEHICLE_CLASSES

VEHICLES, SECONDS, RATE_HZ = 20, 120, 200
CHANNELS = tuple(sorted(f"{body}.{quantity}" for body in ("w1", "w2", "w3", "w4", "b1", "b2", "c") for quantity in ("ay", "wz")))


def _frame(rng: np.random.Generator, vehicle: int, second: int) -> Frame:
    samples = rng.normal(0.0, 0.01, (len(CHANNELS), RATE_HZ)).astype(np.float32)
    return Frame(fleet="f", vehicle_id=str(vehicle), vehicle_class="mbv1", boot_id="b", seq=second,
                 t0_ns=second * 10**9, rate_hz=float(RATE_HZ), channels=CHANNELS, samples=samples,
                 speed_mps=30.0, lat=51.0, lon=0.0)


def main() -> None:
    rng = np.random.default_rng(0)
    fleet = FleetHealthReference()
    trackers = [VehicleHealthTracker("mbv1", ("f", str(v)), fleet) for v in range(VEHICLES)]
    frames = [[_frame(rng, v, s) for s in range(SECONDS)] for v in range(VEHICLES)]

    def health() -> None:
        for second in range(SECONDS):
            for vehicle in range(VEHICLES):
                trackers[vehicle].update(frames[vehicle][second])

    estimators = VehicleEstimators(VEHICLE_CLASSES["mbv1"], shipped_calibration("mbv1"), production_specs())
    blocks = [
        SampleBlock(float(s), float(RATE_HZ), 30.0, {n: frames[0][s].samples[j].astype(np.float64) for j, n in enumerate(CHANNELS)})
        for s in range(SECONDS)
    ]

    def estimate() -> None:
        estimators.reset()
        for block in blocks:
            estimators.push(block)

    per_frame_health = min(timeit.repeat(health, number=1, repeat=3)) / (VEHICLES * SECONDS)
    per_frame_estimators = min(timeit.repeat(estimate, number=1, repeat=3)) / SECONDS
    print(f"sensor health: {per_frame_health * 1e6:.0f} us per frame ({VEHICLES} vehicles x {SECONDS} s, fleet reference on)")
    print(f"estimators:    {per_frame_estimators * 1e6:.0f} us per frame")
    print(f"health checks cost {100 * per_frame_health / per_frame_estimators:.1f} % of the estimators")


if __name__ == "__main__":
    main()
