"""Migration 0008 folds the hour rollup rows into their day rows, and its downgrade restores them."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from sqlalchemy import inspect, text

from backend.network.files import parse_network
from backend.storage import histogram, hour_stats, migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction

from ..network.geometry import ORIGIN, feature, straight

SEGMENT = "BAT1:0000000-0000200"
DAY = dt.date(2026, 11, 2)
HOUR_ROWS = [  # hour, direction, n_obs, n_passes, mu_min, the μ values of its histogram
    (5, "both", 3, 1, 0.04, [0.04, 0.05, 0.3]),
    (6, "both", 2, 2, 0.2, [0.2, 0.25]),
    (6, "increasing", 2, 2, 0.2, [0.2, 0.25]),
    (23, "both", 70_000, 9, 0.03, [0.03] * 70_000),  # a bin above 2**16: the 4-byte counts
]


def _at_0007(url: str) -> None:
    migrate.upgrade(url, "0007")
    engine = make_engine(url)
    lines = parse_network({"type": "FeatureCollection", "features": [feature("BAT1", straight(ORIGIN, 0.0, 400.0))]}).lines
    try:
        with transaction(session_factory(engine)) as session:
            network_store.import_lines(session, lines, 200.0, dt.datetime(2026, 9, 1, tzinfo=dt.UTC))
        with engine.begin() as connection:
            for direction in ("both", "increasing", "decreasing"):
                connection.execute(text(
                    "INSERT INTO rollup_segment_day (segment_id, local_day, direction, n_obs, n_passes, n_vehicles, mu_min, mu_p10, "
                    "mu_median, low_hours, mu_hist, updated_at) VALUES (:s, :d, :r, 1, 1, 1, 0.1, 0.1, 0.1, 0, :h, :u)"),
                    {"s": SEGMENT, "d": DAY, "r": direction, "h": histogram.encode(histogram.counts_of([0.1])),
                     "u": dt.datetime(2026, 11, 3, tzinfo=dt.UTC)})
            for hour, direction, n_obs, n_passes, mu_min, mus in HOUR_ROWS:
                connection.execute(text(
                    "INSERT INTO rollup_segment_hour (segment_id, local_day, hour, direction, n_obs, n_passes, mu_min, mu_hist) "
                    "VALUES (:s, :d, :hour, :r, :n, :p, :m, :h)"),
                    {"s": SEGMENT, "d": DAY, "hour": hour, "r": direction, "n": n_obs, "p": n_passes, "m": mu_min,
                     "h": histogram.encode(histogram.counts_of(mus))})
    finally:
        engine.dispose()


def _hour_rows(url: str) -> list[tuple]:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            return sorted((int(r[0]), r[1], int(r[2]), int(r[3]), float(r[4]), bytes(r[5])) for r in connection.execute(text(
                "SELECT hour, direction, n_obs, n_passes, mu_min, mu_hist FROM rollup_segment_hour")))
    finally:
        engine.dispose()


def test_upgrade_folds_every_hour_row_into_its_day_row_and_downgrade_restores_them(database_url: str) -> None:
    _at_0007(database_url)
    before = _hour_rows(database_url)
    assert len(before) == len(HOUR_ROWS)
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            folded = {r[0]: (int(r[1]), r[2]) for r in connection.execute(text(
                "SELECT direction, observed_hours, hour_stats FROM rollup_segment_day WHERE segment_id = :s"), {"s": SEGMENT})}
    finally:
        engine.dispose()
    assert folded["decreasing"] == (0, None)  # a day row with no hour rows keeps none
    for direction in ("both", "increasing"):
        mask, blob = folded[direction]
        hours = hour_stats.decode(bytes(blob))
        expected = [row for row in HOUR_ROWS if row[1] == direction]
        assert mask == sum(1 << row[0] for row in expected) == hour_stats.mask_of(hours)
        for hour, _, n_obs, n_passes, mu_min, mus in expected:
            assert (hours[hour].n_obs, hours[hour].n_passes, hours[hour].mu_min) == (n_obs, n_passes, mu_min)
            assert np.array_equal(hours[hour].counts, histogram.counts_of(mus))
    migrate.downgrade(database_url, "0007")
    assert _hour_rows(database_url) == before


def test_an_hour_row_without_its_day_row_stops_the_upgrade_and_keeps_the_hour_rows(sqlite_url: str) -> None:
    _at_0007(sqlite_url)
    engine = make_engine(sqlite_url)
    try:
        with engine.begin() as connection:
            connection.execute(text("DELETE FROM rollup_segment_day WHERE direction = 'increasing'"))
    finally:
        engine.dispose()
    with pytest.raises(RuntimeError, match="without their day row"):
        migrate.upgrade(sqlite_url)
    assert len(_hour_rows(sqlite_url)) == len(HOUR_ROWS)
    engine = make_engine(sqlite_url)
    try:
        assert migrate.current_revision(engine) == "0007"
        columns = {c["name"] for c in inspect(engine).get_columns("rollup_segment_day")}
        assert "observed_hours" not in columns  # nothing changed, so the upgrade can run again once mended
        with engine.begin() as connection:
            connection.execute(text("DELETE FROM rollup_segment_hour WHERE direction = 'increasing'"))
    finally:
        engine.dispose()
    migrate.upgrade(sqlite_url)
