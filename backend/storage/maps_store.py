"""Queries behind the daily and seasonal maps, segment histories and the observations export."""

from __future__ import annotations

import datetime as dt
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from sqlalchemy import and_, func, select
from sqlalchemy.orm import Session

from backend.storage import histogram, rollup_cumulative
from backend.storage.models import Estimate, Pass, Segment, SegmentDayRollup, Vehicle

BASELINE_YEARS = 5
BASELINE_HALF_WIDTH_DAYS = 10  # "this time of year": ±10 days around the date, in earlier years
EXPECTED_LOW_FRACTION = 0.25  # low on at least this share of those days: low is expected here


@dataclass(frozen=True, slots=True)
class SegmentView:
    """The columns of a segment the maps carry, read as plain columns: building 20 000 ORM
    objects cost more than the query itself (docs/scale_out.md, national scale)."""

    segment_id: str
    line_id: str
    from_m: float
    to_m: float
    geometry: dict


_SEGMENT_COLUMNS = (Segment.segment_id, Segment.line_id, Segment.from_m, Segment.to_m, Segment.geometry)
_IN_LIST_LIMIT = 1000  # more ids than this: read every segment rather than bind a huge IN list


@dataclass(frozen=True, slots=True)
class DailyRow:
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


def daily(session: Session, day: dt.date, direction: str, threshold: float) -> list[DailyRow]:
    """Rollups of one local day, with each segment's baseline for this time of year."""
    r = SegmentDayRollup
    # Plain columns (no ORM objects, no histogram): 20 000 rows nationally.
    rows = session.execute(
        select(*_SEGMENT_COLUMNS, r.mu_min, r.mu_p10, r.mu_median, r.n_obs, r.n_passes, r.n_vehicles, r.low_hours)
        .select_from(r).join(Segment, Segment.segment_id == r.segment_id)
        .where(r.local_day == day, r.direction == direction)
        .order_by(Segment.line_id, Segment.from_m)
    ).all()
    baseline = baselines(session, [row[0] for row in rows], day, direction, threshold)
    out = []
    for row in rows:
        segment = SegmentView(*row[:5])
        mu_min, mu_p10, mu_median, n_obs, n_passes, n_vehicles, low_hours = row[5:]
        days, low = baseline.get(segment.segment_id, (0, 0))
        out.append(DailyRow(segment, mu_min, mu_p10, mu_median, n_obs, n_passes, n_vehicles,
                            [h for h in range(24) if low_hours >> h & 1], days, low))
    return out


def baselines(session: Session, segment_ids: list[str], day: dt.date, direction: str, threshold: float) -> dict[str, tuple[int, int]]:
    """(days observed, days low) per segment around this date in the previous years."""
    if not segment_ids:
        return {}
    wanted = set(segment_ids)
    span = dt.timedelta(days=BASELINE_HALF_WIDTH_DAYS)
    out: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for years_back in range(1, BASELINE_YEARS + 1):
        try:
            centre = day.replace(year=day.year - years_back)
        except ValueError:  # 29 February
            centre = day.replace(year=day.year - years_back, day=28)
        # One range query per year on the local_day index: an IN list of every segment on the map
        # would probe the primary key once per segment and read each one's whole history.
        rows = session.execute(
            select(SegmentDayRollup.segment_id, SegmentDayRollup.mu_p10).where(
                SegmentDayRollup.local_day.between(centre - span, centre + span), SegmentDayRollup.direction == direction
            )
        )
        for segment_id, p10 in rows:
            if segment_id in wanted:
                out[segment_id][0] += 1
                out[segment_id][1] += int(p10 < threshold)
    return {k: (v[0], v[1]) for k, v in out.items()}


@dataclass(frozen=True, slots=True)
class SeasonalRow:
    segment: SegmentView
    days_observed: int
    days_low: int
    mu_p10: float


def seasonal(session: Session, first: dt.date, last: dt.date, direction: str, threshold: float) -> list[SeasonalRow]:
    """Days observed, days low and the p10 μ of the whole range, per segment observed in it.

    From the running sums (``rollup_cumulative``): two rows per segment, whatever the range. When
    those were counted with another low threshold, the days low are counted from the day rows.
    """
    ids, days_observed, days_low, hists, thresholds = rollup_cumulative.range_sums(session, first, last, direction)
    if not ids:
        return []
    if thresholds != {threshold}:
        days_low = _days_low_from_days(session, ids, first, last, direction, threshold)
    p10 = rollup_cumulative.quantile_rows(hists, 0.1)
    return _seasonal_rows(session, ids, days_observed, days_low, p10)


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
    return _seasonal_rows(session, ids.tolist(), days_observed, days_low.astype(np.int64), p10)


def _days_low_from_days(session: Session, ids: list[str], first: dt.date, last: dt.date, direction: str,
                        threshold: float) -> np.ndarray:
    d = SegmentDayRollup
    counted = dict(session.execute(
        select(d.segment_id, func.count()).where(d.local_day.between(first, last), d.direction == direction, d.mu_p10 < threshold)
        .group_by(d.segment_id)
    ).all())
    return np.array([counted.get(i, 0) for i in ids], dtype=np.int64)


def _seasonal_rows(session: Session, ids: list[str], days_observed: np.ndarray, days_low: np.ndarray,
                   p10: np.ndarray) -> list[SeasonalRow]:
    query = select(*_SEGMENT_COLUMNS)
    if len(ids) <= _IN_LIST_LIMIT:
        query = query.where(Segment.segment_id.in_(ids))
    wanted = set(ids)
    segments = {row[0]: SegmentView(*row) for row in session.execute(query) if row[0] in wanted}
    order = sorted(range(len(ids)), key=lambda i: (segments[ids[i]].line_id, segments[ids[i]].from_m))
    return [SeasonalRow(segments[ids[i]], int(days_observed[i]), int(days_low[i]), float(p10[i])) for i in order]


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
