"""Raw estimates partitioned by UTC day on PostgreSQL: rows land in the right partition, a missing
day falls back to the default partition and moves out when its partition is made, retention drops
whole days, and migrating a database that already holds estimates keeps every row."""

from __future__ import annotations

import datetime as dt

import pytest
from sqlalchemy import Engine, func, select, text

from backend.storage import migrate, partitions
from backend.storage.db import make_engine
from backend.storage.models import Estimate, Vehicle

T0 = dt.datetime(2026, 11, 3, 7, 30, tzinfo=dt.UTC)


def _vehicle(engine: Engine) -> int:
    with engine.begin() as connection:
        return connection.execute(
            Vehicle.__table__.insert().returning(Vehicle.id),
            {"fleet": "demo", "vehicle_id": "v1", "vehicle_class": "mbv1", "first_seen_at": T0, "health": {}},
        ).scalar_one()


def _estimates(engine: Engine, vehicle_pk: int, times: list[dt.datetime]) -> None:
    rows = [
        {"time": t, "vehicle_pk": vehicle_pk, "speed_mps": 30.0, "mu": 0.2, "confidence": 0.8, "band": "medium",
         "calibration_id": "test"}
        for t in times
    ]
    with engine.begin() as connection:
        connection.execute(Estimate.__table__.insert(), rows)


def _rows_in(engine: Engine, table: str) -> int:
    with engine.connect() as connection:
        return int(connection.execute(text(f"SELECT count(*) FROM ONLY {table}")).scalar_one())


@pytest.fixture
def pg_engine(postgres_url: str) -> Engine:
    migrate.upgrade(postgres_url)
    engine = make_engine(postgres_url)
    yield engine
    engine.dispose()


@pytest.mark.postgres
def test_rows_go_to_their_day_or_to_the_default_partition(pg_engine: Engine) -> None:
    with pg_engine.begin() as connection:
        assert partitions.is_partitioned(connection)
        created = partitions.ensure_day_partitions(connection, T0.date(), T0.date())
        assert created == ["estimates_20261103"]
        assert partitions.ensure_day_partitions(connection, T0.date(), T0.date()) == []  # idempotent
    vehicle = _vehicle(pg_engine)
    next_day = T0 + dt.timedelta(days=1)
    _estimates(pg_engine, vehicle, [T0, T0 + dt.timedelta(seconds=1), next_day])
    assert _rows_in(pg_engine, "estimates_20261103") == 2
    assert _rows_in(pg_engine, partitions.DEFAULT_PARTITION) == 1

    with pg_engine.begin() as connection:  # the missed day gets its partition: its row moves there
        partitions.ensure_day_partitions(connection, next_day.date(), next_day.date())
    assert _rows_in(pg_engine, "estimates_20261104") == 1
    assert _rows_in(pg_engine, partitions.DEFAULT_PARTITION) == 0
    with pg_engine.connect() as connection:
        assert connection.execute(select(func.count()).select_from(Estimate)).scalar_one() == 3


@pytest.mark.postgres
def test_retention_drops_whole_days_only(pg_engine: Engine) -> None:
    days = [T0.date() + dt.timedelta(days=k) for k in range(3)]
    with pg_engine.begin() as connection:
        partitions.ensure_day_partitions(connection, days[0], days[-1])
    vehicle = _vehicle(pg_engine)
    stray = T0 - dt.timedelta(days=10)  # no partition: in the default one
    _estimates(pg_engine, vehicle, [T0, T0 + dt.timedelta(days=1), T0 + dt.timedelta(days=2), stray])

    cutoff = dt.datetime.combine(days[1], dt.time(12), tzinfo=dt.UTC)  # mid-day: that day is kept whole
    with pg_engine.begin() as connection:
        dropped, deleted = partitions.drop_partitions_before(connection, cutoff)
    assert dropped == ["estimates_20261103"]
    assert deleted == 1
    with pg_engine.connect() as connection:
        left = connection.execute(select(Estimate.time).order_by(Estimate.time)).scalars().all()
        assert [t.date() for t in left] == days[1:]
        assert set(partitions.day_partitions(connection)) >= set(days[1:])
        assert days[0] not in partitions.day_partitions(connection)


@pytest.mark.postgres
def test_migration_keeps_existing_rows_and_the_id_sequence(postgres_url: str) -> None:
    migrate.upgrade(postgres_url, "0002")
    engine = make_engine(postgres_url)
    try:
        vehicle = _vehicle(engine)
        _estimates(engine, vehicle, [T0, T0 + dt.timedelta(days=1)])
        migrate.upgrade(postgres_url)
        with engine.connect() as connection:
            assert partitions.is_partitioned(connection)
            assert {T0.date(), T0.date() + dt.timedelta(days=1)} <= set(partitions.day_partitions(connection))
            ids_before = connection.execute(select(Estimate.id)).scalars().all()
        _estimates(engine, vehicle, [T0 + dt.timedelta(hours=1)])
        with engine.connect() as connection:
            ids_after = connection.execute(select(Estimate.id)).scalars().all()
        assert len(ids_before) == 2 and len(ids_after) == 3
        assert max(ids_after) > max(ids_before)  # the sequence carried on
        migrate.downgrade(postgres_url, "0002")  # and back: a plain table with every row
        with engine.connect() as connection:
            assert not partitions.is_partitioned(connection)
            assert connection.execute(select(func.count()).select_from(Estimate)).scalar_one() == 3
    finally:
        engine.dispose()


def test_sqlite_has_one_plain_table(sqlite_url: str) -> None:
    migrate.upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    try:
        with engine.begin() as connection:
            assert not partitions.is_partitioned(connection)
            assert partitions.ensure_day_partitions(connection, T0.date(), T0.date()) == []
            assert partitions.drop_partitions_before(connection, T0) == ([], 0)
    finally:
        engine.dispose()
