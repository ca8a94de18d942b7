"""Rows looked up by a list of keys bound as one value, so that the statement is the same whatever
their number and each key is one index probe.

``WHERE (a, b, …) IN ((…), (…), …)`` with N keys is N × width bound parameters: SQLAlchemy
expands them on every execution (a name, a placeholder and a processed value per element), the
SQL text differs with N, and SQLite caps the parameters of a statement (hence chunks). SQLite
also plans such a row-value list as a scan of the whole table (the list is the inner side),
whatever the table's key. The ingest worker runs a few of these reads per batch over hundreds of
keys (frames, vehicles, rollup rows). Here the keys travel as one parameter instead, and the table
is joined to them: a JSON array of rows read with ``json_each`` on SQLite, one array per column
expanded with ``unnest`` on PostgreSQL. The statement is built once (SQLAlchemy compiles it once)
and finds the same rows as the ``IN`` list, each through the table's index on its key columns.

Key columns are integers, text, dates or times (``"int"``, ``"str"``, ``"date"``, ``"datetime"``,
the last aware, in UTC); dates and times are bound as SQLAlchemy's ``Date`` and ``DateTime``
store them on each database (text on SQLite, typed values on PostgreSQL). The
keys must be distinct (a repeated key would repeat its rows): :func:`key_params` drops repeats.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable, Sequence
from typing import TypeVar

from sqlalchemy import ColumnElement, FromClause, and_, column, text
from sqlalchemy.orm import Session

_T = TypeVar("_T")
_PG_ARRAY = {"int": "BIGINT[]", "str": "TEXT[]", "date": "DATE[]", "datetime": "TIMESTAMPTZ[]"}
_dumps = json.JSONEncoder(ensure_ascii=False, check_circular=False, separators=(",", ":")).encode


def key_join(dialect: str, table: FromClause, columns: Sequence[ColumnElement], kinds: Sequence[str],
             name: str = "keys", *, within: ColumnElement | None = None) -> FromClause:
    """``table`` joined to the keys bound by :func:`key_params` (same ``kinds`` and ``name``) on ``columns``:
    a ``select_from`` for a query that wants the rows of ``table`` whose ``columns`` are one of the keys.

    ``within``: a further column that each key bounds, ``low <= column < high``, the key's last
    two values (their kinds the last two of ``kinds``), e.g. so that an index on it can be used.
    """
    names = [f"k{i}" for i in range(len(kinds))]
    if dialect == "postgresql":
        arrays = ", ".join(f"CAST(:{name}_{i} AS {_PG_ARRAY[kind]})" for i, kind in enumerate(kinds))
        source = f"SELECT * FROM unnest({arrays}) AS t({', '.join(names)})"
    else:
        source = f"SELECT {', '.join(f'value ->> {i} AS {n}' for i, n in enumerate(names))} FROM json_each(:{name})"
    keys = text(source).columns(*(column(n) for n in names)).subquery(f"{name}_in")
    on = [c == keys.c[n] for c, n in zip(columns, names)]
    if within is not None:
        on += [within >= keys.c[names[-2]], within < keys.c[names[-1]]]
    return keys.join(table, and_(*on))


def key_params(dialect: str, keys: Sequence[tuple], kinds: Sequence[str], name: str = "keys") -> dict[str, object]:
    """The parameters of :func:`key_join` for ``keys`` (tuples of the columns' values), repeats dropped."""
    keys = list(dict.fromkeys(keys))
    if dialect == "postgresql":
        return {f"{name}_{i}": [key[i] for key in keys] for i in range(len(kinds))}
    convert = {i: _SQLITE_FORM[kind] for i, kind in enumerate(kinds) if kind in _SQLITE_FORM}
    if convert:
        keys = [tuple(convert[i](value) if i in convert else value for i, value in enumerate(key)) for key in keys]
    return {name: _dumps(keys)}  # tuples are JSON arrays


def _sqlite_datetime(value: dt.datetime) -> str:
    """As SQLAlchemy's ``DateTime`` stores it on SQLite (the fields as they are, no zone)."""
    return (f"{value.year:04d}-{value.month:02d}-{value.day:02d} "
            f"{value.hour:02d}:{value.minute:02d}:{value.second:02d}.{value.microsecond:06d}")


_SQLITE_FORM = {"date": dt.date.isoformat, "datetime": _sqlite_datetime}


def per_dialect(build: Callable[[str], _T]) -> Callable[[Session], tuple[str, _T]]:
    """``statements(session)`` → (its dialect, ``build(dialect)``), each dialect's built once:
    statements that keep their compiled form in SQLAlchemy's cache, whatever the keys bound."""
    built: dict[str, _T] = {}

    def statements(session: Session) -> tuple[str, _T]:
        dialect = session.get_bind().dialect.name
        found = built.get(dialect)
        if found is None:
            found = built[dialect] = build(dialect)
        return dialect, found

    return statements
