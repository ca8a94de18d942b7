""""This time of year" in earlier years, at the start of the calendar: fewer years, never year 0."""

from __future__ import annotations

import datetime as dt

import pytest
from sqlalchemy import text

from backend.network.files import parse_network
from backend.storage import map_layers, maps_store, migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.maps_store import BASELINE_HALF_WIDTH_DAYS, baseline_windows

from ..network.geometry import ORIGIN, feature, straight

SEGMENT = "BAS1:0000000-0000200"
THRESHOLD = 0.09
SPAN = dt.timedelta(days=BASELINE_HALF_WIDTH_DAYS)


def test_windows_stop_at_year_1_and_at_the_first_day() -> None:
    assert baseline_windows(dt.date(2026, 11, 2))[0] == (dt.date(2025, 11, 2) - SPAN, dt.date(2025, 11, 2) + SPAN)
    assert len(baseline_windows(dt.date(2026, 11, 2))) == 5
    assert [w[0].year for w in baseline_windows(dt.date(5, 3, 7))] == [4, 3, 2, 1]
    assert baseline_windows(dt.date(1, 12, 31)) == []
    assert baseline_windows(dt.date(2, 1, 5)) == [(dt.date.min, dt.date(1, 1, 5) + SPAN)]  # cut at 0001-01-01
    assert baseline_windows(dt.date(2028, 2, 29))[0] == (dt.date(2027, 2, 28) - SPAN, dt.date(2027, 2, 28) + SPAN)
    assert baseline_windows(dt.date(9999, 12, 31))[0][1] == dt.date(9999, 1, 10)


@pytest.fixture
def sessions(database_url: str):  # type: ignore[no-untyped-def]
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    now = dt.datetime(2026, 10, 1, tzinfo=dt.UTC)
    with transaction(session_factory(engine)) as session:
        network_store.import_lines(session, parse_network({"type": "FeatureCollection",
                                                           "features": [feature("BAS1", straight(ORIGIN, 0.0, 200.0))]}).lines, 200.0, now)
    with engine.begin() as connection:  # one low day in year 2 and one dry day in year 1
        for day, p10 in ((dt.date(2, 3, 7), 0.05), (dt.date(1, 3, 1), 0.2)):
            connection.execute(text(
                "INSERT INTO rollup_segment_day (segment_id, local_day, direction, n_obs, n_passes, n_vehicles, mu_min, mu_p10, "
                "mu_median, low_hours, mu_hist, updated_at) VALUES (:s, :d, 'both', 5, 1, 1, 0.01, :p10, 0.1, 0, :h, :now)"),
                {"s": SEGMENT, "d": day, "p10": p10, "h": b"", "now": now})
    yield session_factory(engine)
    engine.dispose()


@pytest.mark.parametrize(("day", "expected"), [
    (dt.date(1, 1, 1), {}), (dt.date(1, 12, 31), {}), (dt.date(2, 1, 5), {}), (dt.date(2, 3, 10), {SEGMENT: (1, 0)}),
    (dt.date(3, 3, 7), {SEGMENT: (2, 1)}), (dt.date(4, 2, 29), {SEGMENT: (2, 1)}), (dt.date(5, 3, 7), {SEGMENT: (2, 1)}),
    (dt.date(7, 3, 7), {SEGMENT: (1, 1)}),  # five years back reaches year 2, not year 1
])
def test_baselines_in_the_first_years_of_the_calendar(sessions, day: dt.date,  # type: ignore[no-untyped-def]
                                                     expected: dict[str, tuple[int, int]]) -> None:
    with sessions() as session:
        assert maps_store.baselines(session, [SEGMENT], day, "both", THRESHOLD) == expected
        assert map_layers.baseline_counts(session, day, "both", THRESHOLD) == expected  # the same windows
