"""Bulk writes for generated history (``adhesion fleet --backfill``): many rows per statement.

SQLite gets one ``executemany`` per table (a single prepared statement), PostgreSQL ``COPY …
FROM STDIN``: both in the caller's transaction, an order of magnitude faster than ORM inserts.
Columns come as sequences; ``datetime64`` arrays are written in the same form SQLAlchemy's own
``DateTime`` binding uses on each database, so rows read back exactly like ingested ones.
"""

from __future__ import annotations

import datetime as dt
import gc
import math
from collections.abc import Sequence

import numpy as np
from sqlalchemy import func, select, text
from sqlalchemy.orm import Session

from backend.storage import partitions
from backend.storage.models import Pass, Segment, SegmentCumulativeRollup, SegmentDayRollup


def filled_days(session: Session, line_ids: Sequence[str], first: dt.date, last: dt.date) -> set[dt.date]:
    """Local days in [first, last] that already have a day rollup on any of the lines."""
    query = (
        select(SegmentDayRollup.local_day)
        .distinct()
        .join(Segment, Segment.segment_id == SegmentDayRollup.segment_id)
        .where(Segment.line_id.in_(list(line_ids)), SegmentDayRollup.local_day.between(first, last))
    )
    return {_as_date(day) for day in session.scalars(query)}


def _as_date(value: object) -> dt.date:
    return value if isinstance(value, dt.date) else dt.date.fromisoformat(str(value))


def segments_without_running_sums(session: Session, line_ids: Sequence[str]) -> list[str]:
    """Segments of the lines whose day rows and running-sum rows (``rollup_cumulative``) differ in number.

    A bulk writer of day rows leaves the running sums behind the seasonal map to
    :func:`backend.storage.rollup_cumulative.rebuild`; this finds the segments it must rebuild
    (none after a complete backfill, so a re-run writes nothing).
    """
    on_lines = select(Segment.segment_id).where(Segment.line_id.in_(list(line_ids)))
    counts: dict[str, int] = {}
    for model, sign in ((SegmentDayRollup, 1), (SegmentCumulativeRollup, -1)):
        query = select(model.segment_id, func.count()).where(model.segment_id.in_(on_lines)).group_by(model.segment_id)
        for segment_id, n in session.execute(query):
            counts[segment_id] = counts.get(segment_id, 0) + sign * int(n)
    return sorted(segment_id for segment_id, n in counts.items() if n != 0)


def segments_on(session: Session, line_ids: Sequence[str]) -> list[tuple[str, str, float, float]]:
    """(segment_id, line_id, from_m, to_m) of the segments in service on the lines."""
    query = select(Segment.segment_id, Segment.line_id, Segment.from_m, Segment.to_m).where(
        Segment.line_id.in_(list(line_ids)), Segment.retired.is_(False)
    )
    return [tuple(row) for row in session.execute(query)]  # type: ignore[misc]


def reserve_pass_ids(session: Session, count: int) -> np.ndarray:
    """``count`` new ``passes.id`` values, safe against a concurrent writer."""
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    if session.get_bind().dialect.name == "postgresql":
        ids = session.scalars(text("SELECT nextval(pg_get_serial_sequence('passes', 'id')) FROM generate_series(1, :n)"), {"n": count})
        return np.fromiter(ids, dtype=np.int64, count=count)
    # A write statement takes SQLite's write lock first, so MAX(id) cannot move until commit.
    session.execute(text("UPDATE passes SET id = id WHERE 0"))
    top = int(session.scalar(select(Pass.id).order_by(Pass.id.desc()).limit(1)) or 0)
    return top + 1 + np.arange(count, dtype=np.int64)


def skip_row_triggers(session: Session) -> bool:
    """On PostgreSQL, skip the per-row foreign-key triggers for this transaction, where allowed.

    The bulk writer only writes keys it has just read (segments, vehicles) or reserved (pass ids)
    in the same transaction, so the checks cannot fail; they cost half of the load time. Like
    ``pg_restore --disable-triggers`` this needs a role that may set ``session_replication_role``
    (a superuser); otherwise the triggers run and the load is slower. No-op on SQLite.
    """
    if session.get_bind().dialect.name != "postgresql":
        return False
    allowed = session.scalar(text("SELECT rolsuper FROM pg_roles WHERE rolname = current_user"))
    if allowed:
        session.execute(text("SET LOCAL session_replication_role = replica"))
    return bool(allowed)


def prepare_estimate_days(session: Session, first: dt.date, last: dt.date) -> None:
    """Create the raw-estimate day partitions of the UTC days first…last (PostgreSQL; no-op on SQLite)."""
    partitions.ensure_day_partitions(session.connection(), first, last)


def insert_columns(session: Session, table: str, columns: dict[str, Sequence | np.ndarray]) -> int:
    """Insert the rows given column-wise; float NaN becomes NULL. Returns the number of rows."""
    dialect = session.get_bind().dialect.name
    names = list(columns)
    collecting = gc.isenabled()
    gc.disable()  # millions of new tuples would trigger the cyclic collector again and again
    try:
        prepared = [_python_values(values, dialect) for values in columns.values()]
        rows = list(zip(*prepared))
    finally:
        if collecting:
            gc.enable()
    if not rows:
        return 0
    connection = session.connection()
    if dialect == "postgresql":
        cursor = connection.connection.driver_connection.cursor()  # type: ignore[union-attr]
        with cursor, cursor.copy(f"COPY {table} ({', '.join(names)}) FROM STDIN") as copy:
            for row in rows:
                copy.write_row(row)
    else:
        connection.exec_driver_sql(f"INSERT INTO {table} ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})", rows)
    return len(rows)


def _python_values(values: Sequence | np.ndarray, dialect: str) -> list:
    if isinstance(values, np.ndarray):
        if np.issubdtype(values.dtype, np.datetime64):
            iso = np.datetime_as_string(values.astype("datetime64[us]"), unit="us").astype("S26")
            if dialect != "postgresql":
                iso.view(np.uint8).reshape(-1, 26)[:, 10] = ord(" ")  # SQLAlchemy's SQLite DATETIME form
                return iso.astype(str).tolist()
            return np.char.add(iso, b"+00:00").astype(str).tolist()
        if np.issubdtype(values.dtype, np.floating) and np.isnan(values).any():
            return [None if math.isnan(v) else v for v in values.tolist()]
        return values.tolist()
    return list(values)
