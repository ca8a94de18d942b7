"""Labels for drawing the network without a tile server: line names, named places, mileposts."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from sqlalchemy.orm import Session

from backend.network.chainage import METRES_PER_MILE
from backend.network.model import TrackLine
from backend.storage import network_store

# Demo line names read "NAJ2 (Denham – Haddenham & Thame)": the places at the two ends.
_ENDS = re.compile(r"\((?P<first>[^()–-]+?)\s+[–-]\s+(?P<last>[^()]+?)\)\s*$")


@dataclass(frozen=True, slots=True)
class LineLabel:
    line_id: str
    name: str
    lon: float
    lat: float


@dataclass(frozen=True, slots=True)
class PlaceLabel:
    name: str
    line_id: str
    lon: float
    lat: float


@dataclass(frozen=True, slots=True)
class Milepost:
    line_id: str
    miles: int
    chainage_m: float
    lon: float
    lat: float


@dataclass(frozen=True, slots=True)
class NetworkLabels:
    lines: list[LineLabel]
    places: list[PlaceLabel]
    mileposts: list[Milepost]


def network_labels(session: Session, milepost_every_miles: int = 1) -> NetworkLabels:
    """Line labels at mid-line, the named end places of each line, and a post every
    ``milepost_every_miles`` whole miles of chainage (placed on the line geometry)."""
    lines, places, posts = [], [], []
    seen_places: set[str] = set()
    for line in network_store.load_lines(session):
        lines.append(LineLabel(line.line_id, line.name, *_point(line, (line.from_m + line.to_m) / 2)))
        ends = _ENDS.search(line.name)
        if ends:
            for name, chainage in ((ends["first"], line.from_m), (ends["last"], line.to_m)):
                name = name.strip()
                if name not in seen_places:
                    seen_places.add(name)
                    places.append(PlaceLabel(name, line.line_id, *_point(line, chainage)))
        for part in line.parts:
            first = math.ceil(part.from_m / METRES_PER_MILE / milepost_every_miles) * milepost_every_miles
            for miles in range(first, int(part.to_m / METRES_PER_MILE) + 1, milepost_every_miles):
                chainage = miles * METRES_PER_MILE
                posts.append(Milepost(line.line_id, miles, round(chainage, 1), *_rounded(part.point_at(chainage))))
    return NetworkLabels(lines, places, posts)


def _point(line: TrackLine, chainage_m: float) -> tuple[float, float]:
    """The point at a chainage, on the part that holds it (or the nearest part's end)."""
    best = min(line.parts, key=lambda p: 0.0 if p.from_m <= chainage_m <= p.to_m else min(abs(p.from_m - chainage_m), abs(p.to_m - chainage_m)))
    return _rounded(best.point_at(min(max(chainage_m, best.from_m), best.to_m)))


def _rounded(point: tuple[float, float]) -> tuple[float, float]:
    return round(point[0], 6), round(point[1], 6)
