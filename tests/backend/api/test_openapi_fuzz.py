"""schemathesis against the OpenAPI schema of a real running server: no 500, no schema violation.

The server is uvicorn on a free loopback port over a SQLite database holding the demo network
and two simulated vehicles' estimates, passes and rollups (stored by the live ingest path), so
the generated requests reach real rows as well as empty results (tests/fuzz/api_rig.py). Every
operation except the ``/api/v1/live`` event stream gets a few valid and a few invalid requests
here, to keep the suite fast; ``tests/bench/bench_fuzz.py --api-cases N`` runs the same with
many more (the figures in docs/robustness.md). The schemathesis pytest plugin does not load
under this project's strict pytest, so the rig drives Hypothesis directly.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.api_rig import EXCLUDED_PATHS, fuzz_api, running_api, seeded_database

CASES_PER_OPERATION = 8  # per generation mode (valid, invalid)


@pytest.fixture(scope="module")
def base_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    url = f"sqlite:///{Path(tmp_path_factory.mktemp('openapi')) / 'adhesion.db'}"
    assert seeded_database(url) > 0, "the fixture must hold passes for the endpoints to return"
    with running_api(url) as base:
        yield base


def test_every_operation_meets_its_schema(base_url: str) -> None:
    report = fuzz_api(base_url, CASES_PER_OPERATION)
    print(f"openapi fuzz: {report.summary()}")  # pytest -s shows it
    assert not report.failures, "\n\n".join(f"{k}: {v}" for k, v in report.failures.items())
    assert report.excluded == [f"GET {p}" for p in sorted(EXCLUDED_PATHS)]
    # The schema is the one served: all the contract's endpoints are in it, and each was called.
    assert {"GET /api/v1/network/segments", "GET /api/v1/adhesion/daily", "GET /api/v1/observations", "GET /api/v1/vehicles",
            "POST /api/v1/network/import"} <= set(report.operations), report.operations
    assert all(report.requests[op] >= 1 for op in report.operations), report.requests
    assert not [s for s in report.statuses if s >= 500], report.statuses
    assert 200 in report.statuses and any(400 <= s < 500 for s in report.statuses), report.statuses


def _post_network(base_url: str, body: bytes) -> tuple[int, dict]:  # type: ignore[type-arg]
    """``(status, JSON body)`` of a network upload."""
    request = urllib.request.Request(f"{base_url}/api/v1/network/import", data=body, method="POST",
                                     headers={"content-type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as error:
        with error:
            return error.code, json.loads(error.read())


def test_deeply_nested_network_body_is_a_422(base_url: str) -> None:
    """Found here: ``json.loads`` recursed past the stack on a 200 kB body and the route answered 500."""
    status, body = _post_network(base_url, b"[" * 100_000 + b"]" * 100_000)
    assert status == 422, body
    assert "nested too deeply" in body["error"]


@pytest.mark.parametrize("day", ["0001-01-01", "0005-03-07", "0004-02-29", "9999-12-31"])
def test_daily_map_at_the_ends_of_the_calendar(base_url: str, day: str) -> None:
    """Found here: the worse-than-usual baseline looked for year 0 (``date=0005-03-07``) and answered 500."""
    with urllib.request.urlopen(f"{base_url}/api/v1/map/daily?date={day}&hour=0", timeout=30) as response:
        assert response.status == 200
        assert json.loads(response.read())["date"] == day


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(
        ["type", "features", "geometry", "coordinates", "properties", "line_id", "ELR", "WAYMARK_VA", "start_chainage_m"]),
        inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=40, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(document=st.fixed_dictionaries({"type": st.just("FeatureCollection"), "features": st.lists(_json, max_size=3)}) | _json)
def test_any_json_network_body_is_refused_or_imported(base_url: str, document: object) -> None:
    """The upload the schema cannot describe (a raw GeoJSON body): any JSON gets a 200 or a 4xx with an error."""
    status, body = _post_network(base_url, json.dumps(document).encode())
    assert status == 200 or (400 <= status < 500 and body["error"]), (status, body)
