"""The FastAPI application: REST API, health, and the static web map."""

from __future__ import annotations

import gc
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import plotly
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from backend.api.routes import (
    adhesion, health, live, map_layers, metrics, network, observations, overlays, segments, summary, vehicles,
)
from backend.api.security.install import install_security
from backend.core.config import Settings
from backend.storage.db import make_engine, session_factory

FRONTEND_DIR = Path(__file__).resolve().parents[2] / "frontend"
PLOTLY_JS = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"


_FROZEN = False


def _freeze_start_up_objects() -> None:
    """Move what start-up built (modules, the app, its routes and models) out of the collector's
    generations, once per process: a full collection walks every tracked object, and a national
    map's 40 000 new rows trigger one (seen as ≈ 50 ms swings of a request's time,
    docs/scale_out.md). Garbage is collected first so that none is kept frozen."""
    global _FROZEN
    if not _FROZEN:
        _FROZEN = True
        gc.collect()
        gc.freeze()


def create_app(settings: Settings, *, bind_host: str | None = None) -> FastAPI:
    """Build the app for ``settings``; the engine is created here and disposed on shutdown.

    ``bind_host``: the address served on (None: in-process), for ``ADHESION_API_AUTH=auto``.
    """
    engine = make_engine(settings.database_url)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        _freeze_start_up_objects()
        yield
        engine.dispose()

    app = FastAPI(
        lifespan=lifespan,
        title="Network adhesion overview",
        version="1",
        description="Wheel-rail adhesion (mu) by track location and time, from in-service IMU data.",
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = session_factory(engine)
    app.state.readiness_checks = []
    install_security(app, settings, bind_host)  # tokens, headers, CORS, size and rate limits

    app.include_router(health.router)
    app.include_router(network.router)
    app.include_router(adhesion.router)
    app.include_router(segments.router)
    app.include_router(observations.router)
    app.include_router(vehicles.router)
    app.include_router(metrics.router)
    # The web map's own: overlays (gel sites, labels, mileposts), the KPI strip, the live stream.
    app.include_router(overlays.router)
    app.include_router(summary.router)
    app.include_router(live.router)
    app.include_router(map_layers.router)

    @app.exception_handler(RequestValidationError)
    async def _bad_parameters(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            # loc, msg and type: the HTTPValidationError items the OpenAPI schema documents for every 422
            {"loc": list(err.get("loc", ())), "msg": str(err.get("msg", "invalid")), "type": str(err.get("type", "value_error"))}
            for err in exc.errors()
        ]
        return JSONResponse({"error": "invalid request", "detail": errors}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"error": str(exc.detail)}, status_code=exc.status_code)

    # Served from the Python plotly package: the map works with no internet (no CDN).
    @app.get("/static/plotly.min.js", include_in_schema=False)
    def _plotly() -> FileResponse:
        return FileResponse(PLOTLY_JS, media_type="application/javascript")

    app.mount("/", StaticFiles(directory=FRONTEND_DIR, html=True), name="frontend")

    return app
