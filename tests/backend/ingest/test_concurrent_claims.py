"""Two workers storing the same frames at the same moment: each frame is counted once.

This is the hand-over case of sharded ingest (docs/scale_out.md): for a moment two workers may
both hold a vehicle's frames. Two sinks on separate engines (separate connections, as two
processes have, set up as ``adhesion ingest`` sets its engine up) race batch by batch on SQLite
and on PostgreSQL; the ledger's unique key lets one claim win and the other see a duplicate,
and no batch fails.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from zoneinfo import ZoneInfo

import pytest
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session, sessionmaker

from backend.ingest.sink import BatchResult, IngestSink
from backend.storage.models import FrameLedgerEntry, Vehicle, VehicleBoot

from backend.storage.db import sqlite_writers_take_turns
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.estimators import production_specs
from backend.storage import migrate
from backend.storage.db import make_engine, session_factory
from backend.storage.segment_index import SegmentIndex

from .test_live_ingest import frame

VEHICLES = ("168001", "168002", "168003")
FRAMES = 24
BATCH = 6


def worker_engine(url: str, *, take_turns: bool = True) -> Engine:
    engine = make_engine(url)
    if take_turns:
        sqlite_writers_take_turns(engine)
    return engine


def sink_of(engine: Engine) -> IngestSink:
    sessions = session_factory(engine)
    with sessions() as session:
        segments = SegmentIndex.load(session)
    return IngestSink(sessions, matcher=None, segments=segments, calibrations=Calibrations(), specs=production_specs(),
                      zone=ZoneInfo("Europe/London"), low_threshold=0.09)


@pytest.fixture
def two_sinks(database_url: str) -> Iterator[tuple[IngestSink, IngestSink, sessionmaker[Session]]]:
    migrate.upgrade(database_url)
    engines = [worker_engine(database_url), worker_engine(database_url)]
    try:
        yield sink_of(engines[0]), sink_of(engines[1]), session_factory(engines[0])
    finally:
        for engine in engines:
            engine.dispose()


def batches_of(frames: dict, vehicles: tuple[str, ...]) -> list[list]:  # type: ignore[type-arg]
    ordered = [frames[(v, seq)] for seq in range(FRAMES) for v in vehicles]
    return [ordered[i:i + BATCH * len(vehicles)] for i in range(0, len(ordered), BATCH * len(vehicles))]


def race(sinks: tuple[IngestSink, IngestSink], orders: tuple[tuple[str, ...], tuple[str, ...]] = (VEHICLES, VEHICLES)) -> list[BatchResult]:
    """Both sinks store every batch, starting each batch together."""
    frames = {(v, seq): frame(seq, vehicle=v) for seq in range(FRAMES) for v in VEHICLES}  # one copy: same content
    work = {id(sinks[0]): batches_of(frames, orders[0]), id(sinks[1]): batches_of(frames, orders[1])}
    barrier = threading.Barrier(2)
    results: list[BatchResult] = []
    errors: list[BaseException] = []
    lock = threading.Lock()

    def worker(sink: IngestSink) -> None:
        try:
            for batch in work[id(sink)]:
                barrier.wait(timeout=30)
                result = sink.process(batch)
                with lock:
                    results.append(result)
        except BaseException as exc:  # reported below: a thread's exception would vanish
            errors.append(exc)
            barrier.abort()

    threads = [threading.Thread(target=worker, args=(sink,)) for sink in sinks]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    assert not errors, errors
    return results


def test_concurrent_claims_of_the_same_frames_count_each_frame_once(two_sinks) -> None:
    a, b, sessions = two_sinks
    results = race((a, b))
    total = FRAMES * len(VEHICLES)
    assert not any(r.failed for r in results), [r.failed for r in results]
    assert sum(r.accepted for r in results) == total
    assert sum(r.duplicate for r in results) == total and sum(r.conflict for r in results) == 0
    with sessions() as session:
        assert session.scalar(select(func.count()).select_from(FrameLedgerEntry)) == total
        rows = session.scalars(select(Vehicle)).all()
        assert {v.vehicle_id: (v.frames_accepted, v.frames_duplicate) for v in rows} == {v: (FRAMES, FRAMES) for v in VEHICLES}
        seen = session.scalars(select(VehicleBoot.frames_seen)).all()
        assert sorted(seen) == [FRAMES] * len(VEHICLES)  # one boot row per vehicle, each frame once


# The sink locks a batch's vehicles in sorted order, so opposite arrival orders cannot deadlock.
@pytest.mark.parametrize("url_fixture", ["sqlite_url", pytest.param("postgres_url", marks=pytest.mark.postgres)])
def test_opposite_vehicle_orders_lose_nothing(url_fixture: str, request: pytest.FixtureRequest) -> None:
    url = request.getfixturevalue(url_fixture)
    migrate.upgrade(url)
    engines = [worker_engine(url), worker_engine(url)]
    try:
        a, b = sink_of(engines[0]), sink_of(engines[1])
        results = race((a, b), (VEHICLES, VEHICLES[::-1]))
    finally:
        for engine in engines:
            engine.dispose()
    assert not any(r.failed for r in results), [r.failed for r in results]
    assert sum(r.accepted for r in results) == FRAMES * len(VEHICLES)
