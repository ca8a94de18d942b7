from sqlalchemy import inspect

from backend.storage import migrate, partitions
from backend.storage.db import make_engine
from backend.storage.models import Base

EXPECTED_TABLES = {
    "lines", "segments", "vehicles", "vehicle_rejections", "vehicle_boots", "frame_ledger",
    "frame_ledger_ranges", "passes", "estimates", "rollup_segment_day", "rollup_segment_cumulative",
    "segment_baselines",
}


def test_upgrade_creates_every_table_and_matches_the_models(database_url: str) -> None:
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    try:
        tables = set(inspect(engine).get_table_names())
        assert EXPECTED_TABLES <= tables
        assert migrate.current_revision(engine) == migrate.head_revision()
        # Every model column exists in the migrated schema (models and migrations agree).
        inspector = inspect(engine)
        for table in Base.metadata.sorted_tables:
            columns = {c["name"] for c in inspector.get_columns(table.name)}
            assert set(table.columns.keys()) <= columns, table.name
    finally:
        engine.dispose()


def test_upgrade_twice_is_harmless_and_downgrade_removes_everything(database_url: str) -> None:
    migrate.upgrade(database_url)
    migrate.upgrade(database_url)
    migrate.downgrade(database_url, "base")
    engine = make_engine(database_url)
    try:
        assert not (EXPECTED_TABLES & set(inspect(engine).get_table_names()))
        assert migrate.current_revision(engine) is None
    finally:
        engine.dispose()


def test_autogenerate_finds_no_difference(database_url: str) -> None:
    """The models and the migrations describe the same schema on this database."""
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            diff = compare_metadata(MigrationContext.configure(
                connection, opts={"compare_type": True, "include_name": partitions.include_name}
            ), Base.metadata)
        assert diff == []
    finally:
        engine.dispose()
