"""The web map's compact layers: the network's geometry once, then only the numbers of a view.

``/api/v1/map/daily`` holds the same statistics, band and status as ``/api/v1/adhesion/daily``
(GeoJSON, for other tools and for the map's "download" link) without repeating the geometry, as
rows of a column list, so that the whole network's daily map loads and draws within the map's
first-render budget (tests/frontend, 2 s for ≈ 5 000 segments).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import JSONResponse, Response

from backend.api.deps import SessionDep, SettingsDep
from backend.api.params import DirectionParam, rollup_direction
from backend.api.routes.adhesion import status
from backend.storage import map_layers
from backend.storage.hourly_map import vehicles_in_hour
from estimator.estimation.bands import band_of

router = APIRouter(prefix="/api/v1/map", tags=["web map layers"])

DAILY_COLUMNS = ("segment_id", "mu_min", "mu_p10", "mu_median", "n_obs", "n_passes", "n_vehicles", "low_hours", "band",
                 "status", "baseline_days_observed", "baseline_days_low")


@router.get("/network", summary="Every active segment once: [segment_id, line_id, from_m, to_m, LineString]; ETag for caching")
def network(request: Request, session: SessionDep) -> Response:
    rows = map_layers.network_rows(session)
    parts = [f"[{json.dumps(r.segment_id)},{json.dumps(r.line_id)},{round(r.from_m, 1)},{round(r.to_m, 1)},{r.geometry_json}]" for r in rows]
    body = ('{"columns":["segment_id","line_id","from_m","to_m","geometry"],"segments":[' + ",".join(parts) + "]}").encode()
    etag = '"' + hashlib.sha256(body).hexdigest()[:32] + '"'
    headers = {"ETag": etag, "Cache-Control": "private, no-cache"}  # revalidate: the network changes on import
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    return Response(body, media_type="application/json", headers=headers)


@router.get("/daily", summary="One local day (or one hour of it) for every observed segment, as rows of DAILY_COLUMNS")
def daily(
    session: SessionDep, settings: SettingsDep,
    date: Annotated[str, Query(description="local day, YYYY-MM-DD", pattern=r"^\d{4}-\d{2}-\d{2}$")],
    direction: Annotated[DirectionParam | None, Query(description="running direction; both when absent")] = None,
    hour: Annotated[int | None, Query(ge=0, le=23, description="only this local hour (0-23)")] = None,
) -> JSONResponse:
    try:
        day = dt.date.fromisoformat(date)
    except ValueError:
        raise HTTPException(422, f"date must be a calendar date, got {date!r}") from None
    threshold = settings.low_adhesion_threshold
    wanted = rollup_direction(direction)
    if hour is None:
        rows = map_layers.day_rows(session, day, wanted)
    else:
        vehicles = vehicles_in_hour(session, None, day, hour, wanted, settings.zone)
        rows = map_layers.hour_rows(session, day, hour, wanted, threshold, vehicles)
    baseline = map_layers.baseline_counts(session, day, wanted, threshold)
    out: list[list[Any]] = []
    for r in rows:
        days, low = baseline.get(r.segment_id, (0, 0))
        out.append([r.segment_id, round(r.mu_min, 4), round(r.mu_p10, 4), round(r.mu_median, 4), r.n_obs, r.n_passes,
                    r.n_vehicles, r.low_hours, band_of(r.mu_p10), status(r.mu_p10, threshold, days, low), days, low])
    body = {"date": day.isoformat(), "timezone": settings.timezone, "direction": direction.value if direction else "both",
            "hour": hour, "low_threshold": threshold, "columns": list(DAILY_COLUMNS), "rows": out}
    return JSONResponse(body)
