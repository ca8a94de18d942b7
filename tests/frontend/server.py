"""A real API + web map server (uvicorn in a thread, no ingest) on a free loopback port."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import uvicorn

from backend.api.app import create_app
from backend.core.config import Settings
from tests.backend.ports import free_port

STARTUP_TIMEOUT_S = 20.0


@contextmanager
def running_server(database_url: str, *, api_auth: str = "auto") -> Iterator[tuple[str, uvicorn.Server]]:
    """``(base URL, server)`` of a server over ``database_url``; stopped (and joined) on exit."""
    app = create_app(Settings(database_url=database_url, timezone="Europe/London", api_auth=api_auth))
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, name=f"map-server-{port}", daemon=True)
    thread.start()
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"the map server did not start on 127.0.0.1:{port}")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}", server
    finally:
        server.should_exit = True
        thread.join(timeout=15)
        if thread.is_alive():
            raise RuntimeError("the map server did not stop within 15 s (an open stream held it?)")
