"""The daily and seasonal GeoJSON bodies, now written as text, are the JSON the routes' dicts gave.

The reference is the code these replaced: the daily map's SQL join (ordered in SQL) with the
baselines counted in Python, the seasonal map summed from the day rows, and the routes' dicts
serialised the way FastAPI serialises a ``dict[str, Any]`` return value (pydantic's
``dump_json``: NaN as null).
"""

from __future__ import annotations

import datetime as dt
import json
import math
import random
from collections import defaultdict
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import TypeAdapter
from sqlalchemy import select

from backend.api.app import create_app
from backend.api.routes import adhesion
from backend.core.config import Settings
from backend.network.files import parse_network
from backend.storage import hourly_map, maps_store, migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.models import Segment, SegmentDayRollup
from estimator.estimation.bands import band_of

from ..network.geometry import ORIGIN, feature, straight
from .test_maps_api import LONDON, add_pass

THRESHOLD = 0.09  # Settings' default, which the app below runs with
DAY = dt.date(2026, 11, 2)
ADAPTER = TypeAdapter(dict[str, Any])


def as_fastapi(body: dict[str, Any]) -> Any:
    return json.loads(ADAPTER.dump_json(ADAPTER.validate_python(body)))


def reference_daily(session, day: dt.date, direction: str) -> list[dict[str, Any]]:
    """The features as the route built them from the previous maps_store.daily."""
    r = SegmentDayRollup
    rows = session.execute(
        select(Segment, r.mu_min, r.mu_p10, r.mu_median, r.n_obs, r.n_passes, r.n_vehicles, r.low_hours)
        .join(Segment, Segment.segment_id == r.segment_id).where(r.local_day == day, r.direction == direction)
        .order_by(Segment.line_id, Segment.from_m)
    ).all()
    baseline: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for start, end in maps_store.baseline_windows(day):
        for segment_id, p10 in session.execute(select(r.segment_id, r.mu_p10).where(r.local_day.between(start, end), r.direction == direction)):
            baseline[segment_id][0] += 1
            baseline[segment_id][1] += int(p10 < THRESHOLD)
    out = []
    for segment, mu_min, p10, median, n_obs, n_passes, n_vehicles, low_hours in rows:
        days, low = baseline.get(segment.segment_id, (0, 0))
        out.append(_daily_feature(segment, mu_min, p10, median, n_obs, n_passes, n_vehicles,
                                  [h for h in range(24) if low_hours >> h & 1], days, low))
    return out


def _daily_feature(segment, mu_min, p10, median, n_obs, n_passes, n_vehicles, low_hours, days, low) -> dict[str, Any]:
    return {
        "type": "Feature", "id": segment.segment_id, "geometry": segment.geometry,
        "properties": {
            **adhesion.segment_properties(segment),
            "mu_min": round(mu_min, 4), "mu_p10": round(p10, 4), "mu_median": round(median, 4),
            "n_obs": n_obs, "n_passes": n_passes, "n_vehicles": n_vehicles, "band": band_of(p10), "low_hours": low_hours,
            "status": adhesion.status(p10, THRESHOLD, days, low), "baseline_days_observed": days, "baseline_days_low": low,
        },
    }


def reference_seasonal(session, first: dt.date, last: dt.date, direction: str) -> list[dict[str, Any]]:
    return [{
        "type": "Feature", "id": row.segment.segment_id, "geometry": row.segment.geometry,
        "properties": {
            **adhesion.segment_properties(row.segment), "days_observed": row.days_observed, "days_low": row.days_low,
            "low_fraction": round(row.days_low / row.days_observed, 4), "mu_p10": round(row.mu_p10, 4), "band": band_of(row.mu_p10),
        },
    } for row in maps_store.seasonal_from_days(session, first, last, direction, THRESHOLD)]


@pytest.fixture
def app(database_url: str):  # type: ignore[no-untyped-def]
    """Two lines of five segments; 20 days of passes this year and a week of them last year."""
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    lines = parse_network({"type": "FeatureCollection", "features": [
        feature("MAP1", straight(ORIGIN, 0.0, 1000.0)), feature("MAP0", straight((ORIGIN[0], ORIGIN[1] + 0.01), 90.0, 1000.0)),
    ]}).lines
    rng = random.Random(4)
    with transaction(session_factory(engine)) as session:
        network_store.import_lines(session, lines, 200.0, dt.datetime(2025, 1, 1, tzinfo=dt.UTC))
        segments = list(session.scalars(select(Segment.segment_id)))
        days = [DAY - dt.timedelta(days=k) for k in range(20)] + [DAY - dt.timedelta(days=365 + k) for k in range(-3, 4)]
        for day in days:
            for k, segment in enumerate(segments):
                if rng.random() < 0.3:
                    continue  # not every segment every day: the seasonal probes and the exact ends both run
                start = dt.datetime.combine(day, dt.time(rng.choice((5, 6, 9, 14)), rng.randint(0, 59)), tzinfo=LONDON).astimezone(dt.UTC)
                centre = 0.05 if rng.random() < 0.3 else 0.25
                mus = [max(0.006, rng.gauss(centre, centre / 4)) for _ in range(rng.randint(3, 8))]
                add_pass(session, f"V{k % 3}", segment, start, mus, direction=rng.choice(("increasing", "decreasing")))
    with TestClient(create_app(Settings(database_url=database_url))) as client:
        yield client, session_factory(engine)
    engine.dispose()


def body(client: TestClient, path: str, params: dict[str, Any]) -> dict[str, Any]:
    response = client.get(path, params=params)
    assert response.status_code == 200 and response.headers["content-type"] == "application/json"
    return response.json()


@pytest.mark.parametrize("direction", [None, "increasing", "decreasing"])
@pytest.mark.parametrize("in_list", [True, False])
def test_daily_body_is_the_previous_json(app, monkeypatch: pytest.MonkeyPatch, direction: str | None, in_list: bool) -> None:
    client, factory = app
    if not in_list:  # more segments observed than the IN-list limit: every segment is read
        monkeypatch.setattr(maps_store, "_IN_LIST_LIMIT", 0)
    wanted = direction or "both"
    with factory() as session:
        for day in (DAY, DAY - dt.timedelta(days=3), DAY - dt.timedelta(days=40)):
            params = {"date": day.isoformat(), **({"direction": direction} if direction else {})}
            got = body(client, "/api/v1/adhesion/daily", params)
            features = reference_daily(session, day, wanted)
            expected = as_fastapi({"type": "FeatureCollection", "date": day.isoformat(), "timezone": "Europe/London",
                                   "direction": wanted, "hour": None, "low_threshold": THRESHOLD, "features": features})
            assert got == expected
            assert list(got) == list(expected) and all(list(g["properties"]) == list(e["properties"])
                                                       for g, e in zip(got["features"], expected["features"], strict=True))
            if day == DAY:
                assert len(got["features"]) >= 3
                assert any(f["properties"]["baseline_days_observed"] > 0 for f in got["features"])  # last year's days count
                assert {f["properties"]["status"] for f in got["features"]} >= {"good"}


def test_daily_rows_are_the_previous_rows(app) -> None:
    _, factory = app
    with factory() as session:
        rows = maps_store.daily(session, DAY, "both", THRESHOLD)
        expected = reference_daily(session, DAY, "both")
    assert [(r.segment.segment_id, r.segment.geometry, round(r.mu_p10, 4), r.low_hours, r.baseline_days, r.baseline_low_days)
            for r in rows] == [(f["id"], f["geometry"], f["properties"]["mu_p10"], f["properties"]["low_hours"],
                                f["properties"]["baseline_days_observed"], f["properties"]["baseline_days_low"]) for f in expected]


def test_daily_hour_body_is_the_previous_json(app) -> None:
    client, factory = app
    with factory() as session:
        for hour in (5, 6, 14):
            got = body(client, "/api/v1/adhesion/daily", {"date": DAY.isoformat(), "hour": hour})
            features = [_daily_feature(r.segment, r.mu_min, r.mu_p10, r.mu_median, r.n_obs, r.n_passes, r.n_vehicles, r.low_hours,
                                       r.baseline_days, r.baseline_low_days)
                        for r in hourly_map.daily_hour(session, DAY, hour, "both", THRESHOLD, LONDON)]
            assert got == as_fastapi({"type": "FeatureCollection", "date": DAY.isoformat(), "timezone": "Europe/London",
                                      "direction": "both", "hour": hour, "low_threshold": THRESHOLD, "features": features})


@pytest.mark.parametrize("direction", [None, "increasing"])
def test_seasonal_body_is_the_previous_json(app, direction: str | None) -> None:
    client, factory = app
    wanted = direction or "both"
    with factory() as session:
        for first, last in ((DAY - dt.timedelta(days=19), DAY), (DAY - dt.timedelta(days=10), DAY - dt.timedelta(days=4)),
                            (DAY - dt.timedelta(days=400), DAY), (DAY - dt.timedelta(days=368), DAY - dt.timedelta(days=300))):
            params = {"from": first.isoformat(), "to": last.isoformat(), **({"direction": direction} if direction else {})}
            got = body(client, "/api/v1/adhesion/seasonal", params)
            expected = as_fastapi({"type": "FeatureCollection", "from": first.isoformat(), "to": last.isoformat(),
                                   "timezone": "Europe/London", "direction": wanted, "low_threshold": THRESHOLD,
                                   "features": reference_seasonal(session, first, last, wanted)})
            assert got == expected and len(got["features"]) >= 3


def test_every_range_of_the_running_sums_equals_the_day_rows(app) -> None:
    """Exact end rows where the segment was observed on the boundary days, probes elsewhere."""
    _, factory = app
    days = [DAY - dt.timedelta(days=k) for k in range(22)]
    with factory() as session:
        for first in days:
            for last in days:
                if first <= last:
                    assert maps_store.seasonal(session, first, last, "both", THRESHOLD) == \
                        maps_store.seasonal_from_days(session, first, last, "both", THRESHOLD)


def test_non_finite_values_are_null_as_fastapi_wrote_them() -> None:
    nan, inf = math.nan, math.inf
    head = adhesion._feature_head("S:0-200", "S", 0.04, 200.0, '{"type": "LineString", "coordinates": [[NaN, 51.0], [0.1, Infinity]]}')
    text = adhesion._daily_feature(head, nan, inf, 0.123456, 3, 1, 1, "[]", THRESHOLD, 0, 0) + "}"
    segment = maps_store.SegmentView("S:0-200", "S", 0.04, 200.0, '{"type": "LineString", "coordinates": [[0.0, 51.0], [0.1, 51.0]]}')
    reference = as_fastapi(_daily_feature(segment, nan, inf, 0.123456, 3, 1, 1, [], 0, 0))
    got = json.loads(text[:-1])
    assert got["geometry"] == {"type": "LineString", "coordinates": [[None, 51.0], [0.1, None]]}
    assert {k: v for k, v in got.items() if k != "geometry"} == {k: v for k, v in reference.items() if k != "geometry"}
    assert got["properties"]["mu_min"] is None and got["properties"]["band"] is None and got["properties"]["mu_median"] == 0.1235


def test_fast_daily_features_equal_the_general_form() -> None:
    """The inline f-string of _day_features and _daily_feature write the same text."""
    rng = random.Random(2)
    segments = [(f"L:{k}", "L", k * 200.0, k * 200.0 + 200.0, '{"type":"LineString","coordinates":[[0,51],[0.1,51]]}') for k in range(300)]
    values = [0.03125, 0.09375, 0.00005, 0.00015, 0.12345, 0.0, 1.0, 0.99995, 1e-9] + [rng.random() * 0.4 for _ in range(291)]
    stats = {s[0]: (s[0], values[k], values[-k - 1], rng.random(), rng.randint(1, 900), 3, 2, rng.choice((0, 1 << 6, 3 << 5)))
             for k, s in enumerate(segments)}
    baseline = {s[0]: (rng.randint(0, 9), rng.randint(0, 3)) for s in segments[::2]}
    fast = adhesion._day_features(maps_store.DayParts(segments, stats, baseline), THRESHOLD)
    general = []
    for segment in segments:
        row = stats[segment[0]]
        days, low = baseline.get(segment[0], (0, 0))
        general.append(adhesion._daily_feature(adhesion._feature_head(*segment), *row[1:7], adhesion._hours_json(row[7]), THRESHOLD, days, low))
    assert fast == general
    assert json.loads(fast[6])["properties"]["low_hours"] in ([], [6], [5, 6])


def test_feature_head_is_the_same_for_a_stored_row_and_an_orm_segment(app) -> None:
    _, factory = app
    with factory() as session:
        view = maps_store.daily(session, DAY, "both", THRESHOLD)[0].segment
        orm = session.get(Segment, view.segment_id)
        assert orm is not None
        assert adhesion.feature_head(orm) == adhesion.feature_head(view)
        assert json.loads(adhesion.feature_head(orm) + "}}")["geometry"] == orm.geometry
