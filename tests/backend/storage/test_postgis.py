"""PostGIS is detected, not required."""

from __future__ import annotations

from sqlalchemy import text

from backend.storage import migrate, postgis
from backend.storage.db import make_engine


def test_detection_agrees_with_the_server_catalogue(database_url: str) -> None:
    migrate.upgrade(database_url)  # the schema needs no PostGIS
    engine = make_engine(database_url)
    try:
        status = postgis.detect(engine)
        if engine.dialect.name == "sqlite":
            assert status == postgis.PostgisStatus(None, None)
        else:
            with engine.connect() as connection:
                packaged = connection.execute(text("SELECT count(*) FROM pg_available_extensions WHERE name = 'postgis'")).scalar()
                created = connection.execute(text("SELECT count(*) FROM pg_extension WHERE extname = 'postgis'")).scalar()
            assert (status.available is not None) == bool(packaged)
            assert (status.installed is not None) == bool(created)
        assert "optional" in status.describe()
    finally:
        engine.dispose()
