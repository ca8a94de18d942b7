"""Queries behind the daily and seasonal maps, segment histories and the observations export."""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import Text, and_, case, cast, func, or_, select
from sqlalchemy.orm import Session

from backend.storage import bulk_rows, histogram, rollup_cumulative
from backend.storage.models import Estimate, NetworkVersion, Pass, Segment, SegmentDayRollup, Vehicle

BASELINE_YEARS = 5
BASELINE_HALF_WIDTH_DAYS = 10  # "this time of year": ±10 days around the date, in earlier years
EXPECTED_LOW_FRACTION = 0.25  # low on at least this share of those days: low is expected here


class SegmentView(NamedTuple):
    """The columns of a segment the maps carry, read as plain columns: building 20 000 ORM
    objects cost more than the query itself (docs/scale_out.md, national scale).

    The geometry stays the stored GeoJSON text: parsing 20 000 of them only for the API to
    serialise them again was a third of the national daily map's time. Map rows are named
    tuples: a frozen dataclass's ``__init__`` (``object.__setattr__`` per field) cost another
    100 ms for 20 000 rows.
    """

    segment_id: str
    line_id: str
    from_m: float
    to_m: float
    geometry_json: str

    @property
    def geometry(self) -> dict[str, Any]:
        return json.loads(self.geometry_json)


_SEGMENT_COLUMNS = (Segment.segment_id, Segment.line_id, Segment.from_m, Segment.to_m, cast(Segment.geometry, Text))
_IN_LIST_LIMIT = 1000  # more ids than this: read every segment rather than bind a huge IN list

SegmentTuple = tuple[str, str, float, float, str]  # segment_id, line_id, from_m, to_m, geometry_json


class Network(NamedTuple):
    """Every segment (retired ones too), as read at one ``network_version`` token."""

    token: int
    segments: list[SegmentTuple]  # in the database's order of ix_segments_line_from
    python_order: list[SegmentTuple]  # the same, stably sorted by (line_id, from_m) in Python


# By token: the segments of the last few networks seen (several databases in one process: tests).
# The same tuples every request, so the routes' per-segment caches hit by identity.
_NETWORKS: dict[int, Network] = {}
_NETWORKS_LIMIT = 4
_TOKEN = select(NetworkVersion.token).where(NetworkVersion.id == 1).scalar_subquery()


def network(session: Session) -> Network | None:
    """Every segment, read once per process and ``network_version`` token (migration 0007: the
    token changes with every write to ``segments``); None on a database without the token row
    (callers read the segments themselves).

    Reading 20 000 segments with their geometry, only to find the routes' cached parts by them,
    was a third of the national daily map's fetch (docs/scale_out.md, national scale); checking
    the token is one row. On a miss the token and the segments come from one statement (one
    snapshot): segments written meanwhile cannot be kept under the older token.
    """
    token = bulk_rows.fetch_all(session, select(_TOKEN))[0][0]
    if token is None:
        return None
    cached = _NETWORKS.get(token)
    if cached is not None:
        return cached
    rows = bulk_rows.fetch_all(session, select(_TOKEN, *_SEGMENT_COLUMNS).order_by(Segment.line_id, Segment.from_m))
    if not rows:
        return Network(token, [], [])
    token = rows[0][0]
    segments: list[SegmentTuple] = [row[1:] for row in rows]
    entry = Network(token, segments, sorted(segments, key=lambda row: (row[1], row[2])))
    if len(_NETWORKS) >= _NETWORKS_LIMIT:
        _NETWORKS.clear()
    _NETWORKS[token] = entry
    return entry


class DailyRow(NamedTuple):
    segment: Segment | SegmentView
    mu_min: float
    mu_p10: float
    mu_median: float
    n_obs: int
    n_passes: int
    n_vehicles: int
    low_hours: list[int]
    baseline_days: int
    baseline_low_days: int


class DayParts(NamedTuple):
    """One day's map before it is put together: what :func:`daily` joins into rows, for callers
    that write 20 000 rows out without building them (the GeoJSON route)."""

    segments: list[SegmentTuple]  # map order
    stats: dict[str, tuple[str, float, float, float, int, int, int, int]]  # segment_id, mu_min, mu_p10, mu_median, n_obs, n_passes, n_vehicles, low_hours
    baseline: dict[str, tuple[int, int]]  # baseline_counts()


def daily(session: Session, day: dt.date, direction: str, threshold: float) -> list[DailyRow]:
    """Rollups of one local day, with each segment's baseline for this time of year, in line and
    chainage order."""
    parts = daily_parts(session, day, direction, threshold)
    out = []
    for segment in parts.segments:
        row = parts.stats.get(segment[0])
        if row is not None:
            days, low = parts.baseline.get(segment[0], (0, 0))
            out.append(DailyRow(SegmentView(*segment), row[1], row[2], row[3], row[4], row[5], row[6], list(hours_of(row[7])), days, low))
    return out


def daily_parts(session: Session, day: dt.date, direction: str, threshold: float) -> DayParts:
    """The segments in map order (those observed on ``day``, or every one: skip those without
    ``stats``), the day's statistics per segment and the baselines.

    Plain columns (no ORM objects, no histogram): 20 000 rows nationally. The day's rows and the
    segments are read apart and joined by the caller: joined in SQL, the 20 000 rows had to be
    sorted with their geometry (a sort spilled to disk); apart, the segments come in the order of
    ``ix_segments_line_from``. Plain tuples fetched at once (``bulk_rows``): the ORM result
    machinery doubled the fetch time, iterating a result fetches row by row, and PostgreSQL's
    text format took as long again to parse.
    """
    r = SegmentDayRollup
    stats = {row[0]: row for row in bulk_rows.fetch_all(session, (
        select(r.segment_id, r.mu_min, r.mu_p10, r.mu_median, r.n_obs, r.n_passes, r.n_vehicles, r.low_hours)
        .where(r.local_day == day, r.direction == direction)
    ))}
    if not stats:
        return DayParts([], {}, {})
    known = network(session)
    if known is not None:
        segments = known.segments
    else:
        query = select(*_SEGMENT_COLUMNS).order_by(Segment.line_id, Segment.from_m)
        if len(stats) <= _IN_LIST_LIMIT:
            query = query.where(Segment.segment_id.in_(list(stats)))
        segments = bulk_rows.fetch_all(session, query)  # type: ignore[assignment]
    return DayParts(segments, stats, baseline_counts(session, day, direction, threshold))


@lru_cache(maxsize=4096)
def hours_of(low_hours: int) -> tuple[int, ...]:
    """The local hours whose bit is set in a day row's ``low_hours`` (few distinct masks a day)."""
    return tuple(h for h in range(24) if low_hours >> h & 1)


def baseline_windows(day: dt.date) -> list[tuple[dt.date, dt.date]]:
    """The first and last day of "this time of year" in each earlier year, most recent first.

    ±``BASELINE_HALF_WIDTH_DAYS`` around the same date ``BASELINE_YEARS`` years back at most
    (28 February for 29 February); only years the calendar has: a date in years 1…5 has fewer
    windows (year 0 raised, and a fuzzed date like 0005-03-07 was a 500), and a window is cut at
    ``dt.date.min``. Shared by :func:`baselines` and ``map_layers.baseline_counts``.
    """
    span = dt.timedelta(days=BASELINE_HALF_WIDTH_DAYS)
    windows = []
    for years_back in range(1, BASELINE_YEARS + 1):
        year = day.year - years_back
        if year < dt.MINYEAR:
            break
        try:
            centre = day.replace(year=year)
        except ValueError:  # 29 February
            centre = day.replace(year=year, day=28)
        start = centre - span if centre - dt.date.min > span else dt.date.min
        windows.append((start, centre + span))  # year ≤ 9998: 10 days later is still in the calendar
    return windows


def baselines(session: Session, segment_ids: list[str], day: dt.date, direction: str, threshold: float) -> dict[str, tuple[int, int]]:
    """(days observed, days low) per segment of ``segment_ids`` around this date in the previous years."""
    if not segment_ids:
        return {}
    wanted = set(segment_ids)
    return {k: v for k, v in baseline_counts(session, day, direction, threshold).items() if k in wanted}


def baseline_counts(session: Session, day: dt.date, direction: str, threshold: float) -> dict[str, tuple[int, int]]:
    """(days observed, days low) of every segment around this date in the previous years,
    counted in SQL: the (direction, local_day) index gives each window as one range, and the
    counts come back instead of every day row (5 years × 21 days × 20 000 segments nationally)."""
    d = SegmentDayRollup
    windows = [d.local_day.between(start, end) for start, end in baseline_windows(day)]
    if not windows:
        return {}
    query = (
        select(d.segment_id, func.count(), func.sum(case((d.mu_p10 < threshold, 1), else_=0)))
        .where(d.direction == direction, or_(*windows))
        .group_by(d.segment_id)
    )
    return {segment_id: (int(days), int(low or 0)) for segment_id, days, low in bulk_rows.fetch_all(session, query)}


class SeasonalRow(NamedTuple):
    segment: SegmentView
    days_observed: int
    days_low: int
    mu_p10: float


class SeasonParts(NamedTuple):
    """A seasonal map before it is put together (for the GeoJSON route, as :class:`DayParts`):
    the observed segments in map order, and where each one's figures are in the three lists."""

    segments: list[tuple[str, str, float, float, str]]  # segment_id, line_id, from_m, to_m, geometry_json
    index: dict[str, int]
    days_observed: list[int]
    days_low: list[int]
    mu_p10: list[float]


def seasonal(session: Session, first: dt.date, last: dt.date, direction: str, threshold: float) -> list[SeasonalRow]:
    """Days observed, days low and the p10 μ of the whole range, per segment observed in it.

    From the running sums (``rollup_cumulative``): two rows per segment, whatever the range. When
    those were counted with another low threshold, the days low are counted from the day rows.
    """
    return _rows(seasonal_parts(session, first, last, direction, threshold))


def seasonal_parts(session: Session, first: dt.date, last: dt.date, direction: str, threshold: float) -> SeasonParts:
    """:func:`seasonal`'s figures, not yet made into rows."""
    ids, days_observed, days_low, hists, thresholds = rollup_cumulative.range_sums(session, first, last, direction)
    if not ids:
        return SeasonParts([], {}, [], [], [])
    if thresholds != {threshold}:
        days_low = _days_low_from_days(session, ids, first, last, direction, threshold)
    p10 = rollup_cumulative.quantile_rows(hists, 0.1)
    return _season_parts(session, ids, days_observed, days_low, p10)


def seasonal_from_days(session: Session, first: dt.date, last: dt.date, direction: str, threshold: float) -> list[SeasonalRow]:
    """:func:`seasonal` by summing every day row of the range (the reference the running sums are
    checked against; reads 90 histograms per segment for a 90-day range)."""
    rows = session.execute(
        select(SegmentDayRollup.segment_id, SegmentDayRollup.mu_p10, SegmentDayRollup.mu_hist)
        .where(SegmentDayRollup.local_day.between(first, last), SegmentDayRollup.direction == direction)
    ).all()
    if not rows:
        return []
    ids, inverse = np.unique([r[0] for r in rows], return_inverse=True)
    counts = _decode_all([r[2] for r in rows])
    hists = np.zeros((ids.size, histogram.N_BINS), dtype=np.int64)
    np.add.at(hists, inverse, counts)
    days_observed = np.bincount(inverse, minlength=ids.size)
    days_low = np.bincount(inverse, weights=np.array([r[1] for r in rows], dtype=np.float64) < threshold, minlength=ids.size)
    p10 = np.array([histogram.quantile(h, 0.1) for h in hists])
    return _rows(_season_parts(session, ids.tolist(), days_observed, days_low.astype(np.int64), p10))


def _days_low_from_days(session: Session, ids: list[str], first: dt.date, last: dt.date, direction: str,
                        threshold: float) -> np.ndarray:
    d = SegmentDayRollup
    counted = dict(session.execute(
        select(d.segment_id, func.count()).where(d.local_day.between(first, last), d.direction == direction, d.mu_p10 < threshold)
        .group_by(d.segment_id)
    ).all())
    return np.array([counted.get(i, 0) for i in ids], dtype=np.int64)


def _season_parts(session: Session, ids: list[str], days_observed: np.ndarray, days_low: np.ndarray,
                  p10: np.ndarray) -> SeasonParts:
    """The segments in Python's order of (line_id, from_m): read in the database's order of
    ``ix_segments_line_from``, the sort is a single pass whatever the collation (ties, i.e. two
    segments starting at the same chainage of a line, stay in the database's order). No object
    per row but the driver's: each one is work for the garbage collector too."""
    index = {segment_id: i for i, segment_id in enumerate(ids)}
    known = network(session)
    if known is not None:  # already sorted: a stable sort of a filtered list is the filtered sorted list
        segments = [row for row in known.python_order if row[0] in index]
    else:
        query = select(*_SEGMENT_COLUMNS).order_by(Segment.line_id, Segment.from_m)
        if len(ids) <= _IN_LIST_LIMIT:
            query = query.where(Segment.segment_id.in_(ids))
        segments = [row for row in bulk_rows.fetch_all(session, query) if row[0] in index]
        segments.sort(key=lambda row: (row[1], row[2]))
    return SeasonParts(segments, index, days_observed.tolist(), days_low.tolist(), p10.tolist())  # type: ignore[arg-type]


def _rows(parts: SeasonParts) -> list[SeasonalRow]:
    out = []
    for segment in parts.segments:
        i = parts.index[segment[0]]
        out.append(SeasonalRow(SegmentView._make(segment), int(parts.days_observed[i]), int(parts.days_low[i]), float(parts.mu_p10[i])))
    return out


def _decode_all(blobs: list[bytes]) -> np.ndarray:
    """Many histograms at once, (n, N_BINS); the same checks as :func:`histogram.decode`."""
    size = histogram.N_BINS * 4
    for blob in blobs:
        if len(blob) != size:
            histogram.decode(blob)  # raises its ValueError
    return np.frombuffer(b"".join(blobs), dtype="<u4").reshape(len(blobs), histogram.N_BINS)


@dataclass(frozen=True, slots=True)
class HistoryRow:
    p: Pass
    fleet: str
    vehicle_id: str


def segment(session: Session, segment_id: str) -> Segment | None:
    return session.get(Segment, segment_id)


def history(session: Session, segment_id: str, start: dt.datetime, end: dt.datetime, direction: str | None, limit: int) -> list[HistoryRow]:
    query = (
        select(Pass, Vehicle.fleet, Vehicle.vehicle_id)
        .join(Vehicle, Vehicle.id == Pass.vehicle_pk)
        .where(Pass.segment_id == segment_id, Pass.entered_at >= start, Pass.entered_at < end)
        .order_by(Pass.entered_at)
        .limit(limit)
    )
    if direction is not None:
        query = query.where(Pass.direction == direction)
    return [HistoryRow(p, fleet, vid) for p, fleet, vid in session.execute(query)]


@dataclass(frozen=True, slots=True)
class ObservationRow:
    e: Estimate
    fleet: str
    vehicle_id: str
    segment_geometry: dict | None
    segment_from_m: float | None
    segment_to_m: float | None


def observations(
    session: Session, *, line_id: str | None, from_m: float | None, to_m: float | None, start: dt.datetime,
    end: dt.datetime, direction: str | None, after_id: int, limit: int,
) -> list[ObservationRow]:
    """Raw estimates in id order (keyset pagination: ``after_id`` is the last id of the previous page)."""
    query = (
        select(Estimate, Vehicle.fleet, Vehicle.vehicle_id, Segment.geometry, Segment.from_m, Segment.to_m)
        .join(Vehicle, Vehicle.id == Estimate.vehicle_pk)
        .outerjoin(Segment, Segment.segment_id == Estimate.segment_id)
        .where(Estimate.time >= start, Estimate.time < end, Estimate.id > after_id)
        .order_by(Estimate.id)
        .limit(limit)
    )
    conditions = []
    if line_id is not None:
        conditions.append(Estimate.line_id == line_id)
    if from_m is not None:
        conditions.append(Estimate.chainage_m >= from_m)
    if to_m is not None:
        conditions.append(Estimate.chainage_m <= to_m)
    if direction is not None:
        conditions.append(Estimate.direction == direction)
    if conditions:
        query = query.where(and_(*conditions))
    return [ObservationRow(e, fleet, vid, geom, f, t) for e, fleet, vid, geom, f, t in session.execute(query)]


def point_on(geometry: dict | None, fraction: float) -> list[float] | None:
    """The point a fraction of the way along a LineString (by planar length in degrees, which
    is proportional to ground distance over the few hundred metres of a segment)."""
    if not geometry:
        return None
    coords = np.asarray(geometry["coordinates"], dtype=np.float64)
    if len(coords) == 1:
        return coords[0].tolist()
    steps = np.hypot(*(np.diff(coords, axis=0) * [np.cos(np.radians(coords[0, 1])), 1.0]).T)
    cumulative = np.concatenate(([0.0], np.cumsum(steps)))
    target = min(max(fraction, 0.0), 1.0) * cumulative[-1]
    return [round(float(np.interp(target, cumulative, coords[:, i])), 7) for i in (0, 1)]
