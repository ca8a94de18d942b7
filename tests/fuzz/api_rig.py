"""schemathesis against the OpenAPI schema of a real running API server, shared by the suite and the benchmark.

:func:`seeded_database` migrates a database and fills it the way production does (the demo
network imported, two simulated vehicles' frames through the live ingest path, so there are
estimates, passes and rollups to return); :func:`running_api` serves it with uvicorn on a free
loopback port (a real HTTP server, as ``adhesion serve`` runs it, without ingest);
:func:`fuzz_api` loads the schema from that server's ``/openapi.json`` and sends every
operation generated requests, valid (positive) and invalid (negative) per the schema.

Checks on every response: no 5xx (``not_a_server_error``), the body matches the documented
schema of its status (``response_schema_conformance``) and the content type is a documented one
(``content_type_conformance``). ``/api/v1/live`` is left out: it is a server-sent-event stream
that stays open for up to ``max_s`` seconds per request and has no JSON body to check.
"""

from __future__ import annotations

import collections
import datetime as dt
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources

import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import seed as seed_of
from schemathesis.checks import not_a_server_error
from schemathesis.generation import GenerationMode
from schemathesis.specs.openapi.checks import content_type_conformance, response_schema_conformance

from backend.api.app import create_app
from backend.core.config import Settings
from backend.network.files import read_network_file
from backend.storage import migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from tests.servers import serving

from .ingest_rig import run_stream
from .valid_frames import START_NS, simulated_payloads

EXCLUDED_PATHS = frozenset({"/api/v1/live"})  # the event stream (see the module docstring)
CHECKS = (not_a_server_error, response_schema_conformance, content_type_conformance)
STARTUP_TIMEOUT_S = 30.0


def seeded_database(url: str) -> int:
    """Migrate ``url`` and store the demo network and two vehicles' estimates; returns the passes stored."""
    migrate.upgrade(url)
    engine = make_engine(url)
    try:
        demo = read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines
        with transaction(session_factory(engine)) as session:
            network_store.import_lines(session, demo, 200.0, dt.datetime(2026, 10, 1, tzinfo=dt.UTC))
    finally:
        engine.dispose()
    vehicles = {"V1": simulated_payloads("V1", seconds=40.0, mu=0.3, seed=7),
                "V2": simulated_payloads("V2", seconds=40.0, mu=0.06, seed=8, dtype="i2", leading_end="B")}
    stored = run_stream(url, [(f"adhesion/v1/fuzz/{v}/imu", p) for v, ps in vehicles.items() for p in ps],
                        START_NS + 3600 * 1_000_000_000)
    return sum(len(p) for p in stored.passes.values())


@contextmanager
def running_api(url: str) -> Iterator[str]:
    """The base URL of uvicorn serving the API over ``url`` on a free loopback port; stopped on exit.

    Open mode (no tokens; loopback callers may also change things, so the admin operations are
    fuzzed too) and no rate limit: the fuzzer sends far more than the default burst of 120.
    """
    app = create_app(Settings(database_url=url, api_auth="open", rate_limit_per_minute=0.0))
    with serving(app, name="API server", startup_timeout_s=STARTUP_TIMEOUT_S) as (base_url, _):
        yield base_url


@dataclass
class ApiFuzzReport:
    """What the fuzzer sent and found."""

    operations: list[str] = field(default_factory=list)
    excluded: list[str] = field(default_factory=list)
    requests: collections.Counter[str] = field(default_factory=collections.Counter)  # per operation
    statuses: collections.Counter[int] = field(default_factory=collections.Counter)
    failures: dict[str, str] = field(default_factory=dict)  # "METHOD path (mode)" → first failure, one paragraph
    elapsed_s: float = 0.0

    @property
    def total_requests(self) -> int:
        return sum(self.requests.values())

    def summary(self) -> str:
        statuses = ", ".join(f"{s} ×{n}" for s, n in sorted(self.statuses.items()))
        return (f"{len(self.operations)} operations ({', '.join(self.excluded)} excluded), {self.total_requests} requests "
                f"in {self.elapsed_s:.1f} s, failures: {len(self.failures)}; statuses: {statuses}")


def _label(operation: schemathesis.APIOperation) -> str:
    return f"{operation.method.upper()} {operation.path}"


def fuzz_api(base_url: str, cases_per_operation: int, *, seed: int = 0) -> ApiFuzzReport:
    """Every operation of the live schema (except :data:`EXCLUDED_PATHS`), positive and negative cases.

    Parameters
    ----------
    base_url
        The running server (``http://127.0.0.1:PORT``); the schema is read from its ``/openapi.json``.
    cases_per_operation
        Hypothesis examples per operation and generation mode (each is one request).
    seed
        Hypothesis seed (the same requests for the same seed and schema).

    Returns
    -------
    ApiFuzzReport
        Failures are gathered per operation and mode, not raised.
    """
    schema = schemathesis.openapi.from_url(f"{base_url}/openapi.json")
    report = ApiFuzzReport()
    started = time.perf_counter()
    for result in schema.get_all_operations():
        operation = result.ok()
        if operation.path in EXCLUDED_PATHS:
            report.excluded.append(_label(operation))
            continue
        report.operations.append(_label(operation))
        # An operation without parameters or body has no invalid request to generate.
        modes = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE) if any(True for _ in operation.iter_parameters()) else (
            GenerationMode.POSITIVE,)
        for mode in modes:
            try:
                _fuzz_operation(operation, mode, base_url, cases_per_operation, seed, report)
            except (Exception, BaseExceptionGroup) as exc:  # noqa: BLE001 - every operation is tried; the failures are the report
                # (schemathesis raises a BaseExceptionGroup of its check failures)
                report.failures[f"{_label(operation)} ({mode.value})"] = f"{type(exc).__name__}: {exc}"[:3000]
    report.elapsed_s = time.perf_counter() - started
    return report


def _fuzz_operation(operation: schemathesis.APIOperation, mode: GenerationMode, base_url: str, cases: int, seed: int,
                    report: ApiFuzzReport) -> None:
    label = _label(operation)

    @seed_of(seed)
    @settings(max_examples=cases, deadline=None, database=None, print_blob=False, suppress_health_check=list(HealthCheck))
    @given(case=operation.as_strategy(generation_mode=mode))
    def run(case: schemathesis.Case) -> None:
        response = case.call(base_url=base_url, timeout=30)
        report.requests[label] += 1
        report.statuses[response.status_code] += 1
        case.validate_response(response, checks=list(CHECKS))

    run()
