"""The live fleet publisher: ``--duration`` counts seconds of publishing, not of start-up."""

from __future__ import annotations

import time

import msgpack
import pytest

from backend.fleet.publisher import FleetPublisher, make_fleet
from backend.fleet.vehicles import SimulatedVehicle
from backend.network.model import TrackLine
from backend.transport.base import Sample
from backend.transport.memory import MemoryTransport

from .conftest import LONDON

START_UP_S = 1.5  # longer than the run: a busy machine's first simulation
RUN_S = 1.0


def test_a_run_shorter_than_the_start_up_still_publishes(demo_lines: list[TrackLine], monkeypatch: pytest.MonkeyPatch) -> None:
    simulate = SimulatedVehicle.ensure_ahead
    slowed: set[str] = set()

    def slow_first_time(vehicle: SimulatedVehicle, now_ns: int, ahead_ns: int) -> None:
        if vehicle.vehicle_id not in slowed:
            slowed.add(vehicle.vehicle_id)
            time.sleep(START_UP_S)
        simulate(vehicle, now_ns, ahead_ns)

    monkeypatch.setattr(SimulatedVehicle, "ensure_ahead", slow_first_time)
    transport = MemoryTransport()
    received: list[Sample] = []
    transport.subscribe("adhesion/v1/**", received.append)
    vehicles = make_fleet(demo_lines, 2, LONDON)
    started = time.monotonic()
    published = FleetPublisher(transport, vehicles).run(RUN_S)
    took = time.monotonic() - started
    assert slowed == {v.vehicle_id for v in vehicles}
    # The seconds the start-up took (both vehicles' in turn) are published at once, then the run's own.
    assert published >= len(vehicles) * int(len(vehicles) * START_UP_S), published
    frames = [s for s in received if s.key.endswith("/imu")]
    assert len(frames) == published
    for vehicle in vehicles:
        seqs = [msgpack.unpackb(s.payload)["seq"] for s in frames if f"/{vehicle.vehicle_id}/" in s.key]
        assert seqs and seqs == list(range(len(seqs)))  # in order, none skipped
    assert took >= len(vehicles) * START_UP_S + RUN_S - 0.1  # the duration started after the start-up
