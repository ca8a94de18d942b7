"""What the backfilled history looks like with ideal estimators: autumn lows at the gel sites, mostly
at dawn; the daily and seasonal maps' status and counts."""

from __future__ import annotations

import datetime as dt
from types import SimpleNamespace

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from backend.api.app import create_app
from backend.core.config import Settings
from backend.fleet.backfill.aggregate import quantiles
from backend.fleet.backfill.runner import backfill
from backend.fleet.publisher import make_fleet
from backend.simulate.gel_sites import gel_site_patches
from backend.storage import histogram, migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.models import Segment

from ..storage.day_hours import hour_records
from .conftest import LONDON, TODAY

DAYS = (dt.date(2026, 10, 20), dt.date(2026, 10, 22))


@pytest.fixture
def backfilled(sqlite_url: str, demo_lines, ideal_library) -> str:
    migrate.upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    factory = session_factory(engine)
    vehicles = make_fleet(demo_lines, 2, LONDON)
    with transaction(factory) as session:
        used = {v.line.line_id for v in vehicles}
        network_store.import_lines(session, [line for line in demo_lines if line.line_id in used], 200.0, dt.datetime(2026, 1, 1, tzinfo=dt.UTC))
    backfill(factory, vehicles, ideal_library, fleet="demo", first_day=DAYS[0], last_day=DAYS[1], timezone="Europe/London",
             low_threshold=0.09, raw_retention_days=1, workers=1, today=TODAY)
    engine.dispose()
    return sqlite_url


def _near_gel_site(line_id: str, from_m: float, to_m: float) -> bool:
    patches = gel_site_patches(line_id, "increasing", 0.05) + gel_site_patches(line_id, "decreasing", 0.05)
    return any(p.from_m < to_m and from_m < p.to_m for p in patches)


def test_autumn_lows_sit_at_the_gel_sites_and_peak_at_dawn(backfilled: str) -> None:
    engine = make_engine(backfilled)
    with session_factory(engine)() as session:
        segments = {s.segment_id: s for s in session.scalars(select(Segment))}
        hours = [h for h in hour_records(session) if h.direction == "both"]
    engine.dispose()
    rows = [SimpleNamespace(hour=h.hour, line_id=segments[h.segment_id].line_id, from_m=segments[h.segment_id].from_m,
                            to_m=segments[h.segment_id].to_m) for h in hours]
    p10 = quantiles(np.stack([h.counts for h in hours]), 0.1)
    low = p10 < 0.09
    gel = np.array([_near_gel_site(r.line_id, r.from_m, r.to_m) for r in rows])
    dawn = np.array([5 <= r.hour < 10 for r in rows])
    assert gel.sum() > 50 and (~gel).sum() > 500
    assert low[gel].mean() > 0.3  # leaf season: most gel-site hours are contaminated
    assert low[~gel].mean() < 0.02  # away from them the railhead is dry, damp or wet, not that low
    assert low[gel & dawn].mean() > low[gel & ~dawn].mean()  # contamination is likelier at dawn


def test_daily_map_status_without_a_baseline(backfilled: str) -> None:
    with TestClient(create_app(Settings(database_url=backfilled))) as client:
        body = client.get("/api/v1/adhesion/daily", params={"date": DAYS[1].isoformat()}).json()
        features = [f["properties"] for f in body["features"]]
        assert len(features) > 100
        statuses = {f["status"] for f in features if f["mu_p10"] < 0.09}
        assert statuses == {"reportable"}  # low, and no earlier year says it is usual here
        assert {f["status"] for f in features if f["mu_p10"] >= 0.09} == {"good"}
        assert all(f["baseline_days_observed"] == 0 for f in features)
        assert any(f["low_hours"] for f in features)
        seasonal = client.get("/api/v1/adhesion/seasonal", params={"from": DAYS[0].isoformat(), "to": DAYS[1].isoformat()}).json()
        assert max(f["properties"]["days_observed"] for f in seasonal["features"]) == 3


def test_vectorised_quantiles_match_the_histogram_module() -> None:
    rng = np.random.default_rng(5)
    counts = rng.integers(0, 4, size=(200, histogram.N_BINS)) * (rng.random((200, histogram.N_BINS)) < 0.2)
    counts[0] = 0
    counts[1] = 0
    counts[1, 7] = 3
    for q in (0.1, 0.5, 0.9):
        expected = [histogram.quantile(row.astype(np.uint32), q) for row in counts]
        np.testing.assert_allclose(quantiles(counts, q), expected, rtol=1e-12, equal_nan=True)
