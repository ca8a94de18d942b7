"""Uvicorn serving an app in a thread on a free loopback port (a real HTTP server, as ``adhesion serve`` runs it)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import uvicorn

from tests.backend.ports import free_port

STOP_TIMEOUT_S = 15.0


@contextmanager
def serving(app: Any, *, name: str, startup_timeout_s: float, stop_hint: str = "") -> Iterator[tuple[str, uvicorn.Server]]:
    """``(base URL, server)`` of uvicorn serving ``app`` from a daemon thread; stopped and joined on exit.

    ``name`` names the thread and the errors ("the {name} did not start…"); ``stop_hint`` is added
    to the error raised when the server does not stop within ``STOP_TIMEOUT_S``.
    """
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, name=f"{name.replace(' ', '-')}-{port}", daemon=True)
    thread.start()
    deadline = time.monotonic() + startup_timeout_s
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"the {name} did not start on 127.0.0.1:{port}")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}", server
    finally:
        server.should_exit = True
        thread.join(timeout=STOP_TIMEOUT_S)
        if thread.is_alive():
            raise RuntimeError(f"the {name} did not stop within {STOP_TIMEOUT_S:.0f} s{stop_hint}")
