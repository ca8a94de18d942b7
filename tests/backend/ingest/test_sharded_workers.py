"""Sharded ingest as deployed: a router and ``adhesion ingest --shard-group`` processes on loopback.

A publisher in the test process streams known frames for a few vehicles while one worker is
stopped (SIGTERM) or killed (SIGKILL) and, later, a new worker joins. At the end every published
frame is in the shared ledger exactly once, and each vehicle's counters say so. Before that, the
same pieces in one process: the ledger lookup a takeover uses, and two ingest services sharing
vehicles over the in-memory transport.
"""

from __future__ import annotations

import datetime as dt
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from backend.codec import Frame, alive_key, encode_frame, frame_key
from backend.ingest.service import IngestService
from backend.ingest.sharding import ledger_lookup, stored_frames
from backend.storage import migrate
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.ledger import FrameRef, claim_frames, compact
from backend.storage.models import FrameLedgerEntry, Vehicle
from backend.storage.vehicles_store import vehicle_pk
from backend.transport.memory import MemoryNetwork, MemoryTransport
from backend.transport.sharded import ShardedTransport, rendezvous_owner
from backend.transport.zenoh_transport import ZenohTransport

from ...processes import Child, zenoh_env
from ..ports import free_port
from ..transport.contract import wait_for
from .test_concurrent_claims import sink_of, worker_engine

VEHICLES = [f"1680{i:02d}" for i in range(6)]
ROUND_S = 0.5  # one frame per vehicle per round: 2× faster than real time (a frame holds 1 s)
STOP_AT, JOIN_AT, AFTER_JOIN = 10, 20, 16  # rounds: a worker goes, a new one comes, then this many more
CHANNELS = ("b1.ay", "b1.wz", "b2.wz", "w1.ay", "w1.wz")


def frame(seq: int, vehicle: str, t0_ns: int) -> Frame:
    """A small valid frame. At 50 Hz the estimators abstain (they need ≥ 100 Hz): the test
    is about frame accounting, and it keeps the workers far from their capacity on a small machine."""
    samples = np.random.default_rng(seq).normal(0, 0.1, (len(CHANNELS), 50)).astype(np.float32)
    return Frame(fleet="chiltern", vehicle_id=vehicle, vehicle_class="mbv1", boot_id="boot-a", seq=seq, t0_ns=t0_ns,
                 rate_hz=50.0, channels=CHANNELS, samples=samples, speed_mps=30.0, lat=51.6, lon=-0.55)


def test_the_takeover_lookup_finds_stored_frames_in_rows_and_compacted_ranges(database_url: str) -> None:
    migrate.upgrade(database_url)
    engine = make_engine(database_url)
    sessions = session_factory(engine)
    now = dt.datetime.now(dt.UTC)
    try:
        with transaction(sessions) as session:
            pk = vehicle_pk(session, "chiltern", "168001", "mbv1", now)
            claim_frames(session, pk, [FrameRef("boot-a", seq, seq, bytes(16)) for seq in (0, 1, 2, 5)], now - dt.timedelta(days=60))
            claim_frames(session, pk, [FrameRef("boot-a", 7, 7, bytes(16))], now)
        with transaction(sessions) as session:
            assert compact(session, now - dt.timedelta(days=40)) == 4  # 0-2 and 5 now live in ranges only
        with sessions() as session:
            asked = [("boot-a", s) for s in range(9)] + [("boot-b", 0)]
            assert stored_frames(session, "chiltern", "168001", asked) == {("boot-a", s) for s in (0, 1, 2, 5, 7)}
            assert stored_frames(session, "chiltern", "UNKNOWN", asked) == set()
            assert stored_frames(session, "chiltern", "168001", []) == set()
    finally:
        engine.dispose()


def test_the_takeover_lookup_does_not_queue_behind_a_writer_on_sqlite(sqlite_url: str) -> None:
    """Another worker holds the write lock (a long batch): the lookup reads past it at once,
    instead of waiting for the lock (BEGIN IMMEDIATE) and timing the takeover out."""
    migrate.upgrade(sqlite_url)
    engine = worker_engine(sqlite_url)  # writers take turns, as in every ingest process
    sessions = session_factory(engine)
    try:
        now = dt.datetime.now(dt.UTC)
        with transaction(sessions) as session:
            pk = vehicle_pk(session, "chiltern", "168001", "mbv1", now)
            claim_frames(session, pk, [FrameRef("boot-a", 0, 0, bytes(16))], now)
        lookup = ledger_lookup(sessions)
        with transaction(sessions) as writer:  # BEGIN IMMEDIATE: the file's write lock, held
            claim_frames(writer, pk, [FrameRef("boot-a", 1, 1, bytes(16))], now)
            found: list[set] = []
            reader = threading.Thread(target=lambda: found.append(lookup("chiltern", "168001", [("boot-a", 0), ("boot-a", 1)])))
            reader.start()
            reader.join(timeout=5.0)  # the busy timeout is far longer: a queued lookup would still be waiting
            assert not reader.is_alive(), "the lookup waited for the writer"
        assert found == [{("boot-a", 0)}]  # what was committed when it read
    finally:
        engine.dispose()


def test_two_ingest_services_share_the_vehicles_and_their_liveliness(sqlite_url: str) -> None:
    migrate.upgrade(sqlite_url)
    network = MemoryNetwork()
    engines = [worker_engine(sqlite_url), worker_engine(sqlite_url)]
    services: dict[str, IngestService] = {}
    publisher = MemoryTransport(network)
    try:
        for name, engine in zip(("a", "b"), engines):
            sharded = ShardedTransport(MemoryTransport(network), "g", name, handover_delay_s=0.1,
                                       already_stored=ledger_lookup(session_factory(engine)))
            services[name] = IngestService(sharded, sink_of(engine), batch_interval_s=0.1)
            services[name].metrics.extra_sources.append(sharded.prometheus)
            sharded.start()
            services[name].start()
        tokens = [publisher.declare_token(alive_key("chiltern", v)) for v in VEHICLES]
        t0 = time.time_ns() - 600 * 1_000_000_000
        for seq in range(4):
            for v in VEHICLES:
                publisher.publish(frame_key("chiltern", v), encode_frame(frame(seq, v, t0 + seq * 1_000_000_000)))
        assert wait_for(lambda: sum(s.metrics.frames_accepted for s in services.values()) == 4 * len(VEHICLES), 30.0)
        owners = {v: rendezvous_owner(f"chiltern/{v}", ["a", "b"]) for v in VEHICLES}
        for name, service in services.items():
            assert service.liveliness.online() == {("chiltern", v) for v, o in owners.items() if o == name}
            assert service.metrics.frames_accepted == 4 * sum(o == name for o in owners.values())
            assert service.metrics.frames_duplicate == 0
            assert "adhesion_shard_members 2" in service.metrics.prometheus()
        for token in tokens:
            token.close()
    finally:
        for service in services.values():
            service.stop()
            service.transport.close()
        publisher.close()
        for engine in engines:
            engine.dispose()


@pytest.fixture
def cluster(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[tuple[str, str, dict[str, str]]]:
    """``(database url, router endpoint, environment)`` with the router running."""
    url = request.getfixturevalue(request.param)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = zenoh_env(url, endpoint)
    migrate.upgrade(url)
    router = Child(["router"], env, tmp_path)
    try:
        router.wait_for_line("zenoh router listening")
        yield url, endpoint, env
    finally:
        router.stop()


def spawn_worker(name: str, env: dict[str, str], cwd: Path) -> Child:
    return Child(["ingest", "--shard-group", "g", "--worker-id", name, "--buffer-seconds", "20"], env, cwd)


def ready(worker: Child, name: str) -> Child:
    worker.wait_for_line(f"as worker {name} of shard group g")
    return worker


class Publisher:
    """Known frames for every vehicle, one round every ``ROUND_S`` until stopped."""

    def __init__(self, endpoint: str) -> None:
        self.transport = ZenohTransport("client", connect=[endpoint])
        self.tokens = [self.transport.declare_token(alive_key("chiltern", v)) for v in VEHICLES]
        self.t0 = time.time_ns() - 600 * 1_000_000_000
        self.rounds_done = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        started = time.monotonic()
        seq = 0
        while not self._stop.is_set():
            for vehicle in VEHICLES:
                f = frame(seq, vehicle=vehicle, t0_ns=self.t0 + seq * 1_000_000_000)
                self.transport.publish(frame_key("chiltern", vehicle), encode_frame(f))
            seq += 1
            self.rounds_done = seq
            self._stop.wait(max(0.0, started + seq * ROUND_S - time.monotonic()))

    def wait_for_round(self, n: int, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.rounds_done < n:
            assert time.monotonic() < deadline, f"publisher stuck at round {self.rounds_done}"
            time.sleep(0.02)

    def stop(self) -> int:
        """Stop publishing; returns the rounds published."""
        self._stop.set()
        self._thread.join(60)
        for token in self.tokens:
            token.close()
        self.transport.close()
        return self.rounds_done


def ledger_counts(url: str) -> tuple[int, dict[str, tuple[int, int, int, int]]]:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            entries = connection.scalar(select(func.count()).select_from(FrameLedgerEntry)) or 0
            rows = connection.execute(select(Vehicle.vehicle_id, Vehicle.frames_accepted, Vehicle.frames_duplicate,
                                             Vehicle.frames_conflict, Vehicle.frames_missing)).all()
    finally:
        engine.dispose()
    return int(entries), {r.vehicle_id: (r.frames_accepted, r.frames_duplicate, r.frames_conflict, r.frames_missing) for r in rows}


def ledger_keys(url: str) -> dict[str, list[tuple[str, int]]]:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            rows = connection.execute(
                select(Vehicle.vehicle_id, FrameLedgerEntry.boot_id, FrameLedgerEntry.seq).join(Vehicle, Vehicle.id == FrameLedgerEntry.vehicle_pk)
            ).all()
    finally:
        engine.dispose()
    keys: dict[str, list[tuple[str, int]]] = {}
    for row in rows:
        keys.setdefault(row.vehicle_id, []).append((row.boot_id, row.seq))
    return keys


@pytest.mark.slow
@pytest.mark.parametrize(
    ("cluster", "leave"),
    [
        pytest.param("sqlite_url", signal.SIGTERM, id="sqlite-sigterm"),
        pytest.param("sqlite_url", signal.SIGKILL, id="sqlite-sigkill"),
        pytest.param("postgres_url", signal.SIGKILL, id="postgresql-sigkill", marks=pytest.mark.postgres),
    ],
    indirect=["cluster"],
)
def test_no_frame_is_lost_or_counted_twice_when_workers_leave_and_join(cluster, leave: int, tmp_path: Path) -> None:
    url, endpoint, env = cluster
    spawned = {name: spawn_worker(name, env, tmp_path) for name in ("w1", "w2")}
    workers = {name: ready(worker, name) for name, worker in spawned.items()}
    publisher = Publisher(endpoint)
    time.sleep(1.0)  # both workers see each other, and the publisher's tokens
    publisher.start()
    try:
        publisher.wait_for_round(STOP_AT)
        gone = workers.pop("w1")
        code = gone.stop(leave)
        assert code == (0 if leave == signal.SIGTERM else -signal.SIGKILL), gone.output()
        publisher.wait_for_round(JOIN_AT)
        workers["w3"] = ready(spawn_worker("w3", env, tmp_path), "w3")  # traffic goes on meanwhile
        publisher.wait_for_round(publisher.rounds_done + AFTER_JOIN)
    finally:
        rounds = publisher.stop()
    total = rounds * len(VEHICLES)
    deadline = time.monotonic() + 30
    while ledger_counts(url)[0] < total and time.monotonic() < deadline:
        time.sleep(0.5)
    time.sleep(1.0)  # anything still in flight would show as a duplicate below
    outputs = {name: w.output() for name, w in workers.items()}
    codes = {name: w.stop() for name, w in workers.items()}
    assert codes == {"w2": 0, "w3": 0}, outputs
    entries, vehicles = ledger_counts(url)
    keys = ledger_keys(url)
    report = f"{gone.output()}\n---\n" + "\n---\n".join(w.output() for w in workers.values())
    assert entries == total, report
    assert {v: sorted(k) for v, k in keys.items()} == {v: [("boot-a", s) for s in range(rounds)] for v in VEHICLES}, report
    # (accepted, duplicate, conflict, missing): nothing lost, nothing counted twice, and the
    # frames a takeover found already stored were not offered again (no duplicates either).
    assert vehicles == {v: (rounds, 0, 0, 0) for v in VEHICLES}, report
    summaries = {name: next(line for line in w.lines if "of shard group g:" in line) for name, w in workers.items()}
    assert "0 vehicles gained" not in summaries["w3"], report  # w3 did take its share over
    if leave == signal.SIGTERM:
        assert any("of shard group g:" in line for line in gone.lines), gone.output()
