"""Engines and sessions for the configured database (SQLite embedded, PostgreSQL at scale)."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import Session, sessionmaker


class DatabaseUrlError(ValueError):
    """A database URL this project cannot use."""


#: The oldest SQLite the write path runs on: its key look-ups read JSON with ``->>`` (3.38,
#: backend/storage/key_sets.py). Python's own module links whatever the system has.
MIN_SQLITE_VERSION = (3, 38, 0)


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
        engine = create_engine(url, connect_args={"timeout": 30})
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
        reading = connection.get_execution_options().get(READ_ONLY_OPTION, False)
        connection.exec_driver_sql("BEGIN" if reading else "BEGIN IMMEDIATE")


READ_ONLY_OPTION = "adhesion_read_only"


def read_session_factory(sessions: sessionmaker[Session]) -> sessionmaker[Session]:
    """Sessions on the same engine for work that only reads.

    Under :func:`sqlite_writers_take_turns` they begin a deferred transaction, so reading does
    not wait for (or block) another process's write; elsewhere they are ordinary sessions.
    """
    engine = sessions.kw["bind"]
    return sessionmaker(engine.execution_options(**{READ_ONLY_OPTION: True}), expire_on_commit=False)
