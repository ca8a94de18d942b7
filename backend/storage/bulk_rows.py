"""Many plain rows at once for the national maps: PostgreSQL's binary result format.

A map of the whole network reads 20 000–40 000 rows of floats, integers and histograms. In
PostgreSQL's text format every float is parsed from its decimal text and every ``bytea`` from
hex; in the binary format they arrive as their bytes. Measured on the national benchmark
(tests/bench/bench_rollups_scale.py): the daily map's 20 000 day rows in 19–39 ms instead of
40–79 ms; the values are the same (a float8 is sent as its 8 bytes, which the text format
reproduces exactly too). Other databases (SQLite) take SQLAlchemy's ordinary path.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Executable
from sqlalchemy.orm import Session


def fetch_all(session: Session, statement: Executable, params: dict[str, Any] | None = None) -> list[tuple[Any, ...]]:
    """Every row of ``statement`` (a Core select or ``text()``, in the session's transaction), as
    tuples of what the driver returns (no SQLAlchemy type processing: use it for columns whose
    driver type is already the Python value: numbers, text, ``bytea``, dates).

    On PostgreSQL the statement bypasses SQLAlchemy's cursor events (the benchmark's statement
    capture wraps this function instead)."""
    connection = session.connection()
    if connection.dialect.name != "postgresql" or connection.dialect.driver != "psycopg":
        return [tuple(row) for row in connection.execute(statement, params or {}).all()]
    sql, values = driver_statement(session, statement, params)
    driver = connection.connection.dbapi_connection
    assert driver is not None
    with driver.cursor(binary=True) as cursor:
        cursor.execute(sql, values)
        return cursor.fetchall()


def driver_statement(session: Session, statement: Executable, params: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
    """``statement`` as the driver's SQL text and parameters (IN lists expanded)."""
    compiled = statement.compile(dialect=session.connection().dialect, compile_kwargs={"render_postcompile": True})  # type: ignore[attr-defined]
    return str(compiled), compiled.construct_params(params or {})
