"""Reading operators' network files (interfaces.md §1): line geometries or Network Rail mileposts."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.network.chainage import METRES_PER_MILE
from backend.network.geodesy import cumulative_length_m, edge_lengths_m
from backend.network.model import LINE_ID_PATTERN, LinePart, TrackLine

# Mileposts further apart than this are not joined by a straight chord: the line is split there,
# since a chord across several missing posts would lie far off the real track.
MAX_POST_GAP_MILES = 5.0
# A post is mis-located when reaching it from the previous one takes more than this many times
# the chainage between them (chords are 1-6 % *shorter* than the track, never much longer).
MAX_CHORD_STRETCH = 1.6
MAX_FILE_BYTES = 200 * 1024 * 1024


class NetworkFileError(ValueError):
    """A network file that cannot be imported; the message is one line for the operator."""


@dataclass(frozen=True)
class ParsedNetwork:
    """The lines read from one file, and what was passed over (one line of text each)."""

    shape: str  # "lines" or "mileposts"
    lines: tuple[TrackLine, ...]
    skipped: tuple[str, ...] = field(default_factory=tuple)


def read_network_file(path: str | Path) -> ParsedNetwork:
    """Read and validate a GeoJSON network file of either shape.

    Raises
    ------
    NetworkFileError
        missing or unreadable file, invalid JSON/GeoJSON, or a shape this importer does not know.
    """
    path = Path(path)
    if not path.is_file():
        raise NetworkFileError(f"{path}: no such file")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise NetworkFileError(f"{path}: larger than {MAX_FILE_BYTES // 2**20} MiB")
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise NetworkFileError(f"{path}: not a UTF-8 text file") from None
    except json.JSONDecodeError as exc:
        raise NetworkFileError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:  # the parser recurses per level: a hostile file can nest deeper than the stack
        raise NetworkFileError(f"{path}: JSON nested too deeply") from None
    try:
        return parse_network(document)
    except NetworkFileError as exc:
        raise NetworkFileError(f"{path}: {exc}") from None


def parse_network(document: Any) -> ParsedNetwork:
    """Parse a GeoJSON FeatureCollection of line geometries or of mileposts (interfaces.md §1)."""
    if not isinstance(document, dict) or document.get("type") != "FeatureCollection":
        raise NetworkFileError("not a GeoJSON FeatureCollection")
    features = document.get("features")
    if not isinstance(features, list) or not features:
        raise NetworkFileError("the FeatureCollection has no features")
    kinds = {_geometry_type(feature, index) for index, feature in enumerate(features)}
    if kinds <= {"LineString", "MultiLineString"}:
        return _parse_lines(features)
    if kinds == {"Point"}:
        return _parse_mileposts(features)
    raise NetworkFileError(
        "unknown network shape: expected only LineString/MultiLineString features (lines) "
        f"or only Point features (mileposts), found {', '.join(sorted(kinds))}"
    )


def _geometry_type(feature: Any, index: int) -> str:
    if not isinstance(feature, dict) or feature.get("type") != "Feature":
        raise NetworkFileError(f"feature {index} is not a GeoJSON Feature")
    geometry = feature.get("geometry")
    if not isinstance(geometry, dict) or not isinstance(geometry.get("type"), str):
        raise NetworkFileError(f"feature {index} has no geometry")
    return str(geometry["type"])


# --- Lines -------------------------------------------------------------------------------------


def _parse_lines(features: list[dict[str, Any]]) -> ParsedNetwork:
    parts_by_line: dict[str, list[LinePart]] = defaultdict(list)
    names: dict[str, str] = {}
    for index, feature in enumerate(features):
        props = feature.get("properties") or {}
        if not isinstance(props, dict):
            raise NetworkFileError(f"feature {index}: properties must be an object")
        line_id = _line_id(props.get("line_id"), index)
        names.setdefault(line_id, _name(props.get("name"), line_id, index))
        geometry = feature["geometry"]
        runs = geometry.get("coordinates")
        if geometry["type"] == "LineString":
            runs = [runs]
        if not isinstance(runs, list) or not runs:
            raise NetworkFileError(f"feature {index} ({line_id}): empty coordinates")
        vertex_chainage = props.get("vertex_chainage_m")
        if vertex_chainage is not None and geometry["type"] == "LineString":
            vertex_chainage = [vertex_chainage]
        start = _number(props.get("start_chainage_m", 0.0), f"feature {index} ({line_id}) start_chainage_m")
        for run_index, run in enumerate(runs):
            lon, lat = _positions(run, f"feature {index} ({line_id})")
            if vertex_chainage is not None:
                chainage = _vertex_chainage(vertex_chainage, run_index, len(run), f"feature {index} ({line_id})")
                lon, lat, chainage = _drop_repeats(lon, lat, chainage)
            else:
                lon, lat, _ = _drop_repeats(lon, lat, None)
                chainage = start + cumulative_length_m(lon, lat)
                start = float(chainage[-1])  # the next run of a MultiLineString continues from here
            if len(lon) < 2:
                raise NetworkFileError(f"feature {index} ({line_id}): a line needs two distinct positions")
            if chainage[0] < 0:
                raise NetworkFileError(f"feature {index} ({line_id}): chainage must not be negative")
            parts_by_line[line_id].append(LinePart(lon, lat, chainage))
    lines = tuple(_assemble(line_id, names[line_id], parts) for line_id, parts in sorted(parts_by_line.items()))
    return ParsedNetwork("lines", lines)


def _assemble(line_id: str, name: str, parts: list[LinePart]) -> TrackLine:
    ordered = sorted(parts, key=lambda part: part.from_m)
    for before, after in zip(ordered, ordered[1:]):
        if after.from_m < before.to_m - 1e-6:
            raise NetworkFileError(
                f"{line_id}: parts overlap in chainage ({before.from_m:.0f}-{before.to_m:.0f} m "
                f"and {after.from_m:.0f}-{after.to_m:.0f} m)"
            )
    return TrackLine(line_id, name, tuple(ordered))


def _line_id(value: Any, index: int) -> str:
    if not isinstance(value, str) or not LINE_ID_PATTERN.match(value):
        raise NetworkFileError(
            f"feature {index}: property line_id must be 1-32 characters of A-Z a-z 0-9 _ . - (got {value!r})"
        )
    return value


def _name(value: Any, default: str, index: int) -> str:
    if value is None:
        return default
    if not isinstance(value, str) or len(value) > 200:
        raise NetworkFileError(f"feature {index}: property name must be text of at most 200 characters")
    return value


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise NetworkFileError(f"{what} must be a finite number (got {value!r})")
    return float(value)


def _positions(run: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(run, list) or len(run) < 2:
        raise NetworkFileError(f"{what}: a LineString needs at least two positions")
    lon = np.empty(len(run))
    lat = np.empty(len(run))
    for i, position in enumerate(run):
        if not isinstance(position, list) or len(position) < 2:
            raise NetworkFileError(f"{what}: position {i} is not [lon, lat]")
        lon[i] = _number(position[0], f"{what}: longitude {i}")
        lat[i] = _number(position[1], f"{what}: latitude {i}")
    if np.any(np.abs(lon) > 180) or np.any(np.abs(lat) > 90):
        raise NetworkFileError(f"{what}: coordinates must be WGS84 lon/lat degrees (RFC 7946)")
    return lon, lat


def _vertex_chainage(values: Any, run_index: int, count: int, what: str) -> np.ndarray:
    if not isinstance(values, list) or len(values) <= run_index or not isinstance(values[run_index], list):
        raise NetworkFileError(f"{what}: vertex_chainage_m must be shaped like the coordinates")
    run = values[run_index]
    if len(run) != count:
        raise NetworkFileError(f"{what}: vertex_chainage_m has {len(run)} values for {count} positions")
    chainage = np.array([_number(v, f"{what}: vertex_chainage_m") for v in run])
    if np.any(np.diff(chainage) < 0):
        raise NetworkFileError(f"{what}: vertex_chainage_m must not decrease")
    return chainage


def _drop_repeats(
    lon: np.ndarray, lat: np.ndarray, chainage: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Drop consecutive repeated positions, which carry no direction and break projection."""
    keep = np.ones(len(lon), dtype=bool)
    keep[1:] = (np.diff(lon) != 0) | (np.diff(lat) != 0)
    return lon[keep], lat[keep], None if chainage is None else chainage[keep]


# --- Mileposts ---------------------------------------------------------------------------------


def _parse_mileposts(features: list[dict[str, Any]]) -> ParsedNetwork:
    posts: dict[str, dict[float, tuple[float, float]]] = defaultdict(dict)
    for index, feature in enumerate(features):
        props = feature.get("properties") or {}
        if not isinstance(props, dict):
            raise NetworkFileError(f"feature {index}: properties must be an object")
        elr = props.get("ELR")
        if not isinstance(elr, str) or not LINE_ID_PATTERN.match(elr):
            raise NetworkFileError(f"milepost feature {index}: property ELR is missing or malformed ({elr!r})")
        what = f"milepost feature {index} ({elr})"
        miles = _number(props.get("WAYMARK_VA"), f"{what} WAYMARK_VA")
        if miles < 0:
            raise NetworkFileError(f"{what}: WAYMARK_VA must not be negative")
        position = _point(feature["geometry"].get("coordinates"), what)
        posts[elr].setdefault(miles, position)  # the first copy of a repeated post wins
    lines: list[TrackLine] = []
    skipped: list[str] = []
    for elr in sorted(posts):
        parts, notes = _join_posts(elr, posts[elr])
        skipped.extend(notes)
        if parts:
            lines.append(TrackLine(elr, elr, tuple(parts)))
        else:
            skipped.append(f"{elr}: fewer than two usable mileposts, not imported")
    if not lines:
        raise NetworkFileError("no ELR has two or more usable mileposts")
    return ParsedNetwork("mileposts", tuple(lines), tuple(skipped))


def _point(position: Any, what: str) -> tuple[float, float]:
    if not isinstance(position, list) or len(position) < 2:
        raise NetworkFileError(f"{what}: a Point needs [lon, lat]")
    lon = _number(position[0], f"{what}: longitude")
    lat = _number(position[1], f"{what}: latitude")
    if abs(lon) > 180 or abs(lat) > 90:
        raise NetworkFileError(f"{what}: coordinates must be WGS84 lon/lat degrees (RFC 7946)")
    return lon, lat


def _join_posts(elr: str, posts: dict[float, tuple[float, float]]) -> tuple[list[LinePart], list[str]]:
    """Join one ELR's posts in order of value into parts, chainage = miles × 1609.344 m at each.

    A post much farther from both neighbours than its chainage allows is dropped as mis-located;
    a run of missing posts longer than ``MAX_POST_GAP_MILES`` splits the line.
    """
    values = sorted(posts)
    notes: list[str] = []
    kept = [v for i, v in enumerate(values) if not _mislocated(posts, values, i)]
    for value in sorted(set(values) - set(kept)):
        notes.append(f"{elr}: post {value:g} is too far from its neighbours, dropped as mis-located")
    runs: list[list[float]] = []
    for value in kept:
        if runs and value - runs[-1][-1] <= MAX_POST_GAP_MILES:
            runs[-1].append(value)
            continue
        if runs:
            notes.append(f"{elr}: no posts between {runs[-1][-1]:g} and {value:g} miles, line split there")
        runs.append([value])
    parts = []
    for run in runs:
        if len(run) < 2:
            continue
        lon = np.array([posts[v][0] for v in run])
        lat = np.array([posts[v][1] for v in run])
        parts.append(LinePart(lon, lat, np.array(run) * METRES_PER_MILE))
    return parts, notes


def _stretched(posts: dict[float, tuple[float, float]], a: float, b: float) -> bool:
    """Whether the chord from post a to post b is implausibly long for their chainage difference."""
    (lon0, lat0), (lon1, lat1) = posts[a], posts[b]
    chord = float(edge_lengths_m(np.array([lon0, lon1]), np.array([lat0, lat1]))[0])
    return chord > MAX_CHORD_STRETCH * abs(b - a) * METRES_PER_MILE + 200.0


def _mislocated(posts: dict[float, tuple[float, float]], values: list[float], i: int) -> bool:
    neighbours = [values[j] for j in (i - 1, i + 1) if 0 <= j < len(values)]
    if not neighbours or not all(_stretched(posts, values[i], n) for n in neighbours):
        return False
    # Both chords from this post are too long: it is the odd one out only if its neighbours
    # agree with each other (otherwise a whole stretch is odd and this post is not to blame).
    return len(neighbours) == 1 or not _stretched(posts, neighbours[0], neighbours[1])
