"""A real API + web map server (uvicorn in a thread, no ingest) on a free loopback port."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import uvicorn

from backend.api.app import create_app
from backend.core.config import Settings
from tests.servers import serving

STARTUP_TIMEOUT_S = 20.0


@contextmanager
def running_server(database_url: str, *, api_auth: str = "auto") -> Iterator[tuple[str, uvicorn.Server]]:
    """``(base URL, server)`` of a server over ``database_url``; stopped (and joined) on exit."""
    app = create_app(Settings(database_url=database_url, timezone="Europe/London", api_auth=api_auth))
    with serving(app, name="map server", startup_timeout_s=STARTUP_TIMEOUT_S, stop_hint=" (an open stream held it?)") as running:
        yield running
