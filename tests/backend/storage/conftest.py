"""The storage tests' database: migrated, on SQLite and on the local PostgreSQL (``database_url``)."""

import pytest

from backend.storage import migrate
from backend.storage.db import make_engine, session_factory


@pytest.fixture
def factory(database_url: str):
    """A session factory on a migrated database (a module may override it with its own data)."""
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    yield session_factory(engine)
    engine.dispose()
