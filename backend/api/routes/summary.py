"""The web map's KPI strip: segments low today, vehicles online, frames per second, each with
the same figure a week earlier (what is counted, and why: backend/storage/summary_query.py)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request
from sqlalchemy.orm import Session

from backend.api.deps import SessionDep, SettingsDep
from backend.api.params import utc_iso
from backend.core.config import Settings
from backend.storage import summary_query

router = APIRouter(prefix="/api/v1", tags=["summary"])


def online_vehicles(request: Request) -> int | None:
    """Vehicles whose Zenoh liveliness token is alive; None when no ingest runs in this process."""
    ingest = getattr(request.app.state, "ingest", None)
    return len(ingest.liveliness.online()) if ingest is not None else None


def kpi_payload(request: Request, session: Session, settings: Settings, day: dt.date | None = None,
                now: dt.datetime | None = None) -> dict[str, Any]:
    now = now or dt.datetime.now(dt.UTC)
    day = day or now.astimezone(settings.zone).date()
    found = summary_query.summary(session, day, now, settings.low_adhesion_threshold)
    return {
        "date": day.isoformat(), "timezone": settings.timezone, "generated_at": utc_iso(now),
        "low_threshold": settings.low_adhesion_threshold,
        "segments_low": {"today": found.today.low, "last_week": found.last_week.low},
        "segments_observed": {"today": found.today.observed, "last_week": found.last_week.observed},
        "vehicles_online": online_vehicles(request),
        "vehicles_reporting": {"now": found.now.vehicles, "last_week": found.week_ago.vehicles},
        "frames_per_s": {"now": round(found.now.frames_per_s, 2), "last_week": round(found.week_ago.frames_per_s, 2)},
        "window": {"from": utc_iso(found.now.start), "to": utc_iso(found.now.end)},
    }


@router.get("/summary", summary="KPIs: segments low today, vehicles online/reporting, frames/s, each against last week")
def summary(
    request: Request, session: SessionDep, settings: SettingsDep,
    date: Annotated[str | None, Query(description="local day, YYYY-MM-DD (default: today)", pattern=r"^\d{4}-\d{2}-\d{2}$")] = None,
) -> dict[str, Any]:
    day = None
    if date is not None:
        try:
            day = dt.date.fromisoformat(date)
        except ValueError:
            raise HTTPException(422, f"date must be a calendar date, got {date!r}") from None
    return kpi_payload(request, session, settings, day)
