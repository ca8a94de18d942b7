"""The token store and its migration (0002), on SQLite and PostgreSQL."""

from __future__ import annotations

import datetime as dt

import pytest
from sqlalchemy import inspect

from backend.storage import migrate, tokens_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.tokens_store import Scope, TokenError, TokenStatus

NOW = dt.datetime(2026, 12, 1, 12, 0, tzinfo=dt.UTC)


def test_migration_0002_adds_api_tokens_and_downgrade_to_0001_removes_only_it(database_url: str) -> None:
    migrate.upgrade(database_url, "0001")
    engine = make_engine(database_url)
    try:
        assert "api_tokens" not in inspect(engine).get_table_names()
        migrate.upgrade(database_url, "0002")
        inspector = inspect(engine)
        assert {c["name"] for c in inspector.get_columns("api_tokens")} == {
            "id", "name", "scopes", "secret_sha256", "created_at", "last_used_at", "revoked_at", "expires_at"}
        migrate.downgrade(database_url, "0001")
        tables = set(inspect(engine).get_table_names())
        assert "api_tokens" not in tables and {"vehicles", "segments", "rollup_segment_day"} <= tables
        assert migrate.current_revision(engine) == "0001"
    finally:
        engine.dispose()


def test_create_verify_revoke_expire(database_url: str) -> None:
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    sessions = session_factory(engine)
    try:
        with transaction(sessions) as session:
            reader, read_secret = tokens_store.create(session, "timetabling", Scope.READ, NOW)
            admin, admin_secret = tokens_store.create(session, "ops@example", Scope.ADMIN, NOW, expires_days=30)
        assert reader.scopes == {Scope.READ} and admin.scopes == {Scope.READ, Scope.ADMIN}
        assert read_secret != admin_secret and read_secret.startswith("adh_")
        with sessions() as session:
            verdict = tokens_store.verify(session, read_secret, NOW + dt.timedelta(seconds=5))
            assert verdict.status is TokenStatus.VALID and verdict.token is not None and verdict.token.name == "timetabling"
            assert tokens_store.verify(session, read_secret + "x", NOW).status is TokenStatus.UNKNOWN
            assert tokens_store.verify(session, "not-a-token", NOW).status is TokenStatus.UNKNOWN
            assert tokens_store.verify(session, admin_secret, NOW + dt.timedelta(days=29)).status is TokenStatus.VALID
            assert tokens_store.verify(session, admin_secret, NOW + dt.timedelta(days=30)).status is TokenStatus.EXPIRED
        with transaction(sessions) as session:
            first = tokens_store.revoke(session, "timetabling", NOW + dt.timedelta(hours=1))
            again = tokens_store.revoke(session, "timetabling", NOW + dt.timedelta(hours=2))
        assert again.revoked_at == first.revoked_at  # the first revocation is the one kept
        with sessions() as session:
            assert tokens_store.verify(session, read_secret, NOW + dt.timedelta(hours=3)).status is TokenStatus.REVOKED
            assert tokens_store.active_count(session, NOW + dt.timedelta(hours=3)) == 1
    finally:
        engine.dispose()


def test_last_use_is_written_at_most_once_a_minute(sqlite_url: str) -> None:
    migrate.upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    sessions = session_factory(engine)
    try:
        with transaction(sessions) as session:
            _, secret = tokens_store.create(session, "map", Scope.READ, NOW)
        for seconds in (0, 30, 59):
            with sessions() as session:
                tokens_store.verify(session, secret, NOW + dt.timedelta(seconds=seconds))
        with sessions() as session:
            (listed,) = tokens_store.list_tokens(session)
        assert listed.last_used_at is not None and listed.last_used_at.replace(tzinfo=dt.UTC) == NOW
        with sessions() as session:
            tokens_store.verify(session, secret, NOW + dt.timedelta(seconds=61))
            (listed,) = tokens_store.list_tokens(session)
        assert listed.last_used_at.replace(tzinfo=dt.UTC) == NOW + dt.timedelta(seconds=61)
    finally:
        engine.dispose()


@pytest.mark.parametrize(("name", "days", "fragment"), [
    ("", None, "token name"), ("has space", None, "token name"), ("x" * 65, None, "token name"),
    ("ok", 0.0, "expiry"), ("ok", 4000.0, "expiry"),
])
def test_bad_names_and_expiries_are_refused(sqlite_url: str, name: str, days: float | None, fragment: str) -> None:
    migrate.upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    try:
        with pytest.raises(TokenError, match=fragment), transaction(session_factory(engine)) as session:
            tokens_store.create(session, name, Scope.READ, NOW, days)
    finally:
        engine.dispose()


def test_a_name_is_never_reused(sqlite_url: str) -> None:
    migrate.upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    try:
        with transaction(session_factory(engine)) as session:
            tokens_store.create(session, "map", Scope.READ, NOW)
            tokens_store.revoke(session, "map", NOW)
        with pytest.raises(TokenError, match="exists already"), transaction(session_factory(engine)) as session:
            tokens_store.create(session, "map", Scope.ADMIN, NOW)
    finally:
        engine.dispose()
