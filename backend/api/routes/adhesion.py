"""Daily and seasonal low-adhesion maps (interfaces.md §3)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query

from backend.api.deps import SessionDep, SettingsDep
from backend.api.params import DirectionParam, local_days, rollup_direction
from backend.network.chainage import format_miles_chains
from backend.storage import hourly_map, maps_store
from backend.storage.maps_store import EXPECTED_LOW_FRACTION
from backend.storage.models import Segment
from estimator.estimation.bands import band_of

router = APIRouter(prefix="/api/v1/adhesion", tags=["adhesion maps"])

DirectionQuery = Annotated[DirectionParam | None, Query(description="running direction; both when absent")]


def segment_properties(segment: Segment) -> dict[str, Any]:
    return {
        "segment_id": segment.segment_id, "line_id": segment.line_id,
        "from_m": round(segment.from_m, 1), "to_m": round(segment.to_m, 1),
        "from_miles_chains": format_miles_chains(segment.from_m), "to_miles_chains": format_miles_chains(segment.to_m),
    }


def status(p10: float, threshold: float, baseline_days: int, baseline_low: int) -> str:
    """Good / Expected / Reportable, as the GB Rule Book's driver reports say it."""
    if p10 >= threshold:
        return "good"
    if baseline_days >= 3 and baseline_low / baseline_days >= EXPECTED_LOW_FRACTION:
        return "expected"
    return "reportable"


@router.get("/daily", summary="Segments observed on one local day, with their μ statistics and status")
def daily(
    session: SessionDep, settings: SettingsDep,
    date: Annotated[str, Query(description="local day, YYYY-MM-DD", pattern=r"^\d{4}-\d{2}-\d{2}$")],
    direction: DirectionQuery = None,
    hour: Annotated[int | None, Query(ge=0, le=23, description="only this local hour (0-23); the whole day when absent")] = None,
) -> dict[str, Any]:
    try:
        day = dt.date.fromisoformat(date)
    except ValueError:
        raise HTTPException(422, f"date must be a calendar date, got {date!r}") from None
    threshold = settings.low_adhesion_threshold
    features = []
    if hour is None:
        rows = maps_store.daily(session, day, rollup_direction(direction), threshold)
    else:
        rows = hourly_map.daily_hour(session, day, hour, rollup_direction(direction), threshold, settings.zone)
    for row in rows:
        features.append({
            "type": "Feature", "id": row.segment.segment_id, "geometry": row.segment.geometry,
            "properties": {
                **segment_properties(row.segment),
                "mu_min": round(row.mu_min, 4), "mu_p10": round(row.mu_p10, 4), "mu_median": round(row.mu_median, 4),
                "n_obs": row.n_obs, "n_passes": row.n_passes, "n_vehicles": row.n_vehicles,
                "band": band_of(row.mu_p10), "low_hours": row.low_hours,
                "status": status(row.mu_p10, threshold, row.baseline_days, row.baseline_low_days),
                "baseline_days_observed": row.baseline_days, "baseline_days_low": row.baseline_low_days,
            },
        })
    return {"type": "FeatureCollection", "date": day.isoformat(), "timezone": settings.timezone,
            "direction": direction.value if direction else "both", "hour": hour, "low_threshold": threshold,
            "features": features}


@router.get("/seasonal", summary="Segments over a period: how often adhesion was low")
def seasonal(
    session: SessionDep, settings: SettingsDep,
    start: Annotated[str, Query(alias="from", description="first day (ISO date or date-time)")],
    stop: Annotated[str, Query(alias="to", description="last day, included")],
    direction: DirectionQuery = None,
) -> dict[str, Any]:
    first, last = local_days(start, stop, settings.zone)
    threshold = settings.low_adhesion_threshold
    features = [
        {
            "type": "Feature", "id": row.segment.segment_id, "geometry": row.segment.geometry,
            "properties": {
                **segment_properties(row.segment), "days_observed": row.days_observed, "days_low": row.days_low,
                "low_fraction": round(row.days_low / row.days_observed, 4), "mu_p10": round(row.mu_p10, 4),
                "band": band_of(row.mu_p10),
            },
        }
        for row in maps_store.seasonal(session, first, last, rollup_direction(direction), threshold)
    ]
    return {"type": "FeatureCollection", "from": first.isoformat(), "to": last.isoformat(), "timezone": settings.timezone,
            "direction": direction.value if direction else "both", "low_threshold": threshold, "features": features}
