"""Passes: one vehicle's continuous run over one segment (interfaces.md §3).

A pass starts when the vehicle's body centre enters the segment and ends when it leaves, stops
for more than 60 s, or reverses. The builder follows one vehicle's placed estimates in time
order and hands back each pass once it has ended.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from backend.pipeline.vehicle_stream import EstimateRecord

MAX_STOP_S = 60.0
STOPPED_MPS = 0.5


@dataclass
class Pass:
    """A pass with the estimates that refer to it."""

    segment_id: str
    direction: str
    records: list[EstimateRecord] = field(default_factory=list)

    @property
    def entered_ns(self) -> int:
        return self.records[0].time_ns

    @property
    def left_ns(self) -> int:
        return self.records[-1].time_ns

    def valid(self) -> list[EstimateRecord]:
        return [r for r in self.records if math.isfinite(r.mu)]

    def median(self, name: str | None = None) -> float:
        values = [r.mu if name is None else r.per_estimator.get(name, math.nan) for r in self.records]
        finite = [v for v in values if math.isfinite(v)]
        return float(np.median(finite)) if finite else math.nan


class PassBuilder:
    """Cuts one vehicle's estimates into passes."""

    def __init__(self) -> None:
        self._open: Pass | None = None
        self._stopped_since_ns: int | None = None

    def add(self, record: EstimateRecord, segment_id: str | None) -> list[Pass]:
        closed: list[Pass] = []
        current = self._open
        if current is not None and self._ends(current, record, segment_id):
            closed.append(current)
            self._open = current = None
            self._stopped_since_ns = None
        if segment_id is None or record.direction is None:
            return closed  # off the map, or direction not known yet: no pass
        if current is None:
            self._open = current = Pass(segment_id, record.direction)
        current.records.append(record)
        self._track_stop(record)
        return closed

    def pending(self) -> list[Pass]:
        """The open pass (if any), as :meth:`flush` would hand it back, without ending it."""
        return [self._open] if self._open is not None else []

    def copy(self) -> PassBuilder:
        """An independent builder in this one's state (to go back to if what follows is undone)."""
        twin = PassBuilder()
        if self._open is not None:
            twin._open = Pass(self._open.segment_id, self._open.direction, list(self._open.records))
        twin._stopped_since_ns = self._stopped_since_ns
        return twin

    def flush(self) -> list[Pass]:
        """End the open pass (the vehicle went offline, or the batch of a replay is over)."""
        closed = [self._open] if self._open is not None else []
        self._open = None
        self._stopped_since_ns = None
        return closed

    def _ends(self, current: Pass, record: EstimateRecord, segment_id: str | None) -> bool:
        if segment_id != current.segment_id or record.direction != current.direction:
            return True  # left the segment, or reversed
        if record.time_ns - current.left_ns > MAX_STOP_S * 1e9:
            return True  # a hole in the data as long as a stop
        return self._stopped_since_ns is not None and record.time_ns - self._stopped_since_ns > MAX_STOP_S * 1e9

    def _track_stop(self, record: EstimateRecord) -> None:
        if math.isfinite(record.speed_mps) and record.speed_mps < STOPPED_MPS:
            if self._stopped_since_ns is None:
                self._stopped_since_ns = record.time_ns
        else:
            self._stopped_since_ns = None
