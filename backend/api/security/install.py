"""Putting the security layers on an app, outermost first: headers, CORS, body size, access."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import SQLAlchemyError

from backend.api.security import token_routes
from backend.api.security.access import AccessMiddleware
from backend.api.security.body_limit import BodyLimitMiddleware
from backend.api.security.cors import JsonCORSMiddleware
from backend.api.security.headers import SecurityHeadersMiddleware
from backend.api.security.mode import resolve_auth_mode
from backend.api.security.rate_limit import RateLimiter
from backend.api.security.refusals import ApiMetrics
from backend.core.config import Settings

log = logging.getLogger(__name__)


def install_security(app: FastAPI, settings: Settings, bind_host: str | None = None) -> None:
    """Add the middleware, the admin token routes and the database-error handler to ``app``.

    ``bind_host`` is the address the server listens on (None: an in-process app), from which
    ``ADHESION_API_AUTH=auto`` decides between open and required.
    """
    mode = resolve_auth_mode(settings, bind_host)
    metrics = ApiMetrics()
    app.state.auth_mode = mode
    app.state.api_metrics = metrics
    app.include_router(token_routes.router)

    # add_middleware puts each new layer outside the previous ones: innermost first.
    app.add_middleware(AccessMiddleware, mode=mode, ops_public=settings.metrics_public, token_in_query=settings.token_in_query,
                       limiter=RateLimiter(settings.rate_limit_per_minute, settings.rate_limit_burst), metrics=metrics)
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=settings.max_body_bytes,
                       max_upload_bytes=settings.max_upload_bytes, metrics=metrics)
    if settings.cors_origin_list:
        app.add_middleware(JsonCORSMiddleware, origins=settings.cors_origin_list)
    app.add_middleware(SecurityHeadersMiddleware, csp=settings.content_security_policy, hsts_seconds=settings.hsts_seconds)

    @app.exception_handler(SQLAlchemyError)
    async def _database_error(_request: Request, exc: SQLAlchemyError) -> JSONResponse:
        metrics.database_error()
        log.error("database error answering a request: %s", type(exc).__name__, extra={"error_type": type(exc).__name__})
        return JSONResponse({"error": "database unavailable"}, status_code=503)
