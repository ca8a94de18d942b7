"""One local hour of one local day: the daily map's hour-of-day view, from the day rows' hours.

Low adhesion peaks at dawn (dew), so the daily map can be read hour by hour. Each day row keeps
counts and a μ histogram per local hour (``hour_stats``, backend/storage/hour_stats.py); the number of
distinct vehicles is not kept there (distinct counts do not add), so it is counted from the
passes that entered the segment in that hour.
"""

from __future__ import annotations

import datetime as dt
from collections import defaultdict
from zoneinfo import ZoneInfo

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.storage import hour_stats
from backend.storage.maps_store import DailyRow, baselines
from backend.storage.models import Pass, Segment, SegmentDayRollup


def hour_window(day: dt.date, hour: int, zone: ZoneInfo) -> tuple[dt.datetime, dt.datetime]:
    """UTC bounds that contain every instant of local ``hour`` on ``day`` (both folds of a
    clock-change hour), for an index-friendly query before the exact local-hour filter."""
    start = dt.datetime.combine(day, dt.time(hour), tzinfo=zone).replace(fold=0).astimezone(dt.UTC)
    end = dt.datetime.combine(day, dt.time(hour), tzinfo=zone).replace(fold=1).astimezone(dt.UTC) + dt.timedelta(hours=1)
    return start, end


def daily_hour(session: Session, day: dt.date, hour: int, direction: str, threshold: float, zone: ZoneInfo) -> list[DailyRow]:
    """Segments observed in local ``hour`` (0–23) of ``day``, shaped like the daily map's rows.

    ``low_hours`` is ``[hour]`` when that hour's p10 μ is below ``threshold``, else empty; the
    baseline (days observed and low around this date in earlier years) is the daily one.
    """
    r = SegmentDayRollup
    rows = session.execute(
        select(r.segment_id, r.hour_stats, Segment)
        .join(Segment, Segment.segment_id == r.segment_id)
        .where(r.local_day == day, r.direction == direction, r.observed_hours.op("&")(1 << hour) != 0)
        .order_by(Segment.line_id, Segment.from_m)
    ).all()
    if not rows:
        return []
    ids = [row.segment_id for row in rows]
    vehicles = vehicles_in_hour(session, ids, day, hour, direction, zone)
    baseline = baselines(session, ids, day, direction, threshold)
    found, p10, median = hour_stats.hour_of_rows([(segment_id, blob) for segment_id, blob, _ in rows], hour, f"{day} {direction}")
    out = []
    for k, ((segment_id, _, segment), stats) in enumerate(zip(rows, found)):
        days, low = baseline.get(segment_id, (0, 0))
        out.append(DailyRow(
            segment, stats.mu_min, float(p10[k]), float(median[k]), stats.n_obs, stats.n_passes,
            len(vehicles.get(segment_id, ())), [hour] if p10[k] < threshold else [], days, low,
        ))
    return out


def vehicles_in_hour(
    session: Session, segment_ids: list[str] | None, day: dt.date, hour: int, direction: str, zone: ZoneInfo,
) -> dict[str, set[int]]:
    """Distinct vehicles per segment whose pass entered it in local ``hour`` of ``day``
    (``segment_ids`` None: every segment)."""
    if segment_ids is not None and not segment_ids:
        return {}
    start, end = hour_window(day, hour, zone)
    # local_day (the local day of entry, indexed) first: passes has no index on entered_at alone.
    query = select(Pass.segment_id, Pass.vehicle_pk, Pass.entered_at).where(
        Pass.local_day == day, Pass.entered_at >= start, Pass.entered_at < end
    )
    if segment_ids is not None:
        query = query.where(Pass.segment_id.in_(segment_ids))
    if direction != "both":
        query = query.where(Pass.direction == direction)
    out: dict[str, set[int]] = defaultdict(set)
    for segment_id, vehicle, entered in session.execute(query):
        entered = entered if entered.tzinfo else entered.replace(tzinfo=dt.UTC)  # SQLite: naive UTC
        local = entered.astimezone(zone)
        if local.date() == day and local.hour == hour:
            out[segment_id].add(vehicle)
    return out
