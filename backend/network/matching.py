"""Map matching: a GNSS fix (+ heading, + the previous match) → (line_id, chainage, direction).

An online hidden-Markov matcher in the spirit of Newson & Krumm (2009): each fix has candidate
positions on the lines near it; a candidate's cost is its distance from the fix (and its
disagreement with the heading), plus the cheapest way to reach it from the previous fix's
candidates. Staying on a line costs the mismatch between chainage travelled and distance
travelled; moving to another line costs extra in proportion to how far apart the two lines are
there, so a vehicle stays on its own track beside a parallel line and changes line where the two
meet (a junction). Costs are negative log-likelihoods (dimensionless).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from backend.network.geodesy import LocalProjection
from backend.network.model import TrackLine

Direction = Literal["increasing", "decreasing"]

GRID_CELL_M = 250.0
GEOMETRY_SIGMA_M = 5.0  # how far the stored geometry may lie from the real track, 1 sigma
HEADING_SIGMA_DEG = 20.0
MIN_SPEED_FOR_HEADING_MPS = 2.0
SWITCH_COST = 2.0  # changing line at a place where the two lines meet
SWITCH_SEPARATION_M = 4.0  # each this many metres between the lines adds (sep/this)^2 / 2
MAX_SWITCH_COST = 12.0
MAX_GAP_S = 60.0  # beyond this the previous match says nothing about this one
MAX_HYPOTHESES = 8
MAX_ACCURACY_M = 50.0
MAX_CACHED_NEIGHBOURHOODS = 65536  # grid neighbourhoods kept per matcher (a few MB at most)


@dataclass(frozen=True, slots=True)
class Fix:
    """One GNSS position report, with what else the vehicle knows."""

    lon: float
    lat: float
    time_s: float
    accuracy_m: float = 5.0
    heading_deg: float | None = None
    speed_mps: float | None = None
    odometer_m: float | None = None


@dataclass(frozen=True, slots=True)
class Match:
    """Where a fix lies on the network."""

    line_id: str
    chainage_m: float
    direction: Direction | None
    offset_m: float  # distance from the fix to the line


@dataclass(frozen=True, slots=True)
class _Hypothesis:
    line: int
    chainage_m: float
    x: float
    y: float
    cost: float
    direction: Direction | None


@dataclass(frozen=True, slots=True)
class MatchState:
    """What the matcher remembers of one vehicle between fixes (immutable; one per vehicle)."""

    time_s: float
    x: float
    y: float
    odometer_m: float | None
    hypotheses: tuple[_Hypothesis, ...] = field(default_factory=tuple)


@dataclass(frozen=True, slots=True)
class _Candidate:
    line: int
    chainage_m: float
    x: float
    y: float
    distance_m: float
    azimuth_deg: float  # direction of increasing chainage at that point


class MapMatcher:
    """Matches fixes to a fixed set of lines. Thread-safe: all per-vehicle memory is in ``MatchState``.

    Parameters
    ----------
    lines : the network's lines
    max_offset_m : a fix farther than this (plus 3 sigma of its accuracy) from every line is off the map
    """

    def __init__(self, lines: list[TrackLine] | tuple[TrackLine, ...], max_offset_m: float = 100.0) -> None:
        if not lines:
            raise ValueError("map matching needs at least one line")
        self.lines = tuple(lines)
        self.max_offset_m = max_offset_m
        all_lon = np.concatenate([p.lon for line in self.lines for p in line.parts])
        all_lat = np.concatenate([p.lat for line in self.lines for p in line.parts])
        self.projection = LocalProjection(float(all_lon.mean()), float(all_lat.mean()))
        self._build_edges()

    def _build_edges(self) -> None:
        x0, y0, x1, y1, c0, c1, owner = [], [], [], [], [], [], []
        for index, line in enumerate(self.lines):
            for part in line.parts:
                x, y = self.projection.forward(part.lon, part.lat)
                x0.append(x[:-1]), y0.append(y[:-1]), x1.append(x[1:]), y1.append(y[1:])
                c0.append(part.chainage_m[:-1]), c1.append(part.chainage_m[1:])
                owner.append(np.full(len(x) - 1, index))
        self._x0, self._y0 = np.concatenate(x0), np.concatenate(y0)
        self._x1, self._y1 = np.concatenate(x1), np.concatenate(y1)
        self._c0, self._c1 = np.concatenate(c0), np.concatenate(c1)
        self._owner = np.concatenate(owner)
        # what every projection needs of an edge, once (the same elementwise operations as per fix)
        self._dx, self._dy = self._x1 - self._x0, self._y1 - self._y0
        length2 = self._dx * self._dx + self._dy * self._dy
        self._length2 = np.where(length2 > 0, length2, 1.0)
        self._dc = self._c1 - self._c0
        self._azimuth = np.degrees(np.arctan2(self._dx, self._dy)) % 360.0
        self._near: dict[tuple[int, int, int], np.ndarray] = {}
        grid: dict[tuple[int, int], list[int]] = defaultdict(list)
        for edge in range(len(self._x0)):
            ix0, ix1 = sorted((self._x0[edge], self._x1[edge]))
            iy0, iy1 = sorted((self._y0[edge], self._y1[edge]))
            for gx in range(int(ix0 // GRID_CELL_M), int(ix1 // GRID_CELL_M) + 1):
                for gy in range(int(iy0 // GRID_CELL_M), int(iy1 // GRID_CELL_M) + 1):
                    grid[(gx, gy)].append(edge)
        self._grid = {cell: np.array(edges) for cell, edges in grid.items()}

    # -- geometry ---------------------------------------------------------------------------

    def _edges_near(self, x: float, y: float, radius: float) -> np.ndarray:
        reach = int(math.ceil(radius / GRID_CELL_M))
        gx, gy = int(x // GRID_CELL_M), int(y // GRID_CELL_M)
        key = (gx, gy, reach)
        edges = self._near.get(key)
        if edges is None:
            edges = self._neighbourhood(gx, gy, reach)
            if len(self._near) >= MAX_CACHED_NEIGHBOURHOODS:
                self._near.clear()
            self._near[key] = edges  # a vehicle stays in a few cells for many fixes
        return edges

    def _neighbourhood(self, gx: int, gy: int, reach: int) -> np.ndarray:
        """Edges in the cells within ``reach`` cells of ``(gx, gy)``, sorted, each once (read-only)."""
        found = [
            self._grid[cell]
            for cell in ((gx + i, gy + j) for i in range(-reach, reach + 1) for j in range(-reach, reach + 1))
            if cell in self._grid
        ]
        edges = np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=int)
        edges.flags.writeable = False
        return edges

    def _project(self, x: float, y: float, edges: np.ndarray) -> tuple[np.ndarray, ...]:
        ax, ay = self._x0[edges], self._y0[edges]
        dx, dy = self._dx[edges], self._dy[edges]
        t = np.clip(((x - ax) * dx + (y - ay) * dy) / self._length2[edges], 0.0, 1.0)
        px, py = ax + t * dx, ay + t * dy
        distance = np.hypot(x - px, y - py)
        chainage = self._c0[edges] + t * self._dc[edges]
        return distance, chainage, px, py, self._azimuth[edges]

    def _candidates(self, x: float, y: float, radius: float) -> list[_Candidate]:
        edges = self._edges_near(x, y, radius)
        if len(edges) == 0:
            return []
        distance, chainage, px, py, azimuth = self._project(x, y, edges)
        order = np.argsort(distance)
        chosen: list[_Candidate] = []
        # Python numbers (the same values) for the loop: numpy scalars cost more per operation
        for line, c, cx, cy, d, a in zip(self._owner[edges[order]].tolist(), chainage[order].tolist(), px[order].tolist(),
                                         py[order].tolist(), distance[order].tolist(), azimuth[order].tolist()):
            if d > radius:
                break
            # One candidate per line, unless the line passes this point twice (a loop).
            if any(k.line == line and abs(k.chainage_m - c) < 2 * radius for k in chosen):
                continue
            chosen.append(_Candidate(line, c, cx, cy, d, a))
        return chosen

    def distance_to_line(self, x: float, y: float, line: int, radius: float) -> float:
        """Shortest distance (m) from a projected point to one line, ``inf`` beyond ``radius``."""
        edges = self._edges_near(x, y, radius)
        edges = edges[self._owner[edges] == line]
        if len(edges) == 0:
            return math.inf
        return float(self._project(x, y, edges)[0].min())

    def nearest_on_line(self, lon: float, lat: float, line_id: str, radius_m: float = 100.0) -> Match | None:
        """Where a point lies on one given line (no continuity): None beyond ``radius_m``."""
        x, y = (float(v) for v in self.projection.forward(lon, lat))
        hits = [c for c in self._candidates(x, y, radius_m) if self.lines[c.line].line_id == line_id]
        if not hits:
            return None
        best = min(hits, key=lambda c: c.distance_m)
        return Match(line_id, best.chainage_m, None, best.distance_m)

    # -- matching ---------------------------------------------------------------------------

    def match(self, fix: Fix, state: MatchState | None = None) -> tuple[Match | None, MatchState | None]:
        """Match one fix, given the vehicle's previous state; returns the match (None: off the map)
        and the state to pass with the vehicle's next fix."""
        if not (math.isfinite(fix.lon) and math.isfinite(fix.lat)):
            return None, None
        x, y = (float(v) for v in self.projection.forward(fix.lon, fix.lat))
        # A unit that reports a huge accuracy (e.g. 99999 for "no fix") must not widen the search
        # to the whole network: beyond MAX_ACCURACY_M the fix is matched as if that good.
        accuracy = min(max(fix.accuracy_m, 1.0), MAX_ACCURACY_M) if math.isfinite(fix.accuracy_m) else 10.0
        radius = self.max_offset_m + 3.0 * accuracy
        candidates = self._candidates(x, y, radius)
        if not candidates:
            return None, None
        if state is not None and not (0.0 <= fix.time_s - state.time_s <= MAX_GAP_S):
            state = None  # too old, or time ran backwards: start afresh
        sigma = math.hypot(accuracy, GEOMETRY_SIGMA_M)
        heading = fix.heading_deg if _usable_heading(fix) else None
        travelled = _travelled(fix, state, x, y)
        hypotheses = []
        for cand in candidates:
            cost = 0.5 * (cand.distance_m / sigma) ** 2
            direction: Direction | None = None
            if heading is not None:
                off = _angle_between(heading, cand.azimuth_deg)
                direction = "increasing" if off <= 90.0 else "decreasing"
                cost += min(0.5 * (min(off, 180.0 - off) / HEADING_SIGMA_DEG) ** 2, 8.0)
            if state is not None and state.hypotheses:
                # the cheapest way in (the first of equal costs, as min() would pick)
                best, best_prev = 0.0, None  # hypotheses is not empty: best_prev is set below
                for prev in state.hypotheses:
                    total = prev.cost + self._transition(prev, cand, travelled, radius)
                    if best_prev is None or total < best:
                        best, best_prev = total, prev
                cost += best
                if direction is None and best_prev is not None:
                    direction = _direction_from_motion(best_prev, cand)
            hypotheses.append(_Hypothesis(cand.line, cand.chainage_m, cand.x, cand.y, cost, direction))
        floor = min(h.cost for h in hypotheses)
        hypotheses = sorted(
            (_Hypothesis(h.line, h.chainage_m, h.x, h.y, h.cost - floor, h.direction) for h in hypotheses),
            key=lambda h: h.cost,
        )[:MAX_HYPOTHESES]
        best = hypotheses[0]
        winner = next(c for c in candidates if c.line == best.line and c.chainage_m == best.chainage_m)
        result = Match(self.lines[best.line].line_id, best.chainage_m, best.direction, winner.distance_m)
        return result, MatchState(fix.time_s, x, y, fix.odometer_m, tuple(hypotheses))

    def _transition(self, prev: _Hypothesis, cand: _Candidate, travelled: float, radius: float) -> float:
        """Cost of moving from a previous hypothesis to a candidate, ``travelled`` metres later."""
        tolerance = 5.0 + 0.2 * travelled
        if prev.line == cand.line:
            along = abs(cand.chainage_m - prev.chainage_m)
            return 0.5 * ((along - travelled) / tolerance) ** 2
        moved = math.hypot(cand.x - prev.x, cand.y - prev.y)
        separation = self.distance_to_line(prev.x, prev.y, cand.line, radius)
        if not math.isfinite(separation):
            separation = radius
        switch = min(SWITCH_COST + 0.5 * (separation / SWITCH_SEPARATION_M) ** 2, MAX_SWITCH_COST)
        return switch + 0.5 * ((moved - travelled) / tolerance) ** 2


def _usable_heading(fix: Fix) -> bool:
    if fix.heading_deg is None or not math.isfinite(fix.heading_deg):
        return False
    return fix.speed_mps is None or fix.speed_mps >= MIN_SPEED_FOR_HEADING_MPS


def _travelled(fix: Fix, state: MatchState | None, x: float, y: float) -> float:
    """Distance run since the previous fix: odometer, else speed × time, else the straight line."""
    if state is None:
        return 0.0
    if fix.odometer_m is not None and state.odometer_m is not None and fix.odometer_m >= state.odometer_m:
        return fix.odometer_m - state.odometer_m
    if fix.speed_mps is not None and math.isfinite(fix.speed_mps):
        return max(fix.speed_mps, 0.0) * (fix.time_s - state.time_s)
    return math.hypot(x - state.x, y - state.y)


def _angle_between(a_deg: float, b_deg: float) -> float:
    """Smallest angle between two bearings, 0…180 degrees."""
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)


def _direction_from_motion(prev: _Hypothesis, cand: _Candidate) -> Direction | None:
    if prev.line != cand.line:
        return None
    step = cand.chainage_m - prev.chainage_m
    if abs(step) < 1.0:
        return prev.direction
    return "increasing" if step > 0 else "decreasing"
