"""The map's KPI strip: segments low today, vehicles reporting and frames per second, each
beside the same figure one week earlier.

Frames per second are counted from stored per-second estimates: every accepted frame of a
located or off-map vehicle yields one fused estimate, so estimates per second over a recent
window are the frame rate the service actually processed, counted alike across ingest workers
and restarts, and still countable a week later (estimates are kept ``raw_retention_days``).
Estimates are written when a pass ends (≈ 7 s at line speed), so the window ends a little
before now, where the counts are complete.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.storage.models import Estimate, SegmentDayRollup

RATE_WINDOW_S = 120  # frames/s and vehicles reporting: over the last two minutes…
RATE_LAG_S = 15  # …ending this long ago, past the passes still open in the pipeline
WEEK = dt.timedelta(days=7)


@dataclass(frozen=True, slots=True)
class DaySegments:
    observed: int
    low: int


@dataclass(frozen=True, slots=True)
class Activity:
    """What the service received in a window: estimates (≈ frames) and distinct vehicles."""

    start: dt.datetime
    end: dt.datetime
    estimates: int
    vehicles: int

    @property
    def frames_per_s(self) -> float:
        return self.estimates / (self.end - self.start).total_seconds()


@dataclass(frozen=True, slots=True)
class Summary:
    day: dt.date
    today: DaySegments
    last_week: DaySegments
    now: Activity
    week_ago: Activity


def day_segments(session: Session, day: dt.date, threshold: float) -> DaySegments:
    """Segments observed on local ``day`` (both directions) and those whose p10 μ was low."""
    observed, low = session.execute(
        select(func.count(), func.count().filter(SegmentDayRollup.mu_p10 < threshold))
        .where(SegmentDayRollup.local_day == day, SegmentDayRollup.direction == "both")
    ).one()
    return DaySegments(int(observed or 0), int(low or 0))


def activity(session: Session, start: dt.datetime, end: dt.datetime) -> Activity:
    estimates, vehicles = session.execute(
        select(func.count(), func.count(func.distinct(Estimate.vehicle_pk))).where(Estimate.time >= start, Estimate.time < end)
    ).one()
    return Activity(start, end, int(estimates or 0), int(vehicles or 0))


def summary(session: Session, day: dt.date, now: dt.datetime, threshold: float) -> Summary:
    """The KPI strip for local ``day`` at ``now`` (aware UTC), and the same a week earlier."""
    end = now - dt.timedelta(seconds=RATE_LAG_S)
    start = end - dt.timedelta(seconds=RATE_WINDOW_S)
    return Summary(
        day, day_segments(session, day, threshold), day_segments(session, day - WEEK, threshold),
        activity(session, start, end), activity(session, start - WEEK, end - WEEK),
    )
