"""``adhesion fleet``: N simulated vehicles publishing frames over Zenoh in real time."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol
from zoneinfo import ZoneInfo

import numpy as np

from backend.codec import alive_key, encode_frame, frame_key
from backend.core.clock import Clock, SystemClock
from backend.fleet.vehicles import SimulatedVehicle
from backend.network.model import TrackLine
from backend.transport.base import Transport

AHEAD_NS = 5_000_000_000  # a simulated vehicle's frames are simulated this far ahead of now

MIN_LINE_M = 8_000.0
TICK_S = 0.05  # how often due frames are sent: a frame waits at most this long after its second


def make_fleet(lines: Sequence[TrackLine], count: int, zone: ZoneInfo, fleet: str = "demo", seed: int = 1) -> list[SimulatedVehicle]:
    """Vehicles spread over the longer lines, alternating class and direction."""
    usable = [line for line in lines if line.parts and line.parts[0].to_m - line.parts[0].from_m >= MIN_LINE_M]
    if not usable:
        raise ValueError("the network has no line long enough for the simulated fleet")
    rng = np.random.default_rng(seed)
    vehicles = []
    for i in range(count):
        line = usable[i % len(usable)]
        part = line.parts[0]
        chainage = float(rng.uniform(part.from_m + 500.0, part.to_m - 500.0))
        vehicles.append(SimulatedVehicle(
            fleet=fleet, vehicle_id=f"sim{i + 1:04d}", vehicle_class=("mbv1", "mk3-bt10")[i % 2], line=line,
            chainage_m=chainage, direction=("increasing", "decreasing")[(i // 2) % 2], seed=seed * 100_000 + i * 1000, zone=zone,
        ))
    return vehicles


class PayloadSource(Protocol):
    """A vehicle that hands over ready-made payloads (e.g. :class:`backend.fleet.prerecorded.ReplayVehicle`)."""

    fleet: str
    vehicle_id: str
    boot_id: str

    def due(self, now_ns: int) -> list[tuple[int, bytes]]: ...


class PublishLog:
    """When each frame was put (wall clock, ns), for a load test's latency accounting.

    It also keeps this process's CPU seconds from its creation (after the fleet was built) to
    :meth:`save`, so that a load test can tell the cost of publishing from that of start-up.
    """

    def __init__(self) -> None:
        self.vehicle: list[int] = []
        self.seq: list[int] = []
        self.published_ns: list[int] = []
        self._cpu_at_start_s = time.process_time()

    def add(self, vehicle_index: int, seq: int, published_ns: int) -> None:
        self.vehicle.append(vehicle_index)
        self.seq.append(seq)
        self.published_ns.append(published_ns)

    def save(self, path: Path, fleet: Sequence[SimulatedVehicle | PayloadSource]) -> None:
        """An ``.npz`` with ``fleet``, ``vehicle_id``, ``boot_id`` per vehicle, ``vehicle``, ``seq``, ``published_ns`` per
        frame, and ``publish_cpu_s`` (CPU seconds of this process since the log was created)."""
        cpu_s = time.process_time() - self._cpu_at_start_s
        with open(path, "wb") as out:  # np.savez would add ".npz" to a name without it
            np.savez(out, fleet=np.array([v.fleet for v in fleet]), vehicle_id=np.array([v.vehicle_id for v in fleet]),
                     boot_id=np.array([v.boot_id for v in fleet]), vehicle=np.array(self.vehicle, dtype=np.int32),
                     seq=np.array(self.seq, dtype=np.int64), published_ns=np.array(self.published_ns, dtype=np.int64),
                     publish_cpu_s=np.float64(cpu_s))


class FleetPublisher:
    """Publishes every vehicle's frames when their second is complete.

    Simulated vehicles keep a chunk simulated ahead; payload sources (replayed runs) are ready.
    """

    def __init__(self, transport: Transport, vehicles: Sequence[SimulatedVehicle | PayloadSource], clock: Clock | None = None,
                 log: PublishLog | None = None) -> None:
        self.transport = transport
        self.vehicles = list(vehicles)
        self.clock = clock or SystemClock()
        self.published = 0
        self.log = log
        self._keys = [frame_key(v.fleet, v.vehicle_id) for v in self.vehicles]
        self._tokens: list = []
        self._stop = threading.Event()

    def run(self, duration_s: float | None) -> int:
        """Publish until stopped or for ``duration_s`` seconds of publishing; returns the frames put.

        The simulated vehicles' first chunks are simulated before the duration starts to count:
        on a busy machine that start-up can take longer than a short run, which would otherwise
        end before its first frame. Their frames start when the simulation started, so the
        seconds it took are published at once, then every second as it completes.
        """
        for vehicle in self.vehicles:
            self._tokens.append(self.transport.declare_token(alive_key(vehicle.fleet, vehicle.vehicle_id)))
        now = self.clock.now_ns()
        for vehicle in self.vehicles:
            if isinstance(vehicle, SimulatedVehicle):
                vehicle.ensure_ahead(now, AHEAD_NS)
        started = time.monotonic()
        try:
            while not self._stop.is_set() and (duration_s is None or time.monotonic() - started < duration_s):
                now = self.clock.now_ns()
                for index, vehicle in enumerate(self.vehicles):
                    if isinstance(vehicle, SimulatedVehicle):
                        vehicle.ensure_ahead(now, AHEAD_NS)
                        due = [(frame.seq, encode_frame(frame)) for frame in vehicle.due(now)]
                    else:
                        due = vehicle.due(now)
                    for seq, payload in due:
                        if self.log is not None:
                            self.log.add(index, seq, time.time_ns())
                        self.transport.publish(self._keys[index], payload)
                        self.published += 1
                self._stop.wait(max(0.0, TICK_S - (time.monotonic() - started) % TICK_S))
        finally:
            for token in self._tokens:
                token.close()
            self._tokens.clear()
        return self.published

    def stop(self) -> None:
        self._stop.set()
