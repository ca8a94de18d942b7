"""Daily time partitions of the raw ``estimates`` table on PostgreSQL (declarative partitioning).

Raw per-second estimates are the one table that grows with fleet × time and is thrown away after
``raw_retention_days``; partitioning it by UTC day turns retention into ``DROP TABLE`` of whole
days (no vacuum debt, no long delete locks) and lets time-bounded queries skip other days. Rows
whose day has no partition yet land in ``estimates_default``; creating that day's partition later
moves them out (so a missed job never loses rows). SQLite keeps one plain table; every function
here is a no-op there.
"""

from __future__ import annotations

import datetime as dt
import re

from sqlalchemy import Connection, text

PARENT = "estimates"
DEFAULT_PARTITION = "estimates_default"
_DAY_PARTITION = re.compile(r"^estimates_(\d{8})$")


def is_partitioned(connection: Connection) -> bool:
    """True where ``estimates`` is a partitioned table (PostgreSQL after migration 0003)."""
    if connection.dialect.name != "postgresql":
        return False
    kind = connection.execute(text("SELECT relkind FROM pg_class WHERE oid = to_regclass(:t)"), {"t": PARENT}).scalar()
    return kind == "p"


def is_partition_name(name: str | None) -> bool:
    """Partitions are created at run time, not described by the models (Alembic ignores them)."""
    return name is not None and (name == DEFAULT_PARTITION or _DAY_PARTITION.match(name) is not None)


def include_name(name: str | None, type_: str, _parent_names: object) -> bool:
    """Alembic ``include_name`` hook: compare the models with everything but the partitions."""
    return not (type_ == "table" and is_partition_name(name))


def partition_name(day: dt.date) -> str:
    return f"{PARENT}_{day:%Y%m%d}"


def day_partitions(connection: Connection) -> dict[dt.date, str]:
    """The existing day partitions, by UTC day."""
    names = connection.execute(
        text(
            "SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid "
            "WHERE i.inhparent = to_regclass(:t)"
        ),
        {"t": PARENT},
    ).scalars()
    days: dict[dt.date, str] = {}
    for name in names:
        if match := _DAY_PARTITION.match(name):
            days[dt.datetime.strptime(match.group(1), "%Y%m%d").date()] = name
    return days


def _bounds(day: dt.date) -> tuple[str, str]:
    start = dt.datetime.combine(day, dt.time(), tzinfo=dt.UTC)
    return start.isoformat(), (start + dt.timedelta(days=1)).isoformat()


def ensure_day_partitions(connection: Connection, first_day: dt.date, last_day: dt.date) -> list[str]:
    """Create the partitions of the UTC days ``first_day`` … ``last_day`` that are missing.

    Rows of such a day already in the default partition are moved into the new partition in the
    same transaction (PostgreSQL refuses to attach a range the default partition still holds).
    Returns the names created.
    """
    if not is_partitioned(connection) or last_day < first_day:
        return []
    existing = day_partitions(connection)
    created: list[str] = []
    day = first_day
    while day <= last_day:
        if day not in existing:
            name, (lower, upper) = partition_name(day), _bounds(day)
            bounds = {"lower": lower, "upper": upper}
            connection.execute(text(f"CREATE TABLE {name} (LIKE {PARENT} INCLUDING DEFAULTS)"))
            connection.execute(
                text(f"INSERT INTO {name} SELECT * FROM {DEFAULT_PARTITION} WHERE time >= :lower AND time < :upper"), bounds
            )
            connection.execute(text(f"DELETE FROM {DEFAULT_PARTITION} WHERE time >= :lower AND time < :upper"), bounds)
            connection.execute(
                text(f"ALTER TABLE {PARENT} ATTACH PARTITION {name} FOR VALUES FROM ('{lower}') TO ('{upper}')")
            )
            created.append(name)
        day += dt.timedelta(days=1)
    return created


def drop_partitions_before(connection: Connection, cutoff: dt.datetime) -> tuple[list[str], int]:
    """Drop every day partition that ends at or before ``cutoff`` (UTC), and delete the default
    partition's rows older than it. Returns (partitions dropped, default rows deleted)."""
    if not is_partitioned(connection):
        return [], 0
    cutoff_utc = cutoff.astimezone(dt.UTC)
    dropped = []
    for day, name in sorted(day_partitions(connection).items()):
        if dt.datetime.combine(day + dt.timedelta(days=1), dt.time(), tzinfo=dt.UTC) <= cutoff_utc:
            connection.execute(text(f"DROP TABLE {name}"))
            dropped.append(name)
    deleted = connection.execute(text(f"DELETE FROM {DEFAULT_PARTITION} WHERE time < :cutoff"), {"cutoff": cutoff_utc})
    return dropped, int(deleted.rowcount or 0)
