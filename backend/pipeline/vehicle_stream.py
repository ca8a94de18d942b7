"""One vehicle's frames, in order, through its estimators to placed estimates.

Sequence accounting follows wire-format.md: a new ``boot_id`` starts a new sequence; a gap in
``seq`` counts the frames missing; where more than ``max_gap_s`` of data is missing, or time
runs backwards, the estimators' windows restart instead of bridging the gap.

Every accepted frame also goes through the vehicle's sensor-health tracker (when it has one):
the channels it declares unusable are withheld from the estimators, so those that need them
abstain. Sensor health is not reset by gaps or new boots: a broken sensor stays broken.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from backend.codec import Frame, travel_channels
from backend.network.matching import MapMatcher
from backend.pipeline.placement import VehicleTrack, fix_of
from backend.pipeline.sensor_health import VehicleHealthTracker
from estimator.estimation.base import SampleBlock
from estimator.estimation.vehicle import VehicleEstimators

NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class EstimateRecord:
    """A fused per-second estimate, placed on the network (or not: off the map)."""

    time_ns: int
    fleet: str
    vehicle_id: str
    line_id: str | None
    chainage_m: float | None
    direction: str | None
    speed_mps: float
    mu: float
    confidence: float
    band: str | None
    per_estimator: dict[str, float]
    calibration_id: str


@dataclass(slots=True)
class StreamCounters:
    frames: int = 0
    missing: int = 0
    restarts: int = 0
    late: int = 0  # older than what was already processed: cannot be estimated any more
    off_map: int = 0


@dataclass(slots=True)
class _Sequence:
    boot_id: str
    seq: int
    t_end_ns: int


@dataclass
class VehicleStream:
    """The estimator state and track of one vehicle (one instance per (fleet, vehicle_id))."""

    fleet: str
    vehicle_id: str
    estimators: VehicleEstimators
    matcher: MapMatcher | None
    max_gap_s: float = 2.0
    health: VehicleHealthTracker | None = None
    counters: StreamCounters = field(default_factory=StreamCounters)
    _track: VehicleTrack = field(init=False)
    _last: _Sequence | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self._track = VehicleTrack(self.matcher)

    def push(self, frame: Frame) -> list[EstimateRecord]:
        """Process the vehicle's next frame; returns the estimates it completes."""
        if not self._accept_sequence(frame):
            return []
        self.counters.frames += 1
        placed = self._track.add(
            fix_of(frame.lat, frame.lon, frame.t_mid_ns / NS, frame.gnss_accuracy_m, frame.heading_deg, frame.speed_mps, frame.odometer_m),
            (frame.track.line_id, frame.track.chainage_m) if frame.track is not None else None,
        )
        if placed.line_id is None:
            self.counters.off_map += 1
        unusable = self.health.update(frame) if self.health is not None else frozenset()
        channels = travel_channels(frame)
        # one float64 conversion of every channel (rows of one array) instead of one per channel
        rows = np.array(list(channels.values()), dtype=np.float64) if channels else ()
        block = SampleBlock(frame.t0_ns / NS, frame.rate_hz, frame.speed_mps, dict(zip(channels, rows, strict=True)))
        records = []
        for fused in self.estimators.push(block, unusable):
            where = self._track.at(fused.time_s)
            records.append(
                EstimateRecord(
                    time_ns=round(fused.time_s * NS),
                    fleet=self.fleet,
                    vehicle_id=self.vehicle_id,
                    line_id=where.line_id,
                    chainage_m=where.chainage_m,
                    direction=where.direction,
                    speed_mps=self.estimators.speed_at(fused.time_s),
                    mu=fused.mu,
                    confidence=fused.confidence,
                    band=fused.band,
                    per_estimator=dict(fused.per_estimator),
                    calibration_id=self.estimators.calibration_id,
                )
            )
        return records

    def _accept_sequence(self, frame: Frame) -> bool:
        last = self._last
        gap_ns = int(self.max_gap_s * NS)
        if last is None or frame.boot_id != last.boot_id:
            if last is not None:
                self._restart()
        elif frame.seq <= last.seq:
            self.counters.late += 1
            return False
        else:
            self.counters.missing += frame.seq - last.seq - 1
            if frame.t0_ns < last.t_end_ns - NS // 10 or frame.t0_ns - last.t_end_ns > gap_ns:
                self._restart()
        self._last = _Sequence(frame.boot_id, frame.seq, frame.t_end_ns)
        return True

    def _restart(self) -> None:
        self.counters.restarts += 1
        self.estimators.reset()
        self._track.reset()


StreamFactory = Callable[[str, str, str], VehicleStream]
