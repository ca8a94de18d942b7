"""Engines and sessions for the configured database (SQLite embedded, PostgreSQL at scale)."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import Session, sessionmaker


class DatabaseUrlError(ValueError):
    """A database URL this project cannot use."""


#: The oldest SQLite the write path runs on: its key look-ups read JSON with ``->>`` (3.38,
#: backend/storage/key_sets.py). Python's own module links whatever the system has.
MIN_SQLITE_VERSION = (3, 38, 0)
#: How long an SQLite statement waits for another connection's lock before "database is locked" [s].
BUSY_TIMEOUT_S = 30.0
#: How often a writer waiting for SQLite's write lock tries again [s] (:func:`begin_write`).
WRITE_LOCK_POLL_S = 0.001


def normalise_url(url: str) -> str:
    """Choose the driver: ``postgresql://`` → psycopg 3; ``sqlite:///PATH`` unchanged."""
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise DatabaseUrlError(f"not a database URL: {url!r}") from None
    backend = parsed.get_backend_name()
    if backend in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    elif backend != "sqlite":
        raise DatabaseUrlError(f"unsupported database {backend!r}: use sqlite:///PATH or postgresql://USER@HOST/DB")
    return parsed.render_as_string(hide_password=False)


@dataclass
class WriteLockWaits:
    """How often, and how long, this process's SQLite writers waited for another connection's write lock.

    A worker that waits a large share of its time should move to PostgreSQL, whose writers do
    not take turns (docs/scale_out.md); ``/metrics`` shows these counts
    (``adhesion_sqlite_write_lock_*``).
    """

    waits: int = 0  # transactions whose first try found the lock held
    seconds: float = 0.0  # time those spent waiting
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def add(self, seconds: float) -> None:
        with self._lock:
            self.waits += 1
            self.seconds += seconds


#: Every SQLite write transaction of this process that had to wait (:func:`begin_write`).
SQLITE_WRITE_LOCK_WAITS = WriteLockWaits()


def make_engine(url: str) -> Engine:
    """An engine with the settings this service relies on.

    SQLite gets WAL (readers do not block the ingest writer), enforced foreign keys, and a busy
    timeout so concurrent writers wait instead of failing at once.
    """
    url = normalise_url(url)
    if url.startswith("sqlite"):
        if sqlite3.sqlite_version_info < MIN_SQLITE_VERSION:
            raise DatabaseUrlError(f"SQLite {sqlite3.sqlite_version} is too old: this service needs "
                                   f"{'.'.join(map(str, MIN_SQLITE_VERSION))} or newer (or use PostgreSQL)")
        engine = create_engine(url, connect_args={"timeout": BUSY_TIMEOUT_S})
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(url, pool_pre_ping=True)


def _sqlite_pragmas(dbapi_connection, _record) -> None:  # type: ignore[no-untyped-def]
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.close()


def session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def transaction(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose work is committed on success and rolled back on any error."""
    with factory() as session, session.begin():
        yield session


def sqlite_writers_take_turns(engine: Engine) -> None:
    """On SQLite, begin every transaction of ``engine`` with ``BEGIN IMMEDIATE``.

    A batch reads (vehicle row, ledger ranges) before it writes. Under the driver's default
    deferred transactions, a second process that committed in between makes the first one's
    write fail at once with "database is locked" (its read snapshot is stale; the busy timeout
    does not apply), and the batch's frames are lost. Taking the write lock at BEGIN makes
    workers wait their turn (up to the busy timeout) instead. Call it right after creating the
    engine of an ingest process that shares its SQLite file with another writer.
    """
    if engine.dialect.name != "sqlite":
        return

    @event.listens_for(engine, "connect")
    def _driver_leaves_transactions_to_us(dbapi_connection, _record) -> None:  # type: ignore[no-untyped-def]
        dbapi_connection.isolation_level = None

    @event.listens_for(engine, "begin")
    def _begin_immediate(connection) -> None:  # type: ignore[no-untyped-def]
        if connection.get_execution_options().get(READ_ONLY_OPTION, False):
            connection.exec_driver_sql("BEGIN")
        else:
            begin_write(connection.connection.dbapi_connection, lambda: connection.exec_driver_sql("BEGIN IMMEDIATE"))


def begin_write(dbapi_connection: sqlite3.Connection, last_try: Callable[[], object], *,
                timeout_s: float = BUSY_TIMEOUT_S, poll_s: float = WRITE_LOCK_POLL_S,
                clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                waits: WriteLockWaits = SQLITE_WRITE_LOCK_WAITS) -> None:
    """``BEGIN IMMEDIATE`` on ``dbapi_connection``, trying every ``poll_s`` while another connection writes.

    SQLite's own busy handler sleeps 1, 2, 5, 10, 15, 20, 25, 25, 25, 50, 50 and then 100 ms
    between tries, without being woken when the lock is released: a writer that held the lock
    for 12 ms kept the next one waiting 19 ms, for 60 ms 80 ms (measured here, SQLite 3.40).
    Ingest workers that share one file take turns at that lock several times a second, and the
    sleeps added to every wait (live, 95 ms a wait against 16 ms with this; docs/load_test.md).
    Here the handler is off while the lock is tried (``PRAGMA busy_timeout=0``), and a failed try
    costs a system call.

    After ``timeout_s``, and at once on any error that is not "busy" (a broken connection, say),
    the last try is ``last_try``: the caller's own statement through SQLAlchemy, so that what
    fails raises the error it raised before (wrapped, the connection invalidated where it is
    dead), not a bare driver error. The connection's busy timeout is then restored for the
    transaction's own statements. A transaction whose tries found the lock held is counted in
    ``waits``, with the time until it began (or gave up). A first try that succeeds bypasses
    SQLAlchemy's statement log.
    """
    try:
        previous_ms = int(dbapi_connection.execute("PRAGMA busy_timeout").fetchone()[0])
        dbapi_connection.execute("PRAGMA busy_timeout=0")
    except sqlite3.Error:
        last_try()
        return
    start = clock()
    busy = began = False
    try:
        while clock() < start + timeout_s:
            try:
                dbapi_connection.execute("BEGIN IMMEDIATE")
                began = True
                return
            except sqlite3.Error as error:
                if getattr(error, "sqlite_errorcode", 0) & 0xFF != sqlite3.SQLITE_BUSY:
                    break
                busy = True
            sleep(poll_s)
        last_try()
        began = True
    finally:
        if busy:
            waits.add(clock() - start)
        try:
            dbapi_connection.execute(f"PRAGMA busy_timeout={previous_ms}")
        except sqlite3.Error:
            if began:  # SQLAlchemy would see this begin fail with the transaction open
                with suppress(sqlite3.Error):
                    dbapi_connection.rollback()
                raise
            # otherwise an error is already on its way out: that is the one to report


READ_ONLY_OPTION = "adhesion_read_only"


def read_session_factory(sessions: sessionmaker[Session]) -> sessionmaker[Session]:
    """Sessions on the same engine for work that only reads.

    Under :func:`sqlite_writers_take_turns` they begin a deferred transaction, so reading does
    not wait for (or block) another process's write; elsewhere they are ordinary sessions.
    """
    engine = sessions.kw["bind"]
    return sessionmaker(engine.execution_options(**{READ_ONLY_OPTION: True}), expire_on_commit=False)
