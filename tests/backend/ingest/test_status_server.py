"""The stand-alone worker's status endpoint: liveness, readiness with reasons, metrics."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import pytest

from backend.ingest.status_server import StatusServer


def _get(port: int, path: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5) as response:
            return response.status, response.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


@pytest.fixture
def status() -> tuple[StatusServer, list[str]]:
    reasons: list[str] = []
    server = StatusServer("127.0.0.1", 0, metrics=lambda: "adhesion_frames_received_total 7\n", problems=lambda: list(reasons))
    server.start()
    yield server, reasons
    server.stop()


def test_liveness_readiness_and_metrics(status: tuple[StatusServer, list[str]]) -> None:
    server, reasons = status
    assert _get(server.port, "/healthz") == (200, json.dumps({"status": "ok"}))
    assert _get(server.port, "/readyz")[0] == 200
    reasons.append("no frames for 5 minutes")
    code, body = _get(server.port, "/readyz")
    assert code == 503
    assert json.loads(body) == {"status": "degraded", "reasons": ["no frames for 5 minutes"]}
    assert _get(server.port, "/healthz")[0] == 200  # liveness is not readiness
    assert _get(server.port, "/metrics") == (200, "adhesion_frames_received_total 7\n")
    assert _get(server.port, "/nothing")[0] == 404
