"""Readiness reasons, the metrics of every rejection reason and refusal, structured request logs."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field

import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.routes.health import ingest_problems
from backend.api.security.refusals import Refusal
from backend.codec import RejectReason
from backend.core.config import Settings
from backend.core.logging import JsonFormatter
from backend.ingest.metrics import IngestMetrics
from backend.storage import migrate
from backend.transport.zenoh_transport import ZenohTransport

from ..ports import free_port


@dataclass
class FakeTransport:
    closed: bool = False

    def is_closed(self) -> bool:
        return self.closed


@dataclass
class FakeIngest:
    """What /readyz and /metrics read of an ingest service."""

    metrics: IngestMetrics = field(default_factory=IngestMetrics)
    transport: FakeTransport = field(default_factory=FakeTransport)


@pytest.fixture
def migrated(sqlite_url: str) -> str:
    migrate.upgrade(sqlite_url)
    return sqlite_url


def test_readyz_reports_each_reason_and_healthz_stays_pure_liveness(migrated: str) -> None:
    ingest = FakeIngest()
    app = create_app(Settings(database_url=migrated, ready_no_frames_minutes=2.0))
    app.state.ingest = ingest
    with TestClient(app) as client:
        assert client.get("/readyz").json() == {"status": "degraded", "reasons": ["no frames received yet"]}
        ingest.metrics.received(time.monotonic())
        assert client.get("/readyz").status_code == 200
        ingest.metrics.last_frame_monotonic = time.monotonic() - 3 * 60.0
        ingest.transport.closed = True
        body = client.get("/readyz").json()
        assert body["status"] == "degraded"
        assert body["reasons"][0] == "zenoh session closed"
        assert body["reasons"][1].startswith("no frames for 3.0 min (limit 2 min)")
        assert client.get("/healthz").json() == {"status": "ok"}


def test_readyz_says_the_database_is_down_and_healthz_does_not_care() -> None:
    settings = Settings(database_url="postgresql://postgres@127.0.0.1:1/nothing", api_auth="open")
    with TestClient(create_app(settings)) as client:
        ready = client.get("/readyz")
        assert ready.status_code == 503 and ready.json()["reasons"][0].startswith("database unreachable")
        assert client.get("/healthz").status_code == 200


def test_frame_silence_threshold() -> None:
    ingest = FakeIngest()
    ingest.metrics.received(100.0)
    assert ingest_problems(ingest, 300.0, now_monotonic=399.0) == []
    assert ingest_problems(ingest, 300.0, now_monotonic=401.0) == ["no frames for 5.0 min (limit 5 min)"]


def test_metrics_list_every_rejection_reason_and_every_refusal_even_at_zero(migrated: str) -> None:
    ingest = FakeIngest()
    app = create_app(Settings(database_url=migrated, api_auth="required"))
    app.state.ingest = ingest
    with TestClient(app) as client:
        assert client.get("/api/v1/vehicles").status_code == 401
        text = client.get("/metrics").text
    for reason in RejectReason:
        assert f'adhesion_frames_rejected_total{{reason="{reason.value}"}} 0' in text
    for refusal in Refusal:
        count = 1 if refusal is Refusal.MISSING_TOKEN else 0
        assert f'adhesion_api_refused_total{{reason="{refusal.value}"}} {count}' in text
    assert "adhesion_batch_failures_total 0" in text and "adhesion_api_database_errors_total 0" in text
    assert 'adhesion_api_responses_total{status="4xx"} 1' in text


def test_request_log_records_carry_fields_and_hide_query_tokens(migrated: str, caplog: pytest.LogCaptureFixture) -> None:
    app = create_app(Settings(database_url=migrated, api_auth="required"))
    with caplog.at_level(logging.INFO, logger="backend.api.access"), TestClient(app) as client:
        client.get("/api/v1/vehicles", params={"access_token": "adh_secretvalue", "limit": 5}, headers={"Accept": "text/event-stream"})
    (record,) = [r for r in caplog.records if r.name == "backend.api.access"]
    entry = json.loads(JsonFormatter().format(record))
    assert entry["status"] == 401 and entry["path"] == "/api/v1/vehicles" and entry["method"] == "GET"
    assert entry["query"] == "access_token=REDACTED&limit=5" and entry["token"] is None
    assert "adh_secretvalue" not in json.dumps(entry) and entry["duration_ms"] >= 0


def test_a_closed_zenoh_session_is_seen_on_the_real_transport() -> None:
    transport = ZenohTransport("peer", listen=[f"tcp/127.0.0.1:{free_port()}"])
    ingest = FakeIngest()
    ingest.transport = transport  # type: ignore[assignment]
    ingest.metrics.received(time.monotonic())
    try:
        assert ingest_problems(ingest, 300.0) == []
    finally:
        transport.close()
    assert ingest_problems(ingest, 300.0) == ["zenoh session closed"]
