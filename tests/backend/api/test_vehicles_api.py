"""GET /api/v1/vehicles: counters from the database (frames_missing derived) and sensor health."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.core.config import Settings

from ..pipeline.conftest import noise_frame, sinks  # noqa: F401 - the sinks fixture, shared with the pipeline tests


@pytest.fixture
def client(database_url: str, sinks) -> Iterator[tuple[TestClient, Any]]:  # type: ignore[no-untyped-def]  # noqa: F811
    new_sink, _ = sinks
    with TestClient(create_app(Settings(database_url=database_url))) as test_client:
        yield test_client, new_sink


def by_id(client: TestClient) -> dict[str, dict[str, Any]]:
    response = client.get("/api/v1/vehicles")
    assert response.status_code == 200, response.text
    return {v["vehicle_id"]: v for v in response.json()["vehicles"]}


def test_sensor_health_and_counters(client) -> None:  # type: ignore[no-untyped-def]
    api, new_sink = client
    sink = new_sink()
    sink.process([noise_frame(s, vehicle="HEALTHY") for s in (0, 1, 2, 5, 5)])
    sink.process([noise_frame(s, vehicle="BADGYRO", dead="b2.wz") for s in range(6)])
    vehicles = by_id(api)
    healthy, bad = vehicles["HEALTHY"], vehicles["BADGYRO"]
    assert (healthy["sensor_health"], healthy["unhealthy_channels"]) == ("ok", [])
    assert (healthy["frames_accepted"], healthy["frames_duplicate"], healthy["frames_missing"]) == (4, 1, 2)
    assert bad["sensor_health"] == "degraded"
    assert [(c["channel"], c["fault"], c["since"]) for c in bad["unhealthy_channels"]] == [("b2.wz", "dead", "2025-12-06T05:46:42Z")]
    assert bad["unhealthy_channels"][0]["detail"]
    # a late frame that fills the gap lowers the count, read from the database
    new_sink().process([noise_frame(s, vehicle="HEALTHY") for s in (3, 4)])
    assert by_id(api)["HEALTHY"]["frames_missing"] == 0


def test_a_vehicle_known_only_from_rejections_is_unknown(client) -> None:  # type: ignore[no-untyped-def]
    from backend.codec import RejectReason, Rejection

    api, new_sink = client
    new_sink().process([], [Rejection(RejectReason.UNDECODABLE, "not msgpack", fleet="chiltern", vehicle_id="GHOST")])
    ghost = by_id(api)["GHOST"]
    assert (ghost["sensor_health"], ghost["unhealthy_channels"], ghost["frames_missing"]) == ("unknown", [], 0)
    assert ghost["frames_rejected"] == 1
