"""Vehicles: last frame, online flag (Zenoh liveliness), position, counters and sensor health."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request

from backend.api.deps import SessionDep
from backend.api.params import utc_iso
from backend.network.chainage import format_miles_chains
from backend.storage.vehicles_query import list_vehicles

router = APIRouter(prefix="/api/v1", tags=["vehicles"])


@router.get("/vehicles", summary="Instrumented vehicles with their frame counters (over every worker and restart)")
def vehicles(
    request: Request, session: SessionDep,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,  # bounded: a larger one overflows SQLite's INTEGER (500)
) -> dict[str, Any]:
    ingest = getattr(request.app.state, "ingest", None)
    online = ingest.liveliness.online() if ingest is not None else set()
    items = []
    for row in list_vehicles(session, limit, offset):
        v = row.vehicle
        position = None
        if v.last_lat is not None and v.last_lon is not None:
            position = {"lat": v.last_lat, "lon": v.last_lon, "line_id": v.last_line_id, "chainage_m": v.last_chainage_m,
                        "miles_chains": format_miles_chains(v.last_chainage_m) if v.last_chainage_m is not None else None}
        sensor_health, unhealthy = _sensor_health(v.health)
        items.append({
            "fleet": v.fleet, "vehicle_id": v.vehicle_id, "vehicle_class": v.vehicle_class,
            "last_frame_at": utc_iso(v.last_frame_at) if v.last_frame_at else None,
            "online": (v.fleet, v.vehicle_id) in online, "last_position": position,
            "frames_accepted": v.frames_accepted, "frames_rejected": v.frames_rejected,
            "frames_duplicate": v.frames_duplicate, "frames_conflict": v.frames_conflict,
            "frames_missing": row.frames_missing, "frames_off_map": v.frames_off_map,
            "rejected_by_reason": row.rejected_by_reason,
            "sensor_health": sensor_health, "unhealthy_channels": unhealthy,
        })
    return {"vehicles": items, "offset": offset, "limit": limit, "live": ingest is not None}


def _sensor_health(health: dict[str, Any] | None) -> tuple[str, list[dict[str, Any]]]:
    """``"ok"``, ``"degraded"`` (with the unhealthy channels) or ``"unknown"`` (never assessed)."""
    channels = (health or {}).get("channels")
    if not isinstance(channels, dict) or "status" not in (health or {}):
        return "unknown", []
    unhealthy = [
        {"channel": name, "fault": entry.get("fault"), "since": entry.get("since"), "detail": entry.get("detail", "")}
        for name, entry in sorted(channels.items()) if isinstance(entry, dict)
    ]
    return ("degraded" if unhealthy else "ok"), unhealthy
