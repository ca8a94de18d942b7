"""Where a vehicle was at a given time: map-matched fixes, interpolated to an estimate's time.

An estimate refers to the centre of its window, seconds before the newest frame; frames carry a
fix at their middle. The vehicle's chainage at the estimate's time is interpolated between the
two fixes around it when both lie on the same line (linear in time: the speed over two seconds
changes little), or taken from the nearer fix otherwise.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from backend.network.matching import Direction, Fix, MapMatcher, MatchState

HISTORY = 30  # fixes kept per vehicle: more than the longest estimator window
MAX_BRIDGE_S = 3.0  # a fix farther than this from the estimate's time says nothing about it


@dataclass(frozen=True, slots=True)
class Placed:
    time_s: float
    line_id: str | None
    chainage_m: float | None
    direction: Direction | None


class VehicleTrack:
    """One vehicle's recent fixes on the network (one per frame)."""

    def __init__(self, matcher: MapMatcher | None) -> None:
        self._matcher = matcher
        self._state: MatchState | None = None
        self._fixes: deque[Placed] = deque(maxlen=HISTORY)

    def reset(self) -> None:
        self._state = None
        self._fixes.clear()

    def add(self, fix: Fix, reported: tuple[str, float] | None = None) -> Placed:
        """Add a frame's fix; ``reported`` is the vehicle's own (line_id, chainage), which wins."""
        direction = None
        if self._matcher is not None:
            match, self._state = self._matcher.match(fix, self._state)
            if match is not None:
                placed = Placed(fix.time_s, match.line_id, match.chainage_m, match.direction)
                direction = match.direction
            else:
                placed = Placed(fix.time_s, None, None, None)
        else:
            placed = Placed(fix.time_s, None, None, None)
        if reported is not None:
            placed = Placed(fix.time_s, reported[0], reported[1], direction or self._direction_from(reported))
        self._fixes.append(placed)
        return placed

    def _direction_from(self, reported: tuple[str, float]) -> Direction | None:
        previous = self._fixes[-1] if self._fixes else None
        if previous is None or previous.line_id != reported[0] or previous.chainage_m is None:
            return None
        step = reported[1] - previous.chainage_m
        if abs(step) < 1.0:
            return previous.direction
        return "increasing" if step > 0 else "decreasing"

    def at(self, time_s: float) -> Placed:
        """The vehicle's place at ``time_s`` (line None: off the map, or no fix near that time)."""
        # the latest fix at or before, the earliest at or after (the first of equal times: as max/min pick)
        before: Placed | None = None
        after: Placed | None = None
        for p in self._fixes:
            t = p.time_s
            if t <= time_s and (before is None or t > before.time_s):
                before = p
            if t >= time_s and (after is None or t < after.time_s):
                after = p
        candidates = [p for p in (before, after) if p is not None and abs(p.time_s - time_s) <= MAX_BRIDGE_S]
        if not candidates:
            return Placed(time_s, None, None, None)
        if (
            before is not None and after is not None and len(candidates) == 2 and before.line_id is not None
            and before.line_id == after.line_id and after.time_s > before.time_s
            and before.chainage_m is not None and after.chainage_m is not None
        ):
            w = (time_s - before.time_s) / (after.time_s - before.time_s)
            chainage = before.chainage_m + w * (after.chainage_m - before.chainage_m)
            return Placed(time_s, before.line_id, chainage, after.direction or before.direction)
        nearest = min(candidates, key=lambda p: abs(p.time_s - time_s))
        return Placed(time_s, nearest.line_id, nearest.chainage_m, nearest.direction)


def fix_of(lat: float, lon: float, time_s: float, accuracy_m: float | None, heading_deg: float | None,
           speed_mps: float, odometer_m: float | None) -> Fix:
    return Fix(lon, lat, time_s, accuracy_m if accuracy_m is not None and math.isfinite(accuracy_m) else 5.0,
               heading_deg, speed_mps, odometer_m)
