"""A small HTTP status endpoint for a stand-alone ingest worker (``adhesion ingest --status-port``).

A worker has no API of its own, but an orchestrator needs a health check and Prometheus needs each
worker's counters: ``/healthz`` (the process answers), ``/readyz`` (200, or 503 with the reasons
from ``backend.ingest.runtime.readiness``) and ``/metrics`` (the worker's ingest metrics). The
standard library's threading HTTP server is enough for a scrape every few seconds.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class StatusServer:
    """Serves ``metrics()`` and ``problems()`` on ``host:port`` from a daemon thread."""

    def __init__(self, host: str, port: int, *, metrics: Callable[[], str], problems: Callable[[], list[str]]) -> None:
        handler = _handler(metrics, problems)
        self._server = ThreadingHTTPServer((host, port), handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, name="ingest-status", daemon=True)

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)


def _handler(metrics: Callable[[], str], problems: Callable[[], list[str]]) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (the standard library's name)
            if self.path == "/healthz":
                self._send(200, "application/json", json.dumps({"status": "ok"}))
            elif self.path == "/readyz":
                reasons = problems()
                body = json.dumps({"status": "degraded" if reasons else "ready", "reasons": reasons})
                self._send(503 if reasons else 200, "application/json", body)
            elif self.path == "/metrics":
                self._send(200, "text/plain; version=0.0.4", metrics())
            else:
                self._send(404, "application/json", json.dumps({"error": "not found"}))

        def _send(self, status: int, content_type: str, body: str) -> None:
            data = body.encode("utf-8")
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - scrapes are not news
            return

    return Handler
