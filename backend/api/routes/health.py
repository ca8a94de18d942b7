"""Liveness and readiness (interfaces.md §3).

``/healthz`` is pure liveness: it touches nothing, so a slow database never gets a healthy
process restarted. ``/readyz`` says whether this process can do its job, with every reason
it cannot: the database (reachable, migrated), the Zenoh session, frames arriving.
"""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from backend.api.deps import SessionDep, SettingsDep
from backend.storage import health as storage_health

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Liveness: the process answers")
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", summary="Readiness: database, Zenoh session and frames arriving (503 with reasons if not)")
def readyz(request: Request, session: SessionDep, settings: SettingsDep) -> JSONResponse:
    reasons = storage_health.problems(session)
    ingest = getattr(request.app.state, "ingest", None)
    if ingest is not None:
        reasons.extend(ingest_problems(ingest, settings.ready_no_frames_minutes * 60.0))
    for check in getattr(request.app.state, "readiness_checks", ()):
        reasons.extend(reason for reason in check() if reason not in reasons)
    if reasons:
        return JSONResponse({"status": "degraded", "reasons": reasons}, status_code=503)
    return JSONResponse({"status": "ready", "reasons": []})


def ingest_problems(ingest: Any, no_frames_after_s: float, now_monotonic: float | None = None) -> list[str]:
    """Reasons the live path of this process is degraded (empty: frames are arriving).

    Parameters
    ----------
    ingest : IngestService
        the process's ingest (its ``metrics`` and ``transport`` are read).
    no_frames_after_s : float
        a silence longer than this (s) is a reason.
    """
    reasons = []
    if _session_closed(getattr(ingest, "transport", None)):
        reasons.append("zenoh session closed")
    storage = getattr(ingest, "storage_problem", None)  # batches kept for retry while the database is away
    problem = storage() if callable(storage) else None
    if problem:
        reasons.append(problem)
    last = ingest.metrics.last_frame_monotonic
    if last is None:
        reasons.append("no frames received yet")
    else:
        age = (time.monotonic() if now_monotonic is None else now_monotonic) - last
        if age > no_frames_after_s:
            reasons.append(f"no frames for {age / 60.0:.1f} min (limit {no_frames_after_s / 60.0:g} min)")
    return reasons


def _session_closed(transport: Any) -> bool:
    closed = getattr(transport, "is_closed", None)
    if callable(closed):
        return bool(closed())
    # ZenohTransport keeps its session private; zenoh.Session itself says whether it is closed.
    session_closed = getattr(getattr(transport, "_session", None), "is_closed", None)
    return bool(session_closed()) if callable(session_closed) else False
