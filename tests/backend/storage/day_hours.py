"""The day rows' hours as one record per hour, for tests that recount rollups."""

from __future__ import annotations

import datetime as dt
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.storage import hour_stats
from backend.storage.models import SegmentDayRollup


class HourRecord(NamedTuple):
    segment_id: str
    local_day: dt.date
    hour: int
    direction: str
    n_obs: int
    n_passes: int
    mu_min: float
    counts: npt.NDArray[np.int64]


def hour_records(session: Session) -> list[HourRecord]:
    """Every observed hour of every day row (checking ``observed_hours`` against the column)."""
    d = SegmentDayRollup
    out = []
    for segment_id, day, direction, mask, blob in session.execute(
            select(d.segment_id, d.local_day, d.direction, d.observed_hours, d.hour_stats)):
        hours = hour_stats.decode(blob)
        assert hour_stats.mask_of(hours) == mask, (segment_id, day, direction)
        out += [HourRecord(segment_id, day, hour, direction, s.n_obs, s.n_passes, s.mu_min, s.counts) for hour, s in sorted(hours.items())]
    return out
