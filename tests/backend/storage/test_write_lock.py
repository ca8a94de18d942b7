"""SQLite writers wait for each other's write lock by trying every millisecond, not by SQLite's sleeps.

:func:`backend.storage.db.begin_write` takes the lock with SQLite's busy handler off and its own
short tries; the clock and the sleep are injected, so these tests count tries instead of timing
them. The engine path (:func:`sqlite_writers_take_turns`) is checked against a real second
connection that holds the lock.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import text

from backend.ingest.metrics import IngestMetrics, sqlite_write_lock_lines
from backend.storage import db


def connect(path: Path) -> sqlite3.Connection:
    connection = sqlite3.connect(path, timeout=db.BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False)
    connection.execute("PRAGMA journal_mode=WAL")
    return connection


@pytest.fixture
def two_connections(tmp_path: Path):
    path = tmp_path / "lock.db"
    holder, writer = connect(path), connect(path)
    holder.execute("CREATE TABLE t (x INTEGER)")
    yield holder, writer
    holder.close()
    writer.close()


def busy_timeout_ms(connection: sqlite3.Connection) -> int:
    return int(connection.execute("PRAGMA busy_timeout").fetchone()[0])


def test_the_lock_is_taken_at_the_first_try_after_the_holder_commits(two_connections) -> None:
    holder, writer = two_connections
    holder.execute("BEGIN IMMEDIATE")
    sleeps: list[float] = []
    now = [100.0]
    waits = db.WriteLockWaits()

    def sleep(seconds: float) -> None:
        sleeps.append(seconds)
        now[0] += seconds
        if len(sleeps) == 3:
            holder.execute("COMMIT")

    db.begin_write(writer, lambda: pytest.fail("the last try is for the timeout"), sleep=sleep, clock=lambda: now[0], waits=waits)
    assert sleeps == [db.WRITE_LOCK_POLL_S] * 3
    assert writer.in_transaction
    assert (waits.waits, waits.seconds) == (1, pytest.approx(3 * db.WRITE_LOCK_POLL_S))
    writer.execute("INSERT INTO t VALUES (1)")  # the write lock is ours: the holder cannot take it now
    with pytest.raises(sqlite3.OperationalError, match="database is locked"):
        holder.execute("PRAGMA busy_timeout=0")
        holder.execute("BEGIN IMMEDIATE")
    writer.execute("COMMIT")
    assert busy_timeout_ms(writer) == round(db.BUSY_TIMEOUT_S * 1000)


def test_a_free_lock_is_taken_at_once_and_not_counted_as_a_wait(two_connections) -> None:
    _, writer = two_connections
    waits = db.WriteLockWaits()
    db.begin_write(writer, lambda: pytest.fail("no last try"), sleep=lambda s: pytest.fail("no waiting"), waits=waits)
    assert writer.in_transaction
    assert (waits.waits, waits.seconds) == (0, 0.0)
    writer.execute("ROLLBACK")


def test_after_the_timeout_the_callers_statement_is_the_last_try(two_connections) -> None:
    holder, writer = two_connections
    holder.execute("BEGIN IMMEDIATE")
    now = [0.0]
    tries: list[str] = []

    def sleep(seconds: float) -> None:
        now[0] += seconds

    def last_try() -> None:
        tries.append("last")
        writer.execute("BEGIN IMMEDIATE")  # still held: SQLite's own error, at once (busy timeout 0)

    waits = db.WriteLockWaits()
    with pytest.raises(sqlite3.OperationalError, match="database is locked"):
        db.begin_write(writer, last_try, timeout_s=0.012, poll_s=0.001, clock=lambda: now[0], sleep=sleep, waits=waits)
    assert tries == ["last"]
    assert waits.waits == 1 and waits.seconds == pytest.approx(now[0])  # a wait that gave up counts too
    assert 0.012 <= now[0] <= 0.0135  # tried for the whole timeout, then stopped
    assert not writer.in_transaction
    assert busy_timeout_ms(writer) == round(db.BUSY_TIMEOUT_S * 1000)  # the connection's own, restored
    holder.execute("COMMIT")


def test_an_error_other_than_busy_goes_to_the_last_try_at_once(two_connections) -> None:
    _, writer = two_connections
    writer.execute("BEGIN")  # a transaction inside a transaction: not a lock to wait for
    tries: list[str] = []
    waits = db.WriteLockWaits()
    db.begin_write(writer, lambda: tries.append("last"), sleep=lambda s: pytest.fail("no waiting for a non-busy error"), waits=waits)
    assert tries == ["last"]
    assert waits.waits == 0
    writer.execute("ROLLBACK")


def test_a_worker_engine_waits_for_another_connections_write_lock(tmp_path: Path) -> None:
    path = tmp_path / "engine.db"
    engine = db.make_engine(f"sqlite:///{path}")
    db.sqlite_writers_take_turns(engine)
    holder = connect(path)
    holder.execute("CREATE TABLE t (x INTEGER)")
    holder.execute("BEGIN IMMEDIATE")
    writing = threading.Event()

    def release_later() -> None:
        writing.wait()
        time.sleep(0.5)  # the writer is trying by then (it begins right after the event; 0.5 s of margin on a busy machine)
        holder.execute("INSERT INTO t VALUES (1)")
        holder.execute("COMMIT")

    releaser = threading.Thread(target=release_later)
    releaser.start()
    waits_before = db.SQLITE_WRITE_LOCK_WAITS.waits
    try:
        writing.set()
        with engine.begin() as connection:
            connection.execute(text("INSERT INTO t VALUES (2)"))
            raw = connection.connection.dbapi_connection
            assert busy_timeout_ms(raw) == round(db.BUSY_TIMEOUT_S * 1000)
    finally:
        releaser.join()
        holder.close()
    assert db.SQLITE_WRITE_LOCK_WAITS.waits == waits_before + 1  # it found the lock held, and waited
    with engine.connect() as connection:  # its row after the holder's: it began once the holder had committed
        assert list(connection.execute(text("SELECT x FROM t ORDER BY rowid")).scalars()) == [1, 2]
    engine.dispose()


def test_metrics_report_the_waits() -> None:
    waits = db.WriteLockWaits()
    waits.add(0.25)
    waits.add(0.5)
    assert sqlite_write_lock_lines(waits)[2::3] == ["adhesion_sqlite_write_lock_waits_total 2",
                                                    "adhesion_sqlite_write_lock_wait_seconds_total 0.750000"]
    text = IngestMetrics().prometheus()  # the process's own counts
    assert f"adhesion_sqlite_write_lock_waits_total {db.SQLITE_WRITE_LOCK_WAITS.waits}\n" in text


def test_a_broken_connection_raises_the_callers_error_not_the_drivers(two_connections) -> None:
    _, writer = two_connections
    writer.close()

    class Wrapped(Exception):
        pass

    def last_try() -> None:
        raise Wrapped("as SQLAlchemy's own statement would raise it")

    with pytest.raises(Wrapped):
        db.begin_write(writer, last_try, sleep=lambda s: pytest.fail("no waiting on a broken connection"))


def test_a_connections_own_busy_timeout_is_kept(tmp_path: Path) -> None:
    connection = sqlite3.connect(tmp_path / "own.db", timeout=2.5, isolation_level=None)
    db.begin_write(connection, lambda: pytest.fail("no last try"))
    assert connection.in_transaction and busy_timeout_ms(connection) == 2500
    connection.rollback()
    connection.close()
