"""Live view: server-sent events with vehicles' last positions, online flags and the KPI strip.

``GET /api/v1/live`` sends an ``event: vehicles`` and an ``event: summary`` every ``interval``
seconds (``event: problem`` instead, while the database cannot be read). A stream ends cleanly

- when the client goes away (Starlette cancels the response; the generator's ``finally`` runs),
- when the server shuts down: uvicorn waits for open responses to finish *before* the app's
  lifespan shutdown runs, so a stream that only watched the lifespan would hold the shutdown
  forever; ``uvicorn.Server.shutdown`` is therefore wrapped once to tell this app's open streams
  to finish first (``LiveStreams.shutdown``),
- after ``max_s`` seconds in any case, with an SSE ``retry`` so that the browser's EventSource
  reconnects by itself (a bound for servers other than uvicorn).
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import threading
from collections.abc import AsyncIterator
from typing import Annotated, Any

import uvicorn
from fastapi import APIRouter, FastAPI, Query, Request
from fastapi.responses import StreamingResponse
from sqlalchemy.exc import SQLAlchemyError
from starlette.concurrency import run_in_threadpool

from backend.api.params import utc_iso
from backend.api.routes.summary import kpi_payload
from backend.network.chainage import format_miles_chains
from backend.storage.vehicles_query import list_vehicles

router = APIRouter(prefix="/api/v1", tags=["live"])

REPORTING_WITHIN_S = 120  # a vehicle whose last frame is this recent is "reporting"
RECONNECT_MS = 3000


class LiveStreams:
    """The app's open live streams, so that a server shutdown can end each of them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._open: dict[asyncio.Event, asyncio.AbstractEventLoop] = {}
        self.closing = False

    def open(self) -> asyncio.Event:
        stop = asyncio.Event()
        with self._lock:
            self._open[stop] = asyncio.get_running_loop()
            if self.closing:
                stop.set()
        return stop

    def close(self, stop: asyncio.Event) -> None:
        with self._lock:
            self._open.pop(stop, None)

    def count(self) -> int:
        with self._lock:
            return len(self._open)

    def shutdown(self) -> None:
        with self._lock:
            self.closing = True
            for stop, loop in self._open.items():
                loop.call_soon_threadsafe(stop.set)


def live_streams(app: FastAPI) -> LiveStreams:
    streams = getattr(app.state, "live_streams", None)
    if streams is None:
        streams = app.state.live_streams = LiveStreams()
    return streams


def _end_streams_on_server_shutdown() -> None:
    """Wrap ``uvicorn.Server.shutdown`` (once per process) to end the served app's live streams."""
    original = uvicorn.Server.shutdown
    if getattr(original, "_ends_live_streams", False):
        return

    async def shutdown(self: uvicorn.Server, *args: Any, **kwargs: Any) -> None:
        app = getattr(self.config, "app", None)
        streams = getattr(getattr(app, "state", None), "live_streams", None)
        if isinstance(streams, LiveStreams):
            streams.shutdown()
        await original(self, *args, **kwargs)

    shutdown._ends_live_streams = True  # type: ignore[attr-defined]
    uvicorn.Server.shutdown = shutdown  # type: ignore[method-assign]


_end_streams_on_server_shutdown()


def vehicles_payload(request: Request, now: dt.datetime) -> list[dict[str, Any]]:
    ingest = getattr(request.app.state, "ingest", None)
    online = ingest.liveliness.online() if ingest is not None else set()
    items = []
    with request.app.state.session_factory() as session:
        rows = list_vehicles(session, 10_000, 0)
    for row in rows:
        v = row.vehicle
        last = v.last_frame_at.replace(tzinfo=v.last_frame_at.tzinfo or dt.UTC) if v.last_frame_at else None
        items.append({
            "fleet": v.fleet, "vehicle_id": v.vehicle_id, "vehicle_class": v.vehicle_class,
            "online": (v.fleet, v.vehicle_id) in online,
            "reporting": last is not None and (now - last).total_seconds() <= REPORTING_WITHIN_S,
            "last_frame_at": utc_iso(last) if last else None,
            "lon": v.last_lon, "lat": v.last_lat, "line_id": v.last_line_id, "chainage_m": v.last_chainage_m,
            "miles_chains": format_miles_chains(v.last_chainage_m) if v.last_chainage_m is not None else None,
        })
    return items


def _snapshot(request: Request) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    now = dt.datetime.now(dt.UTC)
    vehicles = vehicles_payload(request, now)
    with request.app.state.session_factory() as session:
        summary = kpi_payload(request, session, request.app.state.settings, now=now)
    return vehicles, summary


def _event(name: str, data: Any) -> str:
    return f"event: {name}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


@router.get("/live", summary="Server-sent events: vehicles (positions, online) and KPIs every few seconds",
            response_class=StreamingResponse, responses={200: {"content": {"text/event-stream": {}}}})
async def live(
    request: Request,
    interval: Annotated[float, Query(ge=0.2, le=60, description="seconds between updates")] = 5.0,
    max_s: Annotated[float, Query(ge=1, le=900, description="the stream ends after this long (the browser reconnects)")] = 300.0,
) -> StreamingResponse:
    streams = live_streams(request.app)

    async def events() -> AsyncIterator[str]:
        stop = streams.open()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + max_s
        try:
            yield f"retry: {RECONNECT_MS}\n\n"
            while not stop.is_set():
                try:
                    vehicles, summary = await run_in_threadpool(_snapshot, request)
                except SQLAlchemyError:  # the database is away for a moment: say so, keep the stream
                    yield _event("problem", {"error": "database unavailable"})
                else:
                    yield _event("vehicles", {"vehicles": vehicles, "generated_at": summary["generated_at"],
                                              "live": getattr(request.app.state, "ingest", None) is not None})
                    yield _event("summary", summary)
                wait = min(interval, deadline - loop.time())
                if wait <= 0:
                    break
                try:
                    await asyncio.wait_for(stop.wait(), timeout=wait)
                except TimeoutError:
                    pass
        finally:
            streams.close(stop)

    headers = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
    return StreamingResponse(events(), media_type="text/event-stream", headers=headers)
