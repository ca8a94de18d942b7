"""The maps keep the segments per process by ``network_version`` token (migration 0007): a change
to the segments, by a network import or by any other write, is served at the next request."""

from __future__ import annotations

import datetime as dt
import gc
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from backend.api.app import create_app
from backend.api.routes import adhesion
from backend.core.config import Settings
from backend.network.files import parse_network
from backend.storage import maps_store, migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.models import Segment

from ..network.geometry import ORIGIN, feature, straight
from .test_maps_api import SEG_DRY, SEG_LOW, add_pass

DAWN = dt.datetime(2026, 11, 2, 6, 10, tzinfo=dt.UTC)
DAY = DAWN.date()


def lines(azimuth_deg: float) -> list[Any]:
    return parse_network({"type": "FeatureCollection", "features": [feature("MAP1", straight(ORIGIN, azimuth_deg, 1000.0))]}).lines


@pytest.fixture
def app(database_url: str) -> Iterator[tuple[TestClient, Any]]:
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    factory = session_factory(engine)
    with transaction(factory) as session:
        network_store.import_lines(session, lines(0.0), 200.0, DAWN)
        add_pass(session, "A1", SEG_LOW, DAWN, [0.04, 0.05, 0.06])
        add_pass(session, "A1", SEG_DRY, DAWN, [0.3, 0.35, 0.32])
    with TestClient(create_app(Settings(database_url=database_url))) as client:
        yield client, factory
    engine.dispose()


def geometries(client: TestClient, path: str, params: dict[str, str]) -> dict[str, Any]:
    response = client.get(path, params=params)
    assert response.status_code == 200
    return {f["id"]: f["geometry"] for f in response.json()["features"]}


def token(factory: Any) -> int:
    with factory() as session:
        known = maps_store.network(session)
        assert known is not None
        return known.token


def stored_geometry(factory: Any, segment_id: str) -> Any:
    with factory() as session:
        segment = session.get(Segment, segment_id)
        assert segment is not None
        return segment.geometry


@pytest.mark.parametrize("path, params", [("/api/v1/adhesion/daily", {"date": DAY.isoformat()}),
                                          ("/api/v1/adhesion/seasonal", {"from": DAY.isoformat(), "to": DAY.isoformat()})])
def test_a_network_import_changes_the_served_geometry(app, path: str, params: dict[str, str]) -> None:
    client, factory = app
    before = geometries(client, path, params)
    first = token(factory)
    with transaction(factory) as session:  # the same line, same chainage, another alignment: same segment ids
        report = network_store.import_lines(session, lines(10.0), 200.0, DAWN + dt.timedelta(days=1))
    assert report.lines_updated == 1 and report.segments_added == 0
    after = geometries(client, path, params)
    assert set(after) == set(before) == {SEG_LOW, SEG_DRY}
    assert all(after[s] != before[s] for s in after)
    assert after[SEG_LOW] == stored_geometry(factory, SEG_LOW)
    assert token(factory) != first


def test_an_unchanged_import_keeps_the_token_and_any_other_write_changes_it(app) -> None:
    client, factory = app
    first = token(factory)
    with transaction(factory) as session:
        report = network_store.import_lines(session, lines(0.0), 200.0, DAWN + dt.timedelta(days=1))
    assert report.lines_unchanged == 1 and token(factory) == first
    # Written outside network_store (a manual fix): the trigger redraws the token all the same.
    with transaction(factory) as session:
        session.execute(text("UPDATE segments SET geometry = :g WHERE segment_id = :s"),
                        {"g": '{"type": "LineString", "coordinates": [[0.5, 52.0], [0.501, 52.0]]}', "s": SEG_LOW})
    assert token(factory) != first
    assert geometries(client, "/api/v1/adhesion/daily", {"date": DAY.isoformat()})[SEG_LOW] == \
        {"type": "LineString", "coordinates": [[0.5, 52.0], [0.501, 52.0]]}


def test_a_rolled_back_write_leaves_the_token(app) -> None:
    _, factory = app
    first = token(factory)
    with factory() as session:
        session.execute(text("UPDATE segments SET to_m = to_m + 1"))
        inside = maps_store.network(session)
        assert inside is not None and inside.token != first  # this transaction sees its own write
        session.rollback()
    assert token(factory) == first


@pytest.mark.parametrize("enabled", [True, False])
def test_the_collector_is_paused_while_maps_are_built_and_restored_after(enabled: bool) -> None:
    was = gc.isenabled()
    (gc.enable if enabled else gc.disable)()
    try:
        with adhesion.collector_paused():
            assert not gc.isenabled()
            with adhesion.collector_paused():  # another map, another thread
                assert not gc.isenabled()
            assert not gc.isenabled()
        assert gc.isenabled() is enabled
        with pytest.raises(RuntimeError), adhesion.collector_paused():
            raise RuntimeError("a failed map")
        assert gc.isenabled() is enabled
    finally:
        (gc.enable if was else gc.disable)()
