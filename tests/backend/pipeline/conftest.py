"""Ingest sinks on one freshly migrated database (several of them: workers, or a restart)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from zoneinfo import ZoneInfo

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.codec import Frame
from backend.ingest.sink import IngestSink
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.estimators import production_specs
from backend.storage import migrate
from backend.storage.db import make_engine, session_factory
from backend.storage.models import Vehicle
from backend.storage.segment_index import SegmentIndex

T0_NS = 1_765_000_000_000_000_000  # 2025-12-06, any fixed time: frames are off the map anyway
CHANNELS = ("b1.ay", "b1.wz", "b2.ay", "b2.wz", "c.ay", "c.wz", "w1.ay", "w1.wz")


def noise_frame(seq: int, *, vehicle: str = "168001", boot: str = "boot-a", dead: str | None = None) -> Frame:
    """A one-second frame of plausible sensor noise (0.05 m/s², 2e-3 rad/s); ``dead`` reads zero."""
    rng = np.random.default_rng(seq)
    sigma = np.array([[0.05 if name.endswith("ay") else 2e-3] for name in CHANNELS])
    samples = rng.normal(0.0, 1.0, (len(CHANNELS), 200)) * sigma
    if dead is not None:
        samples[CHANNELS.index(dead)] = 0.0
    return Frame(
        fleet="chiltern", vehicle_id=vehicle, vehicle_class="mbv1", boot_id=boot, seq=seq,
        t0_ns=T0_NS + seq * 1_000_000_000, rate_hz=200.0, channels=CHANNELS, samples=samples.astype(np.float32),
        speed_mps=30.0, lat=51.6, lon=-0.55,
    )


SinkFactory = Callable[[], IngestSink]


@pytest.fixture
def sinks(database_url: str) -> Iterator[tuple[SinkFactory, sessionmaker[Session]]]:
    """A factory of sinks on one database (each a separate worker, or the same one restarted)."""
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    sessions = session_factory(engine)

    def new_sink() -> IngestSink:
        with sessions() as session:
            segments = SegmentIndex.load(session)
        return IngestSink(sessions, matcher=None, segments=segments, calibrations=Calibrations(), specs=production_specs(),
                          zone=ZoneInfo("Europe/London"), low_threshold=0.09)

    try:
        yield new_sink, sessions
    finally:
        engine.dispose()


def stored_vehicle(sessions: sessionmaker[Session], vehicle_id: str = "168001") -> Vehicle:
    with sessions() as session:
        return session.scalars(select(Vehicle).where(Vehicle.vehicle_id == vehicle_id)).one()
