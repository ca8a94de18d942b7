"""Lean queries behind the web map's layers: plain columns, no ORM objects, no geometry per view.

The map draws the whole network (≈ 5 000 segments in the demo, ≈ 20 000 nationally) on every
view. The GeoJSON endpoints carry each segment's geometry in every response and build ORM
objects for every row, which costs seconds at that size; the map instead loads the geometry
once (``network_rows``, passed through as stored JSON text) and then only the numbers of a view.
"""

from __future__ import annotations

import datetime as dt
from typing import NamedTuple

from sqlalchemy import Text, cast, select
from sqlalchemy.orm import Session

from backend.storage import bulk_rows, hour_stats, maps_store
from backend.storage.models import Segment, SegmentDayRollup


class NetworkRow(NamedTuple):
    segment_id: str
    line_id: str
    from_m: float
    to_m: float
    geometry_json: str  # the stored GeoJSON LineString, as text


class LayerRow(NamedTuple):
    """One observed segment in one view: the statistics the map colours and hovers. Rows are
    named tuples made from the driver's tuples (``bulk_rows.fetch_all``): a frozen dataclass per
    row and SQLAlchemy's result rows cost as much as the query for 20 000 segments."""

    segment_id: str
    mu_min: float
    mu_p10: float
    mu_median: float
    n_obs: int
    n_passes: int
    n_vehicles: int
    low_hours: int  # bit h set: local hour h's p10 μ was below the threshold


def network_rows(session: Session) -> list[NetworkRow]:
    """Active segments in line and chainage order, geometry as stored JSON text (not parsed)."""
    query = (
        select(Segment.segment_id, Segment.line_id, Segment.from_m, Segment.to_m, cast(Segment.geometry, Text))
        .where(Segment.retired.is_(False))
        .order_by(Segment.line_id, Segment.from_m)
    )
    return [NetworkRow._make(row) for row in bulk_rows.fetch_all(session, query)]


def day_rows(session: Session, day: dt.date, direction: str) -> list[LayerRow]:
    r = SegmentDayRollup
    query = select(r.segment_id, r.mu_min, r.mu_p10, r.mu_median, r.n_obs, r.n_passes, r.n_vehicles, r.low_hours).where(
        r.local_day == day, r.direction == direction
    )
    return [LayerRow._make(row) for row in bulk_rows.fetch_all(session, query)]


def hour_rows(session: Session, day: dt.date, hour: int, direction: str, threshold: float,
              vehicles: dict[str, set[int]]) -> list[LayerRow]:
    """Segments observed in local ``hour`` of ``day``; ``vehicles``: distinct vehicles per segment
    in that hour (``hourly_map.vehicles_in_hour``), since hour rollups cannot hold distinct counts."""
    r = SegmentDayRollup
    query = select(r.segment_id, r.hour_stats).where(
        r.local_day == day, r.direction == direction, r.observed_hours.op("&")(1 << hour) != 0
    )
    rows = session.execute(query).all()
    found, p10, median = hour_stats.hour_of_rows(rows, hour, f"{day} {direction}")
    return [LayerRow(segment_id, stats.mu_min, float(p10[k]), float(median[k]), stats.n_obs, stats.n_passes,
                     len(vehicles.get(segment_id, ())), (1 << hour) if p10[k] < threshold else 0)
            for k, ((segment_id, _), stats) in enumerate(zip(rows, found))]


def baseline_counts(session: Session, day: dt.date, direction: str, threshold: float) -> dict[str, tuple[int, int]]:
    """(days observed, days low) per segment around this date in earlier years, counted in SQL
    over every segment at once (``maps_store.baseline_counts``: the GeoJSON map counts the same)."""
    return maps_store.baseline_counts(session, day, direction, threshold)
