"""The live path under load: overload is counted, never silent; estimates are stored with the frame
that completes them; the estimator kernels are compiled before the first frame."""

from __future__ import annotations

import datetime as dt
import subprocess
import sys
import threading
from zoneinfo import ZoneInfo

import pytest
from sqlalchemy import select

from backend.codec import encode_frame, frame_key
from backend.core.clock import ManualClock
from backend.ingest.service import IngestService
from backend.ingest.sink import BatchResult, IngestSink
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.estimators import production_specs
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage import migrate
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.models import Estimate, Line, Pass, Segment
from backend.storage.segment_index import SegmentIndex
from backend.transport.memory import MemoryTransport

from ..transport.contract import wait_for
from .test_live_ingest import frame


class _StuckSink:
    """A sink whose first batch waits until released (a database that stalls)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.entered = threading.Event()
        self.frames = 0

    def process(self, frames, rejections=()):  # type: ignore[no-untyped-def]
        self.entered.set()
        self.release.wait(10)
        self.frames += len(frames)
        return BatchResult(accepted=len(frames))

    def close(self) -> None:  # the service closes its sink when it stops
        pass

    def flush(self, vehicle=None) -> int:  # type: ignore[no-untyped-def]
        return 0

    def forget(self, vehicle) -> None:  # type: ignore[no-untyped-def]
        pass


def test_a_full_queue_drops_and_counts_instead_of_blocking_forever() -> None:
    transport = MemoryTransport()
    sink = _StuckSink()
    service = IngestService(transport, sink, batch_max=1, batch_interval_s=0.01, queue_max=3, overload_block_s=0.05)  # type: ignore[arg-type]
    service.start()
    try:
        key = frame_key("chiltern", "168001")
        transport.publish(key, encode_frame(frame(0)))
        assert sink.entered.wait(5)  # the worker holds frame 0
        for seq in range(1, 9):
            transport.publish(key, encode_frame(frame(seq)))  # 3 fit in the queue, 5 do not
        assert service.metrics.frames_dropped_overload == 5
        sink.release.set()
        assert wait_for(lambda: service.metrics.frames_accepted == 4, 5.0)
    finally:
        sink.release.set()
        service.stop()
    m = service.metrics
    assert m.frames_received == 9 == m.frames_accepted + m.frames_dropped_overload
    assert 'adhesion_frames_total{outcome="dropped_overload"} 5' in m.prometheus()


class _CountingSink(_StuckSink):
    """A stuck sink that also keeps the size of each batch it was given."""

    def __init__(self) -> None:
        super().__init__()
        self.batches: list[int] = []

    def process(self, frames, rejections=()):  # type: ignore[no-untyped-def]
        self.batches.append(len(frames) + len(rejections))
        return super().process(frames, rejections)


def test_frames_that_queued_during_a_batch_are_taken_without_waiting_another_interval() -> None:
    """A batch closes an interval after its oldest frame arrived, not after it was started.

    On a clock the test moves: frames 2–4 arrive while the first batch is stuck, and the clock then
    passes their interval (an hour). They must be stored at once, in batches of ``batch_max``, not
    an hour later.
    """
    clock = ManualClock(dt.datetime.now(dt.UTC))
    transport = MemoryTransport()
    sink = _CountingSink()
    service = IngestService(transport, sink, clock=clock, batch_max=2, batch_interval_s=3600.0)  # type: ignore[arg-type]
    service.start()
    try:
        key = frame_key("chiltern", "168001")
        for seq in (0, 1):
            transport.publish(key, encode_frame(frame(seq)))
        assert sink.entered.wait(5)  # batch_max closed the first batch, which is stuck
        for seq in (2, 3, 4):
            transport.publish(key, encode_frame(frame(seq)))
        clock.advance(7200.0)
        sink.release.set()
        assert wait_for(lambda: sum(sink.batches) == 5, 10.0), sink.batches
    finally:
        sink.release.set()
        service.stop()
    assert sink.batches == [2, 2, 1]


T0_NS = 1_800_000_000 * 1_000_000_000


@pytest.fixture
def placed_sink(sqlite_url: str):
    migrate.upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    sessions = session_factory(engine)
    with transaction(sessions) as session:
        session.add(Line(line_id="TST", name="test", from_m=0.0, to_m=400.0, length_m=400.0, geometry={}, vertex_chainage_m=[],
                         content_hash="x", imported_at=dt.datetime.now(dt.UTC)))
        session.flush()
        for start in (0, 200):
            session.add(Segment(segment_id=f"TST:{start:07d}-{start + 200:07d}", line_id="TST", from_m=start, to_m=start + 200.0, geometry={}))
    with sessions() as session:
        segments = SegmentIndex.load(session)
    sink = IngestSink(sessions, matcher=None, segments=segments, calibrations=Calibrations(), specs=production_specs(),
                      zone=ZoneInfo("Europe/London"), low_threshold=0.09)
    yield sink, sessions
    engine.dispose()


def _record(seq: int) -> EstimateRecord:
    return EstimateRecord(time_ns=T0_NS + seq * 1_000_000_000, fleet="chiltern", vehicle_id="168001", line_id="TST",
                          chainage_m=50.0 * seq, direction="increasing", speed_mps=50.0, mu=0.2, confidence=0.5, band="medium",
                          per_estimator={"model": 0.2}, calibration_id="test")


def test_estimates_are_stored_with_their_frame_and_linked_when_the_pass_ends(placed_sink, monkeypatch: pytest.MonkeyPatch) -> None:
    sink, sessions = placed_sink
    frames = [frame(seq, t0_ns=T0_NS + seq * 1_000_000_000) for seq in range(7)]
    sink.process(frames[:1])
    stream = sink._vehicles[("chiltern", "168001")].stream
    monkeypatch.setattr(stream, "push", lambda f: [_record(f.seq)] if f.seq >= 1 else [])
    for seq in (1, 2, 3):  # chainage 50, 100, 150: segment 0-200, pass open
        result = sink.process(frames[seq:seq + 1])
        assert result.completing == [("chiltern", "168001", "boot-a", seq)]
        with sessions() as session:
            rows = session.execute(select(Estimate.time, Estimate.segment_id, Estimate.pass_id)).all()
        assert len(rows) == seq and all(r.pass_id is None and r.segment_id == "TST:0000000-0000200" for r in rows)
    result = sink.process(frames[5:7])  # chainage 250, 300: the first pass has ended
    assert result.passes == 1 and len(result.completing) == 2
    with sessions() as session:
        passes = session.scalars(select(Pass)).all()
        linked = session.execute(select(Estimate.segment_id, Estimate.pass_id).order_by(Estimate.time)).all()
    assert [(p.segment_id, p.n_obs) for p in passes] == [("TST:0000000-0000200", 3)]
    assert linked == [("TST:0000000-0000200", passes[0].id)] * 3 + [("TST:0000200-0000400", None)] * 2
    sink.flush()  # shutdown: the open pass is stored and linked too
    with sessions() as session:
        assert session.scalars(select(Estimate.pass_id).where(Estimate.pass_id.is_(None))).all() == []


def test_warm_up_compiles_the_estimator_and_sensor_health_kernels_before_any_frame() -> None:
    # Run in a fresh interpreter: in this one another test may have compiled them already.
    script = (
        "from backend.ingest.runtime import warm_up_estimators\n"
        "from backend.pipeline.calibrations import Calibrations\n"
        "from estimator import health\n"
        "from estimator.estimation import model_based, multiple_model\n"
        "kernels = (model_based._recursion, multiple_model._bank_quad_kernel, health._row_counts, health._update_kernel)\n"
        "before = [len(k.signatures) for k in kernels]\n"
        "seconds = warm_up_estimators(Calibrations.from_paths([]))\n"
        "print(before, [len(k.signatures) for k in kernels], seconds > 0)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[0] == "[0, 0, 0, 0] [1, 1, 1, 1] True"
