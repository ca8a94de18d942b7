"""The refusal table of docs/security.md: attack and misuse requests against a configured server.

Run as a test it checks every outcome and that ``/metrics`` counted each refusal; run as a script
(``.venv/bin/python -m tests.backend.api.test_security_report``) it prints the table.
"""

from __future__ import annotations

import json
import re
import sys
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.core.config import Settings
from backend.storage import migrate

from .test_security import LOCAL, NETWORK, REMOTE, bearer, make_tokens

JSON = {"Content-Type": "application/json"}


@dataclass(frozen=True)
class Case:
    what: str
    expected: int
    send: Callable[[TestClient, dict[str, str]], Any]
    server: str = "required"  # which app answers: required, open, limited, metrics_private


def _chunks() -> Iterator[bytes]:
    for _ in range(70):
        yield b" " * 1024


CASES = [
    Case("no token", 401, lambda c, s: c.get("/api/v1/network/segments")),
    Case("made-up token", 401, lambda c, s: c.get("/api/v1/network/segments", headers=bearer("adh_" + "A" * 43))),
    Case("token without the Bearer scheme", 401, lambda c, s: c.get("/api/v1/vehicles", headers={"Authorization": s["reader"]})),
    Case("revoked token", 401, lambda c, s: c.get("/api/v1/vehicles", headers=bearer(s["revoked"]))),
    Case("expired token", 401, lambda c, s: c.get("/api/v1/vehicles", headers=bearer(s["old"]))),
    Case("token in the query of a plain GET", 401, lambda c, s: c.get("/api/v1/vehicles", params={"access_token": s["reader"]})),
    Case("read token imports a network", 403,
         lambda c, s: c.post("/api/v1/network/import", content=json.dumps(NETWORK), headers={**bearer(s["reader"]), **JSON})),
    Case("read token lists tokens", 403, lambda c, s: c.get("/api/v1/tokens", headers=bearer(s["reader"]))),
    Case("read token revokes a token", 403, lambda c, s: c.delete("/api/v1/tokens/admin", headers=bearer(s["reader"]))),
    Case("metrics without a token (ADHESION_METRICS_PUBLIC=false)", 401, lambda c, s: c.get("/metrics"), "metrics_private"),
    Case("import as a form post (CSRF shape)", 415,
         lambda c, s: c.post("/api/v1/network/import", content=b"a=b",
                             headers={**bearer(s["admin"]), "Content-Type": "application/x-www-form-urlencoded"})),
    Case("upload over ADHESION_MAX_UPLOAD_BYTES (declared)", 413,
         lambda c, s: c.post("/api/v1/network/import", content=b" " * 70_000, headers={**bearer(s["admin"]), **JSON})),
    Case("upload over the limit, chunked (no Content-Length)", 413,
         lambda c, s: c.post("/api/v1/network/import", content=_chunks(), headers={**bearer(s["admin"]), **JSON})),
    Case("body on a GET over ADHESION_MAX_BODY_BYTES", 413,
         lambda c, s: c.request("GET", "/api/v1/vehicles", content=b"x" * 5000, headers=bearer(s["reader"]))),
    Case("CORS preflight from an origin not configured", 400,
         lambda c, s: c.options("/api/v1/vehicles", headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "GET"})),
    Case("open mode: a change from another machine", 403,
         lambda c, s: c.post("/api/v1/network/import", content=json.dumps(NETWORK), headers=JSON), "open"),
    Case("open mode: a change through a rebound DNS name", 403,
         lambda c, s: c.post("/api/v1/network/import", content=json.dumps(NETWORK), headers={**JSON, "Host": "evil.example"}), "open_local"),
    *[Case(f"burst of 5 with one token, request {i + 1} (burst 3)", 200 if i < 3 else 429,
           lambda c, s: c.get("/api/v1/vehicles", headers=bearer(s["reader"])), "limited") for i in range(5)],
    *[Case(f"5 token guesses from one IP, guess {i + 1} (burst 3)", 401 if i < 3 else 429,
           lambda c, s, i=i: c.get("/api/v1/vehicles", headers=bearer(f"adh_guess{i}")), "limited") for i in range(5)],
    # Allowed, for contrast: the table shows what still works.
    Case("read token reads", 200, lambda c, s: c.get("/api/v1/network/segments", headers=bearer(s["reader"]))),
    Case("admin token imports", 200,
         lambda c, s: c.post("/api/v1/network/import", content=json.dumps(NETWORK), headers={**bearer(s["admin"]), **JSON})),
    Case("liveness without a token", 200, lambda c, s: c.get("/healthz")),
    Case("CORS preflight from the configured origin", 200,
         lambda c, s: c.options("/api/v1/vehicles", headers={"Origin": "https://timetable.example", "Access-Control-Request-Method": "GET"})),
]


def run_cases(url: str) -> tuple[list[tuple[Case, Any]], Counter[str]]:
    """Every case against its server; returns the responses and the refusals each server's /metrics counted."""
    secrets = make_tokens(url)
    common = {"database_url": url, "max_body_bytes": 4096, "max_upload_bytes": 65536, "cors_origins": "https://timetable.example"}
    servers = {
        "required": (Settings(**common, api_auth="required"), REMOTE, "http://testserver"),
        "open": (Settings(**common, api_auth="open"), REMOTE, "http://testserver"),
        "open_local": (Settings(**common, api_auth="open"), LOCAL, "http://127.0.0.1:8000"),
        "limited": (Settings(**common, api_auth="required", rate_limit_per_minute=6.0, rate_limit_burst=3), REMOTE, "http://testserver"),
        "metrics_private": (Settings(**common, api_auth="required", metrics_public=False), REMOTE, "http://testserver"),
    }
    results: list[tuple[Case, Any]] = []
    counted: Counter[str] = Counter()
    for name, (settings, peer, base_url) in servers.items():
        with TestClient(create_app(settings), client=peer, base_url=base_url) as client:
            results += [(case, case.send(client, secrets)) for case in CASES if case.server == name]
            metrics = client.get("/metrics", headers=bearer(secrets["reader"])).text
        for reason, count in re.findall(r'adhesion_api_refused_total\{reason="(\w+)"\} (\d+)', metrics):
            counted[reason] += int(count)
    return results, counted


def test_every_misuse_is_refused_with_json_and_counted(sqlite_url: str) -> None:
    migrate.upgrade(sqlite_url)
    results, counted = run_cases(sqlite_url)
    for case, response in results:
        assert response.status_code == case.expected, (case.what, response.status_code, response.text)
        assert response.status_code < 500
        if response.status_code >= 400:
            assert "error" in response.json(), case.what
    middleware_refusals = sum(1 for _, r in results if r.status_code in (413, 429) or (r.status_code in (401, 403) and "reason" in r.json()))
    assert sum(counted.values()) == middleware_refusals  # the CORS 400 and the 415 are not the middleware's


def main() -> int:
    with tempfile.TemporaryDirectory() as folder:
        url = f"sqlite:///{Path(folder) / 'report.db'}"
        migrate.upgrade(url)
        results, counted = run_cases(url)
    refused = [(c, r) for c, r in results if r.status_code >= 400]
    print("| request | status | error |")
    print("|---|---|---|")
    for case, response in results:
        error = response.json().get("reason") or response.json().get("error", "") if response.status_code >= 400 else "(allowed)"
        print(f"| {case.what} | {response.status_code} | {error} |")
    by_status = Counter(r.status_code for _, r in refused)
    print()
    print(f"{len(results)} requests, {len(refused)} refused: " + ", ".join(f"{n} × {s}" for s, n in sorted(by_status.items())))
    print("counted in /metrics (adhesion_api_refused_total): " + ", ".join(f"{k} {v}" for k, v in sorted(counted.items()) if v))
    wrong = [c.what for c, r in results if r.status_code != c.expected]
    print("all as expected" if not wrong else f"UNEXPECTED: {wrong}")
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
