"""The retry of a failed batch, in one process: transient failures are retried, data failures counted.

The fault tests on loopback (the other modules here) show the whole path; these pin the rules:
which failures are transient, that a batch is kept (not counted as failed) while the database is
locked and stored once it is free, that readiness says so meanwhile, and that a batch failing
for a data reason is counted once and not retried.
"""

from __future__ import annotations

import sqlite3
import threading
from zoneinfo import ZoneInfo

import psycopg
import pytest
from sqlalchemy import create_engine, event, select
from sqlalchemy import exc as sa_exc

from backend.api.routes.health import ingest_problems
from backend.codec import encode_frame, frame_key
from backend.ingest.service import IngestService
from backend.ingest.sink import IngestSink, transient_database_error
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.estimators import production_specs
from backend.storage import migrate
from backend.storage.db import normalise_url, session_factory
from backend.storage.models import FrameLedgerEntry, Vehicle
from backend.storage.segment_index import SegmentIndex
from backend.transport.memory import MemoryTransport

from ..backend.ingest.test_live_ingest import frame
from ..backend.transport.contract import wait_for


def _wrapped(orig: Exception, kind: type[sa_exc.DBAPIError] = sa_exc.OperationalError) -> sa_exc.DBAPIError:
    return kind("INSERT …", {}, orig)


@pytest.mark.parametrize(("error", "transient"), [
    pytest.param(_wrapped(sqlite3.OperationalError("database is locked")), True, id="sqlite-locked"),
    pytest.param(_wrapped(sqlite3.OperationalError("unable to open database file")), True, id="sqlite-unopenable"),
    pytest.param(_wrapped(psycopg.errors.DeadlockDetected("deadlock detected")), True, id="pg-deadlock"),
    pytest.param(_wrapped(psycopg.errors.SerializationFailure("could not serialize access")), True, id="pg-serialization"),
    pytest.param(_wrapped(psycopg.OperationalError("connection refused")), True, id="pg-refused"),
    pytest.param(_wrapped(psycopg.errors.AdminShutdown("terminating connection")), True, id="pg-shutdown"),
    pytest.param(_wrapped(psycopg.InterfaceError("the connection is closed"), sa_exc.InterfaceError), True, id="pg-closed"),
    pytest.param(sa_exc.DisconnectionError("pool: stale connection"), True, id="disconnection"),
    pytest.param(_wrapped(sqlite3.OperationalError("no such table: vehicles")), False, id="sqlite-schema"),
    pytest.param(_wrapped(sqlite3.IntegrityError("UNIQUE constraint failed"), sa_exc.IntegrityError), False, id="sqlite-integrity"),
    pytest.param(_wrapped(psycopg.errors.NumericValueOutOfRange("out of range"), sa_exc.DataError), False, id="pg-data"),
    pytest.param(_wrapped(sqlite3.InterfaceError("Error binding parameter 1"), sa_exc.InterfaceError), False, id="sqlite-binding"),
    pytest.param(ValueError("estimator could not digest this frame"), False, id="estimator"),
])
def test_transient_failures_are_told_from_data_failures(error: BaseException, transient: bool) -> None:
    assert transient_database_error(error) is transient


def test_a_transient_cause_behind_another_error_counts() -> None:
    try:
        try:
            raise _wrapped(psycopg.OperationalError("server closed the connection unexpectedly"))
        except sa_exc.OperationalError as first:
            raise RuntimeError("rollback failed") from first
    except RuntimeError as error:
        assert transient_database_error(error)


def _sink(url: str, busy_timeout_s: float) -> tuple[IngestSink, object]:
    engine = create_engine(normalise_url(url), connect_args={"timeout": busy_timeout_s})
    sessions = session_factory(engine)
    with sessions() as session:
        segments = SegmentIndex.load(session)
    sink = IngestSink(sessions, matcher=None, segments=segments, calibrations=Calibrations(), specs=production_specs(),
                      zone=ZoneInfo("Europe/London"), low_threshold=0.09)
    return sink, engine


def test_a_batch_is_kept_and_retried_while_sqlite_is_locked_then_stored_once(sqlite_url: str) -> None:
    migrate.upgrade(sqlite_url)
    sink, engine = _sink(sqlite_url, busy_timeout_s=0.2)  # fail fast on the lock: the retry is what is tested
    transport = MemoryTransport()
    service = IngestService(transport, sink, batch_interval_s=0.05)
    other = sqlite3.connect(sqlite_url.removeprefix("sqlite:///"), isolation_level=None)
    service.start()
    try:
        other.execute("BEGIN EXCLUSIVE")
        key = frame_key("chiltern", "168001")
        for seq in range(5):
            transport.publish(key, encode_frame(frame(seq)))
        assert wait_for(lambda: service.batch_retries >= 2, 20.0), "the locked batch was not retried"
        problem = service.storage_problem()
        assert problem is not None and "database is locked" in problem
        assert problem in ingest_problems(service, 300.0)  # /readyz: degraded, with the reason
        assert service.metrics.batch_failures == 0 and service.metrics.frames_accepted == 0
        other.execute("ROLLBACK")
        assert wait_for(lambda: service.metrics.frames_accepted == 5, 20.0)
        assert service.storage_problem() is None and ingest_problems(service, 300.0) == []
    finally:
        other.close()
        service.stop()
        transport.close()
    text = service.metrics.prometheus()
    assert f"adhesion_batch_retries_total {service.batch_retries}" in text and "adhesion_storage_outages_total 1" in text
    assert service.metrics.batch_failures == 0 and service.metrics.frames_failed == 0
    with session_factory(engine)() as session:  # type: ignore[arg-type]
        assert len(session.scalars(select(FrameLedgerEntry)).all()) == 5
        assert session.scalars(select(Vehicle)).one().frames_accepted == 5  # counted once over the retries
    engine.dispose()  # type: ignore[attr-defined]


def test_a_transient_failure_in_one_vehicle_fails_the_whole_batch_for_a_retry(sqlite_url: str) -> None:
    """Not that vehicle's frames counted as failed (a deadlock victim's savepoint is no place to go on)."""
    migrate.upgrade(sqlite_url)
    sink, engine = _sink(sqlite_url, busy_timeout_s=5.0)
    sink.process([frame(0, vehicle="A"), frame(0, vehicle="B")])
    calls = {"n": 0}

    def locked_once(connection, cursor, statement, parameters, context, executemany):  # type: ignore[no-untyped-def]
        if "vehicle_boots" in statement and calls["n"] == 0:
            calls["n"] += 1
            raise sqlite3.OperationalError("database is locked")  # wrapped by SQLAlchemy like the driver's own

    event.listen(engine, "before_cursor_execute", locked_once)
    try:
        with pytest.raises(sa_exc.DBAPIError) as raised:
            sink.process([frame(1, vehicle="A"), frame(1, vehicle="B")])
        assert transient_database_error(raised.value)
        assert sink._vehicles == {}  # noqa: SLF001 - every vehicle of the batch: its state ran ahead
        result = sink.process([frame(1, vehicle="A"), frame(1, vehicle="B")])  # the retry
    finally:
        event.remove(engine, "before_cursor_execute", locked_once)
    assert (result.accepted, result.duplicate, result.failed) == (2, 0, {})
    with session_factory(engine)() as session:  # type: ignore[arg-type]
        assert {v.vehicle_id: v.frames_accepted for v in session.scalars(select(Vehicle))} == {"A": 2, "B": 2}
    engine.dispose()  # type: ignore[attr-defined]


class _DataFailureSink:
    def __init__(self) -> None:
        self.calls = 0
        self.called = threading.Event()

    def process(self, frames, rejections=()):  # type: ignore[no-untyped-def]
        self.calls += 1
        self.called.set()
        raise ValueError("a value the database refuses")

    def flush(self, vehicle=None) -> int:  # type: ignore[no-untyped-def]
        return 0

    def close(self) -> None:  # the service closes its sink when it stops
        pass

    def forget(self, vehicle) -> None:  # type: ignore[no-untyped-def]
        pass


def test_a_batch_failing_for_a_data_reason_is_counted_once_and_not_retried() -> None:
    transport = MemoryTransport()
    sink = _DataFailureSink()
    service = IngestService(transport, sink, batch_interval_s=0.05)  # type: ignore[arg-type]
    service.start()
    try:
        transport.publish(frame_key("chiltern", "168001"), encode_frame(frame(0)))
        assert sink.called.wait(5)
        assert wait_for(lambda: service.metrics.batch_failures == 1, 5.0)
    finally:
        service.stop()
        transport.close()
    assert sink.calls == 1 and service.batch_retries == 0 and service.metrics.frames_failed == 1
    assert service.storage_problem() is None
