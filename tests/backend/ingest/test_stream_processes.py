"""Estimators in child processes (ADHESION_ESTIMATOR_PROCESSES): the same estimates as in the
worker's own thread, a lost child costs only its vehicles' batch, and nothing outlives close()."""

from __future__ import annotations

import math
import os
import signal
import sqlite3
import threading
import time
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest
from sqlalchemy import event, func, select
from sqlalchemy import exc as sa_exc

from backend.codec import Frame, decode_frame, encode_frame, frame_key
from backend.fleet.prerecorded import prerecord, replay_fleet
from backend.ingest.service import IngestService
from backend.ingest.sink import IngestSink
from backend.ingest.stream_processes import ChildLost, RemoteError, StreamProcesses, child_main
from backend.network.files import read_network_file
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.estimators import production_specs
from backend.pipeline.vehicle_stream import VehicleStream
from backend.storage import migrate
from backend.storage.db import make_engine, session_factory
from backend.storage.models import FrameLedgerEntry
from backend.storage.segment_index import SegmentIndex
from backend.transport.memory import MemoryNetwork, MemoryTransport
from estimator.vehicles import VEHICLE_CLASSES

NS = 1_000_000_000
VEHICLES = 6
SECONDS = 24  # past the longest window (10 s) and the filters' warm-up: finite estimates


@pytest.fixture(scope="module")
def seconds_of_frames(tmp_path_factory: pytest.TempPathFactory) -> list[list[Frame]]:
    """Four simulated vehicles' frames, second by second (the load test's replayed runs)."""
    lines = read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines
    runs = prerecord(lines, ZoneInfo("Europe/London"), templates=2, run_s=SECONDS + 4, directory=tmp_path_factory.mktemp("runs"))
    fleet = replay_fleet(runs, VEHICLES)
    start = time.time_ns() - (SECONDS + 2) * NS
    for vehicle in fleet:
        vehicle.due(start)
    out = []
    for second in range(SECONDS):
        frames = []
        for vehicle in fleet:
            for _seq, payload in vehicle.due(start + (second + 1) * NS):
                decoded = decode_frame(payload, key=vehicle.key, vehicle_classes=VEHICLE_CLASSES, now_ns=time.time_ns())
                assert isinstance(decoded, Frame), decoded
                frames.append(decoded)
        out.append(frames)
    return out


def _sink(url: str, streams: StreamProcesses | None) -> IngestSink:
    migrate.upgrade(url)
    sessions = session_factory(make_engine(url))
    with sessions() as session:
        segments = SegmentIndex.load(session)
    return IngestSink(sessions, matcher=None, segments=segments, calibrations=Calibrations(), specs=production_specs(),
                      zone=ZoneInfo("Europe/London"), low_threshold=0.09, streams=streams)


@pytest.fixture
def pooled(tmp_path: Path) -> Iterator[IngestSink]:
    sink = _sink(f"sqlite:///{tmp_path / 'pooled.db'}", StreamProcesses(2, None, Calibrations()))
    try:
        yield sink
    finally:
        sink.close()


def _record_key(record):  # type: ignore[no-untyped-def]
    """Every field, NaN as None (a NaN that crossed the pipe is not the same object, and NaN != NaN)."""
    def exact(x: float) -> float | None:
        return None if math.isnan(x) else x

    return (record.vehicle_id, record.time_ns, exact(record.mu), exact(record.confidence), record.band,
            tuple((name, exact(mu)) for name, mu in sorted(record.per_estimator.items())), record.calibration_id, exact(record.speed_mps))


def test_child_processes_give_the_estimates_of_the_worker_thread(tmp_path: Path, pooled: IngestSink,
                                                                 seconds_of_frames: list[list[Frame]]) -> None:
    local = _sink(f"sqlite:///{tmp_path / 'local.db'}", None)
    got = {"local": [], "pooled": []}
    for frames in seconds_of_frames:
        for name, sink in (("local", local), ("pooled", pooled)):
            result = sink.process(frames)
            assert result.accepted == len(frames) and not result.failed
            got[name].extend(result.records)
    assert [_record_key(r) for r in got["pooled"]] == [_record_key(r) for r in got["local"]]
    finite = [r for r in got["local"] if math.isfinite(r.mu)]
    assert len(finite) >= VEHICLES * 5  # the comparison covers fused estimates, not only abstentions
    assert len({r.vehicle_id for r in finite}) == VEHICLES
    assert pooled.stream_counters() == local.stream_counters()
    local.close()


def test_a_lost_child_costs_only_the_vehicles_in_its_batch(pooled: IngestSink, seconds_of_frames: list[list[Frame]]) -> None:
    streams = pooled.streams
    assert isinstance(streams, StreamProcesses)
    for frames in seconds_of_frames[:3]:
        assert pooled.process(frames).accepted == len(frames)
    victim = streams.pids[0]
    held = sorted(key for key, state in pooled._vehicles.items() if state.stream.child == 0)  # noqa: SLF001 - which vehicles it held
    assert 2 <= len(held) < VEHICLES  # crc32 spreads the six vehicles over both children
    os.kill(victim, signal.SIGKILL)
    # a batch with one of the dead child's vehicles (and all of the other child's)
    frames = [f for f in seconds_of_frames[3] if f.vehicle not in held[1:]]
    result = pooled.process(frames)
    assert result.failed == {held[0]: 1}
    assert result.accepted == len(frames) - 1
    assert streams.pids[0] != victim  # replaced
    with pooled._sessions() as session:  # noqa: SLF001
        ledger = session.scalar(select(func.count()).select_from(FrameLedgerEntry))
    assert ledger == 3 * VEHICLES + len(frames) - 1  # the failed frame is not claimed: a resend is taken
    # The next batches: the failed vehicle gets a new state, and the dead child's other vehicles,
    # not in that batch, start again on the new child without failing a frame.
    for frames in seconds_of_frames[4:6]:
        again = pooled.process(frames)
        assert again.accepted == len(frames) == VEHICLES and not again.failed


def test_close_stops_every_child(tmp_path: Path) -> None:
    streams = StreamProcesses(2, None, Calibrations())
    pids = streams.pids
    assert len(pids) == 2
    streams.close()
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    with pytest.raises(RuntimeError, match="closed"):
        streams.push_many([])


def test_a_failing_push_in_a_child_comes_back_as_that_vehicles_error(monkeypatch: pytest.MonkeyPatch,
                                                                     seconds_of_frames: list[list[Frame]]) -> None:
    """child_main's loop in a thread here, so that a stream's push can be made to fail."""
    import multiprocessing

    original = VehicleStream.push

    def push(self, frame):  # type: ignore[no-untyped-def]
        if self.vehicle_id == "sim0002":
            raise OverflowError("estimator could not digest this frame")
        return original(self, frame)

    monkeypatch.setattr(VehicleStream, "push", push)
    parent, child = multiprocessing.Pipe()
    loop = threading.Thread(target=child_main, args=(child, None, Calibrations(), 2.0), daemon=True)
    loop.start()
    assert parent.poll(120) and parent.recv()[0] == "ready"
    frames = seconds_of_frames[0]
    ops = [("new", f.vehicle, f.vehicle_class, {}) for f in frames] + [("push", f.vehicle, [f]) for f in frames] + [("push", ("x", "unknown"), [frames[0]])]
    parent.send(ops)
    assert parent.poll(60)
    answers = parent.recv()
    assert len(answers) == len(frames) + 1
    for f, (records, health, counters, error) in zip(frames, answers, strict=False):
        if f.vehicle_id == "sim0002":
            assert isinstance(error, RemoteError) and "OverflowError: estimator could not digest" in str(error)
            assert "Traceback" in str(error)
        else:
            assert error is None and records == [[]] and health == {"status": "ok", "channels": {}} and counters.frames == 1
    assert isinstance(answers[-1][3], ChildLost)  # a push for a vehicle it was never told to make
    parent.send(None)
    loop.join(10)
    assert not loop.is_alive()


def test_batches_that_overlap_give_the_estimates_of_batches_in_turn(tmp_path: Path, pooled: IngestSink,
                                                                   seconds_of_frames: list[list[Frame]]) -> None:
    """begin(next) before complete(previous), as the live worker does with estimator processes."""
    local = _sink(f"sqlite:///{tmp_path / 'local.db'}", None)
    expected = [r for frames in seconds_of_frames for r in local.process(frames).records]
    got = []
    in_flight = pooled.begin(seconds_of_frames[0])
    for frames in seconds_of_frames[1:]:
        begun = pooled.begin(frames)
        result = pooled.complete(in_flight)
        assert not result.failed
        got.extend(result.records)
        in_flight = begun
    got.extend(pooled.complete(in_flight).records)
    assert [_record_key(r) for r in got] == [_record_key(r) for r in expected]
    local.close()


@pytest.fixture(params=["local", "processes"])
def either(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[IngestSink]:
    """A sink with its estimators in its own thread, or in two child processes."""
    sink = _sink(f"sqlite:///{tmp_path / 'adhesion.db'}", StreamProcesses(2, None, Calibrations()) if request.param == "processes" else None)
    try:
        yield sink
    finally:
        sink.close()


def test_a_failed_batch_is_retried_before_the_one_begun_after_it(either: IngestSink, seconds_of_frames: list[list[Frame]]) -> None:
    sink = either
    for frames in seconds_of_frames[:3]:
        assert sink.process(frames).accepted == VEHICLES
    third, fourth = sink.begin(seconds_of_frames[3]), sink.begin(seconds_of_frames[4])

    def fail_once(session):  # type: ignore[no-untyped-def]
        if session.in_nested_transaction():
            return  # a savepoint's: the batch's own commit is the one to fail
        event.remove(sink._sessions, "before_commit", fail_once)  # noqa: SLF001
        raise RuntimeError("the commit of the batch before failed")

    event.listen(sink._sessions, "before_commit", fail_once)  # noqa: SLF001
    with pytest.raises(RuntimeError, match="batch before failed"):
        sink.complete(third)
    with pytest.raises(RuntimeError, match="in the order"):
        sink.process(seconds_of_frames[3])  # the batch begun after it is still pending
    sink.abandon(fourth)  # as the service does: its vehicles' states saw its frames
    assert not sink._vehicles  # noqa: SLF001 - every state ran ahead of the database: dropped
    assert sink.process(seconds_of_frames[3]).accepted == VEHICLES  # the retry, from new states
    result = sink.process(seconds_of_frames[4])  # then the abandoned batch, whole
    assert result.accepted == VEHICLES and not result.failed
    for state in sink._vehicles.values():  # noqa: SLF001
        assert state.stream.counters.frames == 2 and state.stream.counters.late == 0  # both batches, in order, in one stream
    with sink._sessions() as session:  # noqa: SLF001
        assert session.scalar(select(func.count()).select_from(FrameLedgerEntry)) == 5 * VEHICLES


def test_a_vehicle_dropped_between_batches_gets_its_frames_in_order(either: IngestSink, seconds_of_frames: list[list[Frame]]) -> None:
    """A vehicle goes offline (its state dropped) after the next batch was begun, and before the one after."""
    sink = either
    for frames in seconds_of_frames[:12]:
        assert sink.process(frames).accepted == VEHICLES
    gone = seconds_of_frames[0][0].vehicle
    twelfth = sink.begin(seconds_of_frames[12])
    sink.forget(gone)  # its state goes; the twelfth batch was handed to it already
    thirteenth = sink.begin(seconds_of_frames[13])  # its new state must see the twelfth batch's frame first
    results = [sink.complete(twelfth), sink.complete(thirteenth)]
    assert all(r.accepted == VEHICLES and not r.failed for r in results)
    stream = sink._vehicles[gone].stream  # noqa: SLF001
    assert stream.counters.frames == 2 and stream.counters.late == 0
    assert [r.time_ns for r in results[0].records if r.vehicle_id == gone[1]] == []  # a new state: its windows start again


def _live(sink: IngestSink, seconds: list[list[Frame]]) -> IngestService:
    """A running ingest service on ``sink`` (in-memory transport, batches of one second's frames),
    once it has taken every frame of ``seconds`` (published all at once) or 120 s have passed."""
    network = MemoryNetwork()
    fleet = MemoryTransport(network)
    service = IngestService(MemoryTransport(network), sink, batch_max=VEHICLES, batch_interval_s=0.05)
    service.start()
    for frames in seconds:
        for f in frames:
            fleet.publish(frame_key(f.fleet, f.vehicle_id), encode_frame(f))
    deadline = time.monotonic() + 120
    while service.metrics.frames_accepted < len(seconds) * VEHICLES and time.monotonic() < deadline:
        time.sleep(0.05)
    return service


def test_the_live_worker_hands_out_the_next_batch_before_storing_the_one_before(tmp_path: Path,
                                                                                seconds_of_frames: list[list[Frame]]) -> None:
    sink = _sink(f"sqlite:///{tmp_path / 'adhesion.db'}", StreamProcesses(2, None, Calibrations()))
    calls: list[tuple[str, int]] = []
    begin, complete = sink.begin, sink.complete

    def spy_begin(frames, rejections=()):  # type: ignore[no-untyped-def]
        pending = begin(frames, rejections)
        calls.append(("begin", id(pending)))
        return pending

    def spy_complete(pending):  # type: ignore[no-untyped-def]
        calls.append(("complete", id(pending)))
        return complete(pending)

    sink.begin, sink.complete = spy_begin, spy_complete  # type: ignore[method-assign]
    seconds = seconds_of_frames[:12]
    service = _live(sink, seconds)
    pids = sink.streams.pids  # type: ignore[attr-defined]
    service.stop()  # closes the sink, and its children with it
    assert service.metrics.frames_accepted == len(seconds) * VEHICLES
    with sink._sessions() as session:  # noqa: SLF001
        assert session.scalar(select(func.count()).select_from(FrameLedgerEntry)) == len(seconds) * VEHICLES
    begun = [i for kind, i in calls if kind == "begin"]
    assert [i for kind, i in calls if kind == "complete"] == begun  # every batch completed, in the order begun
    overlapped = sum(1 for a, b in zip(calls, calls[1:]) if a[0] == b[0] == "begin")
    assert overlapped >= 1  # at least once, the next batch was with the estimators while one was stored
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_the_live_worker_retries_a_failed_batch_before_the_one_it_had_begun(tmp_path: Path,
                                                                              seconds_of_frames: list[list[Frame]]) -> None:
    sink = _sink(f"sqlite:///{tmp_path / 'adhesion.db'}", StreamProcesses(2, None, Calibrations()))
    commits = {"n": 0}

    def locked_once(session):  # type: ignore[no-untyped-def]
        if session.in_nested_transaction():
            return
        commits["n"] += 1
        if commits["n"] == 4:  # a batch in the middle, with the next one begun
            raise sa_exc.OperationalError("COMMIT", {}, sqlite3.OperationalError("database is locked"))

    event.listen(sink._sessions, "before_commit", locked_once)  # noqa: SLF001
    abandoned = []
    abandon = sink.abandon

    def spy_abandon(pending):  # type: ignore[no-untyped-def]
        abandoned.append(pending)
        abandon(pending)

    sink.abandon = spy_abandon  # type: ignore[method-assign]
    seconds = seconds_of_frames[:12]
    service = _live(sink, seconds)
    late = sum(state.stream.counters.late for state in sink._vehicles.values())  # noqa: SLF001
    service.stop()
    assert commits["n"] > 4 and service.batch_retries == 1
    assert len(abandoned) == 1  # the batch begun after the failed one: processed again, after its retry
    assert service.metrics.frames_accepted == len(seconds) * VEHICLES and late == 0
    with sink._sessions() as session:  # noqa: SLF001
        assert session.scalar(select(func.count()).select_from(FrameLedgerEntry)) == len(seconds) * VEHICLES
