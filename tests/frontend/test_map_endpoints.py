"""The endpoints the web map adds: compact layers, the hour filter, KPIs, overlays, the live stream."""

from __future__ import annotations

import http.client
import json
import threading
import time
from collections.abc import Iterator
from urllib.parse import urlsplit

import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.core.config import Settings
from tests.frontend import map_data
from tests.frontend.server import running_server


@pytest.fixture(scope="module")
def small_db(map_db: map_data.MapData) -> map_data.MapData:
    return map_db


@pytest.fixture(scope="module")
def client(small_db: map_data.MapData) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(database_url=small_db.database_url))) as test_client:
        yield test_client


def rows_by_id(body: dict) -> dict[str, dict]:
    return {row[0]: dict(zip(body["columns"], row)) for row in body["rows"]}


def features_by_id(body: dict) -> dict[str, dict]:
    return {f["properties"]["segment_id"]: f["properties"] for f in body["features"]}


def test_map_daily_layer_matches_the_geojson_daily_map(client: TestClient, small_db: map_data.MapData) -> None:
    compact = rows_by_id(client.get("/api/v1/map/daily", params={"date": str(small_db.day)}).json())
    full = features_by_id(client.get("/api/v1/adhesion/daily", params={"date": str(small_db.day)}).json())
    assert set(compact) == set(full) and map_data.UNOBSERVED not in compact
    for segment_id, props in full.items():
        row = compact[segment_id]
        assert row["band"] == props["band"] and row["status"] == props["status"], segment_id
        assert row["mu_p10"] == props["mu_p10"] and row["n_vehicles"] == props["n_vehicles"]
        assert [h for h in range(24) if row["low_hours"] >> h & 1] == props["low_hours"]
        assert row["baseline_days_observed"] == props["baseline_days_observed"]
    for known in small_db.known:
        assert (compact[known.segment_id]["band"], compact[known.segment_id]["status"]) == (known.band, known.status)


def test_network_layer_has_every_segment_once_and_revalidates(client: TestClient, small_db: map_data.MapData) -> None:
    response = client.get("/api/v1/map/network")
    body = response.json()
    assert body["columns"] == ["segment_id", "line_id", "from_m", "to_m", "geometry"]
    ids = [s[0] for s in body["segments"]]
    assert len(ids) == len(set(ids)) == small_db.segments_total
    first = next(s for s in body["segments"] if s[0] == small_db.known[0].segment_id)
    assert first[1:4] == ["NAJ2", 10000.0, 10200.0] and first[4]["type"] == "LineString"
    again = client.get("/api/v1/map/network", headers={"If-None-Match": response.headers["etag"]})
    assert again.status_code == 304


def test_hour_filter_on_both_daily_maps(client: TestClient, small_db: map_data.MapData) -> None:
    extreme, poor, excellent = small_db.known
    for hour, expected in ((6, {extreme.segment_id: "extreme", poor.segment_id: "poor", excellent.segment_id: "excellent"}),
                           (12, {poor.segment_id: "poor", excellent.segment_id: "excellent"})):
        full = features_by_id(client.get("/api/v1/adhesion/daily", params={"date": str(small_db.day), "hour": hour}).json())
        compact = rows_by_id(client.get("/api/v1/map/daily", params={"date": str(small_db.day), "hour": hour}).json())
        for segment_id, band in expected.items():
            assert full[segment_id]["band"] == compact[segment_id]["band"] == band
            assert full[segment_id]["n_vehicles"] == compact[segment_id]["n_vehicles"] == 1
            assert full[segment_id]["low_hours"] == ([hour] if band != "excellent" else [])
        if hour == 12:
            assert extreme.segment_id not in full and extreme.segment_id not in compact  # no pass at noon
    assert client.get("/api/v1/adhesion/daily", params={"date": str(small_db.day), "hour": 24}).status_code == 422
    assert client.get("/api/v1/map/daily", params={"date": str(small_db.day), "hour": -1}).status_code == 422


def test_summary_counts_low_segments_vehicles_and_frames(client: TestClient, small_db: map_data.MapData) -> None:
    map_data.refresh_activity(small_db.database_url)
    body = client.get("/api/v1/summary", params={"date": str(small_db.day)}).json()
    full = features_by_id(client.get("/api/v1/adhesion/daily", params={"date": str(small_db.day)}).json())
    assert body["segments_low"]["today"] == sum(p["mu_p10"] < 0.09 for p in full.values())
    assert body["segments_observed"]["today"] == len(full)
    assert body["segments_low"]["last_week"] > 0
    assert body["vehicles_online"] is None  # no ingest in this process
    assert body["vehicles_reporting"] == {"now": map_data.REPORTING, "last_week": map_data.REPORTING - 1}
    assert body["frames_per_s"]["now"] == pytest.approx(map_data.REPORTING, abs=0.1)  # one frame a second each
    assert client.get("/api/v1/summary", params={"date": "2026-02-30"}).status_code == 422


def test_overlays(client: TestClient) -> None:
    sites = client.get("/api/v1/network/gel-sites").json()["sites"]
    site = next(s for s in sites if s["id"] == "BM-1")
    assert site["line_id"] == "ALC1" and site["miles_chains"] == "1m 16ch" and site["lon"] is not None
    labels = client.get("/api/v1/network/labels", params={"milepost_every_miles": 5}).json()
    assert {"Denham", "Haddenham & Thame"} <= {p["name"] for p in labels["places"]}
    posts = [m for m in labels["mileposts"] if m["line_id"] == "NAJ2"]
    assert posts and all(m["miles"] % 5 == 0 and m["miles_chains"] == f"{m['miles']}m 00ch" for m in posts)
    assert client.get("/api/v1/network/labels", params={"milepost_every_miles": 0}).status_code == 422


def read_event(response: http.client.HTTPResponse) -> tuple[str, dict]:
    """The next named event of a text/event-stream."""
    name, data = None, None
    while True:
        line = response.readline().decode()
        if line == "":
            raise EOFError("the stream ended")
        line = line.rstrip("\n")
        if line.startswith("event: "):
            name = line[7:]
        elif line.startswith("data: "):
            data = json.loads(line[6:])
        elif line == "" and name is not None:
            return name, data


def open_stream(base: str, query: str = "interval=0.2") -> tuple[http.client.HTTPConnection, http.client.HTTPResponse]:
    parts = urlsplit(base)
    connection = http.client.HTTPConnection(parts.hostname, parts.port, timeout=10)
    connection.request("GET", f"/api/v1/live?{query}")
    response = connection.getresponse()
    assert response.status == 200 and response.getheader("content-type").startswith("text/event-stream")
    return connection, response


def test_live_stream_sends_vehicles_and_kpis_and_ends_on_disconnect(small_db: map_data.MapData) -> None:
    with running_server(small_db.database_url) as (base, server):
        connection, response = open_stream(base)
        events = dict(read_event(response) for _ in range(4))
        placed = {v["vehicle_id"] for v in events["vehicles"]["vehicles"] if v["lon"] is not None}
        assert placed == {f"V{201 + k}" for k in range(8)}
        assert events["summary"]["segments_low"]["today"] > 0
        streams = server.config.app.state.live_streams
        assert streams.count() == 1
        response.close()  # the client goes away
        connection.close()
        deadline = time.monotonic() + 5
        while streams.count() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert streams.count() == 0


def test_live_stream_ends_when_the_server_shuts_down(small_db: map_data.MapData) -> None:
    ended = threading.Event()
    with running_server(small_db.database_url) as (base, server):
        connection, response = open_stream(base, "interval=30")
        assert read_event(response)[0] == "vehicles"

        def drain() -> None:
            try:
                while response.readline():
                    pass
            finally:
                ended.set()

        threading.Thread(target=drain, daemon=True).start()
        started = time.monotonic()
    # running_server has asked uvicorn to stop and joined its thread (it raises if that took > 15 s).
    assert time.monotonic() - started < 10
    assert ended.wait(5), "the stream did not end with the server"
    response.close()
    connection.close()


def test_map_layers_on_each_database(database_url: str) -> None:
    """The lean queries (geometry cast to text, SQL baselines, FILTER counts) on SQLite and PostgreSQL."""
    import datetime as dt

    from backend.network.files import parse_network
    from backend.storage import migrate, network_store
    from backend.storage.db import make_engine, session_factory, transaction
    from tests.backend.network.geometry import ORIGIN, feature, straight

    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    day = dt.date(2026, 11, 2)
    with transaction(session_factory(engine)) as session:
        lines = parse_network({"type": "FeatureCollection", "features": [feature("MAP1", straight(ORIGIN, 0.0, 1000.0))]}).lines
        network_store.import_lines(session, lines, 200.0, dt.datetime.now(dt.UTC))
        segments = {s.segment_id: s for s in network_store.list_segments(session)}
        low, dry = segments["MAP1:0000200-0000400"], segments["MAP1:0000400-0000600"]
        map_data._known_pass(session, low, "A1", map_data.local(day, 6, 10), (0.04, 0.05, 0.04, 0.05))
        map_data._known_pass(session, dry, "A1", map_data.local(day, 6, 11), (0.3, 0.31, 0.3))
        for k in range(4):  # low here on 4 days this time last year: expected
            map_data._known_pass(session, low, "B2", map_data.local(day - dt.timedelta(days=365 + k), 7, 0), (0.05,) * 3)
    engine.dispose()
    with TestClient(create_app(Settings(database_url=database_url))) as test_client:
        network = test_client.get("/api/v1/map/network").json()["segments"]
        assert [s[0] for s in network] == sorted(segments) and network[0][4]["type"] == "LineString"
        rows = rows_by_id(test_client.get("/api/v1/map/daily", params={"date": str(day)}).json())
        assert set(rows) == {low.segment_id, dry.segment_id}
        assert (rows[low.segment_id]["band"], rows[low.segment_id]["status"]) == ("very_poor", "expected")
        assert (rows[low.segment_id]["baseline_days_observed"], rows[low.segment_id]["baseline_days_low"]) == (4, 4)
        assert rows[dry.segment_id]["status"] == "good"
        hour = rows_by_id(test_client.get("/api/v1/map/daily", params={"date": str(day), "hour": 6}).json())
        assert hour[low.segment_id]["n_vehicles"] == 1 and hour[low.segment_id]["low_hours"] == 1 << 6
        summary = test_client.get("/api/v1/summary", params={"date": str(day)}).json()
        assert summary["segments_low"] == {"today": 1, "last_week": 0} and summary["segments_observed"]["today"] == 2


def test_live_stream_ends_after_max_s_and_asks_to_reconnect(small_db: map_data.MapData) -> None:
    with running_server(small_db.database_url) as (base, _server):
        connection, response = open_stream(base, "interval=0.3&max_s=1")
        started = time.monotonic()
        body = response.read().decode()  # to the end of the stream
        assert time.monotonic() - started < 5
        assert body.startswith("retry: ") and body.count("event: vehicles") >= 2
        response.close()
        connection.close()
