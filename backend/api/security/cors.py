"""CORS for the configured origins only (none by default); a refused preflight answers JSON."""

from __future__ import annotations

from starlette.datastructures import Headers
from starlette.middleware.cors import CORSMiddleware
from starlette.responses import JSONResponse, Response
from starlette.types import ASGIApp


class JsonCORSMiddleware(CORSMiddleware):
    def __init__(self, app: ASGIApp, origins: list[str]) -> None:
        super().__init__(
            app, allow_origins=origins, allow_methods=["GET", "HEAD", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type"], expose_headers=["X-Next-Cursor", "Retry-After"], max_age=600,
        )

    def preflight_response(self, request_headers: Headers) -> Response:
        response = super().preflight_response(request_headers)
        if response.status_code == 200:
            return response
        body = bytes(response.body).decode("utf-8", "replace")  # "Disallowed CORS origin, method"
        return JSONResponse({"error": body}, status_code=response.status_code, headers={"Vary": "Origin"})
