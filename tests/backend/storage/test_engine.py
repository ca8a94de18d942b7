"""The engine refuses an SQLite the write path cannot run on, with one clear line."""

import pytest

from backend.storage import db


def test_an_sqlite_older_than_the_key_lookups_need_is_refused(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    monkeypatch.setattr(db.sqlite3, "sqlite_version_info", (3, 37, 2))
    monkeypatch.setattr(db.sqlite3, "sqlite_version", "3.37.2")
    with pytest.raises(db.DatabaseUrlError, match=r"SQLite 3\.37\.2 is too old: this service needs 3\.38\.0 or newer"):
        db.make_engine(f"sqlite:///{tmp_path}/a.db")


def test_the_sqlite_here_is_new_enough(tmp_path) -> None:
    engine = db.make_engine(f"sqlite:///{tmp_path}/a.db")
    with engine.connect() as connection:
        assert connection.exec_driver_sql("SELECT json('[1, \"a\"]') ->> 1").scalar() == "a"
    engine.dispose()
