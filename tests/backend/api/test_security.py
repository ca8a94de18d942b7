"""API security: tokens and scopes, open mode, headers, CORS, body size and rate limits."""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from backend.api.app import create_app
from backend.api.security.mode import AuthMode, is_loopback, resolve_auth_mode
from backend.api.security.rate_limit import RateLimiter
from backend.api.security.startup import access_notice
from backend.core.config import Settings
from backend.storage import migrate, tokens_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.tokens_store import Scope

from ..network.geometry import ORIGIN, feature, straight

LOCAL = ("127.0.0.1", 50000)
REMOTE = ("203.0.113.7", 50000)  # TEST-NET-3: a caller on another machine
NETWORK = {"type": "FeatureCollection", "features": [feature("NAJ2", straight(ORIGIN, 0.0, 1000.0), start_chainage_m=10_000.0)]}


def make_tokens(url: str) -> dict[str, str]:
    """A read, an admin, a revoked and an expired token in a migrated database: name → secret."""
    now = dt.datetime.now(dt.UTC)
    engine = make_engine(url)
    secrets: dict[str, str] = {}
    try:
        with transaction(session_factory(engine)) as session:
            for name, scope in (("reader", Scope.READ), ("admin", Scope.ADMIN), ("revoked", Scope.READ), ("old", Scope.READ)):
                secrets[name] = tokens_store.create(session, name, scope, now - dt.timedelta(days=2), 1.0 if name == "old" else None)[1]
            tokens_store.revoke(session, "revoked", now)
    finally:
        engine.dispose()
    return secrets


def bearer(secret: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {secret}"}


def settings_for(url: str, **overrides: Any) -> Settings:
    return Settings(database_url=url, **{"api_auth": "required", **overrides})


@pytest.fixture
def migrated(sqlite_url: str) -> str:
    migrate.upgrade(sqlite_url)
    return sqlite_url


@pytest.fixture
def secrets(migrated: str) -> dict[str, str]:
    return make_tokens(migrated)


@pytest.fixture
def client(migrated: str, secrets: dict[str, str]) -> Iterator[TestClient]:
    with TestClient(create_app(settings_for(migrated)), client=REMOTE) as test_client:
        yield test_client


# --- required mode: who may call what -------------------------------------------------------


def test_required_mode_refuses_missing_wrong_revoked_and_expired_tokens(client: TestClient, secrets: dict[str, str]) -> None:
    cases = {
        "missing_token": {},
        "invalid_token": bearer("adh_" + "x" * 43),
        "revoked_token": bearer(secrets["revoked"]),
        "expired_token": bearer(secrets["old"]),
    }
    for reason, headers in cases.items():
        response = client.get("/api/v1/network/segments", headers=headers)
        assert response.status_code == 401, (reason, response.text)
        assert response.json()["reason"] == reason
        assert response.headers["www-authenticate"].startswith("Bearer")
    # A bare secret without the scheme, and another scheme, are no credentials at all.
    assert client.get("/api/v1/vehicles", headers={"Authorization": secrets["reader"]}).json()["reason"] == "missing_token"
    assert client.get("/api/v1/vehicles", headers={"Authorization": f"Basic {secrets['reader']}"}).status_code == 401


def test_read_token_reads_every_get_route_but_cannot_change_anything(client: TestClient, secrets: dict[str, str]) -> None:
    headers = bearer(secrets["reader"])
    assert client.get("/api/v1/network/segments", headers=headers).status_code == 200
    assert client.get("/api/v1/vehicles", headers=headers).status_code == 200
    assert client.get("/api/v1/adhesion/daily", params={"date": "2026-11-02"}, headers=headers).status_code == 200
    refused = client.post("/api/v1/network/import", content=json.dumps(NETWORK), headers={**headers, "Content-Type": "application/json"})
    assert refused.status_code == 403 and refused.json()["reason"] == "insufficient_scope"
    assert client.get("/api/v1/tokens", headers=headers).status_code == 403  # admin prefix, even for a GET
    assert client.delete("/api/v1/tokens/admin", headers=headers).status_code == 403


def test_admin_token_imports_a_network_and_the_reader_sees_it(client: TestClient, secrets: dict[str, str]) -> None:
    admin = {**bearer(secrets["admin"]), "Content-Type": "application/geo+json"}
    response = client.post("/api/v1/network/import", content=json.dumps(NETWORK), headers=admin, params={"segment_length_m": 250})
    assert response.status_code == 200, response.text
    assert response.json()["lines_added"] == 1 and response.json()["segments_total"] == 4
    segments = client.get("/api/v1/network/segments", headers=bearer(secrets["reader"])).json()["features"]
    assert [f["id"] for f in segments][:2] == ["NAJ2:0010000-0010250", "NAJ2:0010250-0010500"]
    again = client.post("/api/v1/network/import", content=json.dumps(NETWORK), headers=admin, params={"segment_length_m": 250})
    assert again.json()["lines_unchanged"] == 1


def test_import_refuses_bad_documents_with_one_line_json_errors(client: TestClient, secrets: dict[str, str]) -> None:
    admin = bearer(secrets["admin"])
    as_form = client.post("/api/v1/network/import", content=b"type=x", headers={**admin, "Content-Type": "application/x-www-form-urlencoded"})
    assert as_form.status_code == 415 and "application/json" in as_form.json()["error"]
    broken = client.post("/api/v1/network/import", content=b"{not json", headers={**admin, "Content-Type": "application/json"})
    assert broken.status_code == 422 and "not valid JSON" in broken.json()["error"]
    empty = client.post("/api/v1/network/import", content=b'{"type": "FeatureCollection", "features": []}',
                        headers={**admin, "Content-Type": "application/json"})
    assert empty.status_code == 422 and "no features" in empty.json()["error"]


def test_admin_lists_and_revokes_tokens_and_a_revoked_token_stops_at_once(client: TestClient, secrets: dict[str, str]) -> None:
    admin = bearer(secrets["admin"])
    listed = client.get("/api/v1/tokens", headers=admin).json()["tokens"]
    assert {t["name"]: t["status"] for t in listed} == {"reader": "valid", "admin": "valid", "revoked": "revoked", "old": "expired"}
    assert all(secrets["reader"] not in json.dumps(t) for t in listed) and all("sha256" not in json.dumps(t) for t in listed)
    assert client.get("/api/v1/vehicles", headers=bearer(secrets["reader"])).status_code == 200
    assert client.delete("/api/v1/tokens/reader", headers=admin).json()["status"] == "revoked"
    assert client.get("/api/v1/vehicles", headers=bearer(secrets["reader"])).json()["reason"] == "revoked_token"
    assert client.delete("/api/v1/tokens/nobody", headers=admin).status_code == 404


def test_liveness_and_the_map_files_stay_open_and_ops_endpoints_follow_the_setting(migrated: str, secrets: dict[str, str]) -> None:
    with TestClient(create_app(settings_for(migrated)), client=REMOTE) as client:
        assert client.get("/healthz").status_code == 200
        assert client.get("/").status_code == 200 and "<html" in client.get("/").text
        assert client.get("/readyz").status_code in (200, 503)  # no ingest here; open to the probe either way
        assert client.get("/metrics").status_code == 200
    with TestClient(create_app(settings_for(migrated, metrics_public=False)), client=REMOTE) as client:
        assert client.get("/healthz").status_code == 200
        assert client.get("/metrics").status_code == 401 and client.get("/readyz").status_code == 401
        assert client.get("/metrics", headers=bearer(secrets["reader"])).status_code == 200


def test_event_streams_may_carry_the_token_in_the_query_and_nothing_else_may(client: TestClient, secrets: dict[str, str]) -> None:
    query = {"access_token": secrets["reader"]}
    # Any GET with Accept: text/event-stream takes it (the route answers; what it streams is not this test's business).
    via_query = client.get("/api/v1/vehicles", params=query, headers={"Accept": "text/event-stream"})
    assert via_query.status_code == 200
    assert client.get("/api/v1/vehicles", params=query).status_code == 401  # not an event stream: header only


def test_query_token_can_be_switched_off(migrated: str, secrets: dict[str, str]) -> None:
    with TestClient(create_app(settings_for(migrated, token_in_query=False)), client=REMOTE) as client:
        response = client.get("/api/v1/vehicles", params={"access_token": secrets["reader"]}, headers={"Accept": "text/event-stream"})
    assert response.status_code == 401


def test_tokens_on_postgresql_and_sqlite(database_url: str) -> None:
    migrate.upgrade(database_url)
    secrets = make_tokens(database_url)
    with TestClient(create_app(settings_for(database_url)), client=REMOTE) as client:
        assert client.get("/api/v1/vehicles", headers=bearer(secrets["reader"])).status_code == 200
        assert client.get("/api/v1/vehicles", headers=bearer(secrets["old"])).json()["reason"] == "expired_token"
        assert client.get("/api/v1/tokens", headers=bearer(secrets["reader"])).status_code == 403


def test_a_database_that_cannot_be_reached_is_a_503_not_a_500(tmp_path: Any) -> None:
    unreachable = "postgresql://postgres@127.0.0.1:1/nothing"  # port 1: connection refused at once
    with TestClient(create_app(settings_for(unreachable)), client=REMOTE, raise_server_exceptions=False) as client:
        response = client.get("/api/v1/vehicles", headers=bearer("adh_" + "y" * 43))
        assert response.status_code == 503 and "database" in response.json()["error"]
        metrics = client.get("/metrics").text
    assert "adhesion_api_database_errors_total 1" in metrics


# --- open mode (the local demo) ------------------------------------------------------------


def test_open_mode_reads_without_tokens_and_takes_changes_only_from_localhost(migrated: str) -> None:
    settings = Settings(database_url=migrated, api_auth="open")
    body = {"content": json.dumps(NETWORK), "headers": {"Content-Type": "application/json"}}
    with TestClient(create_app(settings), client=REMOTE) as remote:
        assert remote.get("/api/v1/network/segments").status_code == 200
        refused = remote.post("/api/v1/network/import", **body)
        assert refused.status_code == 403 and refused.json()["reason"] == "remote_change_in_open_mode"
    # A local caller that named the server by a non-loopback name (DNS rebinding) is refused too.
    with TestClient(create_app(settings), client=LOCAL, base_url="http://evil.example") as rebound:
        assert rebound.post("/api/v1/network/import", **body).status_code == 403
    with TestClient(create_app(settings), client=LOCAL, base_url="http://127.0.0.1:8000") as local:
        assert local.post("/api/v1/network/import", **body).status_code == 200


def test_auto_mode_is_open_only_on_loopback() -> None:
    auto = Settings(api_auth="auto")
    assert resolve_auth_mode(auto, "127.0.0.1") is AuthMode.OPEN
    assert resolve_auth_mode(auto, "::1") is AuthMode.OPEN
    assert resolve_auth_mode(auto, "localhost") is AuthMode.OPEN
    assert resolve_auth_mode(auto, None) is AuthMode.OPEN  # in-process: no socket
    assert resolve_auth_mode(auto, "0.0.0.0") is AuthMode.REQUIRED
    assert resolve_auth_mode(auto, "::") is AuthMode.REQUIRED
    assert resolve_auth_mode(auto, "10.1.2.3") is AuthMode.REQUIRED
    assert resolve_auth_mode(auto, "adhesion.example.net") is AuthMode.REQUIRED
    assert resolve_auth_mode(Settings(api_auth="required"), "127.0.0.1") is AuthMode.REQUIRED
    assert resolve_auth_mode(Settings(api_auth="open"), "0.0.0.0") is AuthMode.OPEN
    assert is_loopback("127.8.9.1") and not is_loopback("") and not is_loopback(None)


def test_serving_on_every_address_without_tokens_is_never_silent(migrated: str) -> None:
    engine = make_engine(migrated)
    try:
        mode = resolve_auth_mode(Settings(database_url=migrated), "0.0.0.0")
        assert mode is AuthMode.REQUIRED
        assert "none is active" in access_notice(mode, "0.0.0.0", engine)
        assert "warning: API OPEN" in access_notice(AuthMode.OPEN, "0.0.0.0", engine)
        make_tokens(migrated)
        assert "(2 active)" in access_notice(mode, "0.0.0.0", engine)  # reader and admin; revoked and expired do not count
    finally:
        engine.dispose()


# --- headers, CORS, sizes, rates ------------------------------------------------------------


def test_security_headers_on_data_refusals_and_files(client: TestClient, secrets: dict[str, str]) -> None:
    for response in (client.get("/api/v1/vehicles", headers=bearer(secrets["reader"])), client.get("/api/v1/vehicles"),
                     client.get("/"), client.get("/healthz")):
        csp = response.headers["content-security-policy"]
        assert "default-src 'self'" in csp and "frame-ancestors 'none'" in csp and "object-src 'none'" in csp
        assert response.headers["x-content-type-options"] == "nosniff"
        assert response.headers["referrer-policy"] == "no-referrer"
        assert response.headers["x-frame-options"] == "DENY"
    assert client.get("/api/v1/vehicles").headers["cache-control"] == "no-store"
    assert "strict-transport-security" not in client.get("/healthz").headers


def test_cors_preflight_only_for_configured_origins(migrated: str, secrets: dict[str, str]) -> None:
    preflight = {"Access-Control-Request-Method": "GET", "Access-Control-Request-Headers": "authorization"}
    with TestClient(create_app(settings_for(migrated, cors_origins="https://timetable.example")), client=REMOTE) as client:
        allowed = client.options("/api/v1/vehicles", headers={**preflight, "Origin": "https://timetable.example"})
        assert allowed.status_code == 200
        assert allowed.headers["access-control-allow-origin"] == "https://timetable.example"
        assert "authorization" in allowed.headers["access-control-allow-headers"].lower()
        other = client.options("/api/v1/vehicles", headers={**preflight, "Origin": "https://evil.example"})
        assert other.status_code == 400 and "origin" in other.json()["error"].lower()
        assert "access-control-allow-origin" not in other.headers
        simple = client.get("/api/v1/vehicles", headers={**bearer(secrets["reader"]), "Origin": "https://timetable.example"})
        assert simple.headers["access-control-allow-origin"] == "https://timetable.example"
    with TestClient(create_app(settings_for(migrated)), client=REMOTE) as client:  # no origins by default
        response = client.options("/api/v1/vehicles", headers={**preflight, "Origin": "https://timetable.example"})
        assert response.status_code >= 400 and "access-control-allow-origin" not in response.headers


def test_bodies_over_the_limit_get_413(migrated: str, secrets: dict[str, str]) -> None:
    settings = settings_for(migrated, max_body_bytes=1000, max_upload_bytes=5000)
    admin = {**bearer(secrets["admin"]), "Content-Type": "application/json"}
    with TestClient(create_app(settings), client=REMOTE) as client:
        declared = client.post("/api/v1/network/import", content=b" " * 6000, headers=admin)
        assert declared.status_code == 413 and declared.json()["limit_bytes"] == 5000

        def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it arrives
            for _ in range(6):
                yield b" " * 1000

        streamed = client.post("/api/v1/network/import", content=chunks(), headers=admin)
        assert streamed.status_code == 413, streamed.text
        other_route = client.request("GET", "/api/v1/vehicles", content=b"x" * 2000, headers=bearer(secrets["reader"]))
        assert other_route.status_code == 413 and other_route.json()["limit_bytes"] == 1000
        small = client.post("/api/v1/network/import", content=json.dumps(NETWORK), headers=admin)
        assert len(json.dumps(NETWORK)) < 5000 and small.status_code == 200


def test_rate_limit_answers_429_with_retry_after_per_token(migrated: str, secrets: dict[str, str]) -> None:
    settings = settings_for(migrated, rate_limit_per_minute=6.0, rate_limit_burst=3)
    with TestClient(create_app(settings), client=REMOTE) as client:
        statuses = [client.get("/api/v1/vehicles", headers=bearer(secrets["reader"])).status_code for _ in range(4)]
        assert statuses == [200, 200, 200, 429]
        limited = client.get("/api/v1/vehicles", headers=bearer(secrets["reader"]))
        assert limited.status_code == 429 and int(limited.headers["retry-after"]) in range(1, 11)
        assert "error" in limited.json()
        # Another token has its own bucket; guessing tokens is limited by IP.
        assert client.get("/api/v1/vehicles", headers=bearer(secrets["admin"])).status_code == 200
        guesses = [client.get("/api/v1/vehicles", headers=bearer(f"adh_guess{i}")).status_code for i in range(4)]
        assert guesses == [401, 401, 401, 429]


def test_open_mode_never_limits_the_local_demo_but_limits_remote_callers(migrated: str) -> None:
    settings = Settings(database_url=migrated, api_auth="open", rate_limit_per_minute=6.0, rate_limit_burst=2)
    with TestClient(create_app(settings), client=LOCAL) as local:
        assert {local.get("/api/v1/vehicles").status_code for _ in range(10)} == {200}
    with TestClient(create_app(settings), client=REMOTE) as remote:
        assert [remote.get("/api/v1/vehicles").status_code for _ in range(3)] == [200, 200, 429]


def test_rate_limiter_refills_at_the_configured_rate() -> None:
    now = [0.0]
    limiter = RateLimiter(per_minute=60.0, burst=2, clock=lambda: now[0])
    assert [limiter.acquire("a") for _ in range(2)] == [0.0, 0.0]
    assert limiter.acquire("a") == pytest.approx(1.0)  # one request per second
    now[0] = 0.5
    assert limiter.acquire("a") == pytest.approx(0.5)
    now[0] = 1.0
    assert limiter.acquire("a") == 0.0 and limiter.acquire("b") == 0.0
    assert RateLimiter(per_minute=0.0, burst=1).acquire("a") == 0.0  # 0: off


# --- at rest ---------------------------------------------------------------------------------


def test_secrets_are_not_in_the_database_only_their_digests(migrated: str) -> None:
    secrets = make_tokens(migrated)
    engine = make_engine(migrated)
    try:
        with engine.connect() as connection:
            rows = [tuple(r) for r in connection.execute(text("SELECT * FROM api_tokens"))]
    finally:
        engine.dispose()
    stored = json.dumps(rows, default=str)
    path = Path(migrated.removeprefix("sqlite:///"))
    raw = b"".join(f.read_bytes() for f in (path, path.with_name(path.name + "-wal")) if f.exists())  # WAL holds recent pages
    for secret in secrets.values():
        assert secret.startswith("adh_") and len(secret) >= 40
        assert secret not in stored and secret.encode() not in raw
        assert tokens_store.digest(secret) in stored


def test_the_api_docs_page_gets_the_policy_its_cdn_scripts_need(client: TestClient) -> None:
    docs = client.get("/docs")
    assert docs.status_code == 200 and "cdn.jsdelivr.net" in docs.text
    assert "https://cdn.jsdelivr.net" in docs.headers["content-security-policy"]
    assert "cdn.jsdelivr.net" not in client.get("/").headers["content-security-policy"]
