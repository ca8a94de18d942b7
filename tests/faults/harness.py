"""The pieces of a fault test: real processes on loopback, a fleet that logs what it put, the accounting.

A rig is what production runs, on loopback: ``adhesion router``, ``adhesion ingest`` (with its
status endpoint) and a database with the demo network. The fleet publishes prerecorded runs
(``backend.fleet.prerecorded``) through ``FleetPublisher``, which logs every frame it put
(``PublishLog``); each vehicle also keeps a cache of its recent payloads, as Zenoh's advanced
publisher would, so that a test can resend them and see that a resend recovers lost frames and
never counts twice. After the fault the test compares what was put with what the database says:

    published = stored + rejected + missing

per vehicle, where *stored* is the vehicle's ledger rows (each frame once), *rejected* its
counter of refused frames, and *missing* the backend's own sequence-gap count
(``vehicles.frames_missing``). Nothing may be left over, and no counter may exceed the ledger.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import signal
import socket
import threading
import time
import urllib.error
import urllib.request
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from zoneinfo import ZoneInfo

from sqlalchemy import func, select

from backend.codec import frame_key
from backend.fleet.prerecorded import ReplayVehicle, prerecord, replay_fleet
from backend.fleet.publisher import FleetPublisher, PublishLog
from backend.network.files import read_network_file
from backend.storage import migrate, network_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.models import FrameLedgerEntry, Vehicle, VehicleBoot
from backend.transport.zenoh_transport import ZenohTransport

from ..backend.ports import free_port
from ..processes import Child, zenoh_env

FLEET = "faults"
ZONE = ZoneInfo("Europe/London")
GARBAGE = b"\xc1 not a frame"  # 0xc1 is never used in MessagePack: rejected as undecodable, no seq to read
GARBAGE_SEQ = -1  # how a garbage put appears in the publish log
GARBAGE_BEFORE_SEQ = 10  # garbage is put only among a vehicle's first frames, before any fault


def demo_lines():  # type: ignore[no-untyped-def]
    return read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines


def prepare_database(url: str) -> None:
    """Migrate and import the demo network (frames are placed: passes and rollups are written too)."""
    migrate.upgrade(url)
    engine = make_engine(url)
    try:
        with transaction(session_factory(engine)) as session:
            network_store.import_lines(session, demo_lines(), 200.0, dt.datetime.now(dt.UTC))
    finally:
        engine.dispose()


class Rig:
    """A router and an ingest worker on loopback, on one database."""

    def __init__(self, url: str, cwd: Path) -> None:
        self.url = url
        self.cwd = cwd
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.status_port = free_port()
        self.env = zenoh_env(url, self.endpoint)
        self.router: Child | None = None
        self.ingest: Child | None = None
        self.retired: list[Child] = []  # processes stopped or killed on the way (their output is evidence)

    def start(self) -> None:
        """Start the router, then the ingest worker (each waited for until it says it is up)."""
        self.start_router()
        self.start_ingest()

    def start_router(self) -> None:
        self.router = Child(["router"], self.env, self.cwd)
        self.router.wait_for_line("zenoh router listening")

    def start_ingest(self) -> None:
        self.ingest = Child(["--log-level", "INFO", "ingest", "--status-port", str(self.status_port), "--status-host", "127.0.0.1"],
                            self.env, self.cwd)
        self.ingest.wait_for_line("ingesting ")

    def stop_router(self, sig: int) -> int:
        assert self.router is not None
        code = self.router.stop(sig)
        self.retired.append(self.router)
        self.router = None
        return code

    def stop_ingest(self, sig: int = signal.SIGTERM) -> int:
        assert self.ingest is not None
        code = self.ingest.stop(sig)
        self.retired.append(self.ingest)
        self.ingest = None
        return code

    def status(self, path: str) -> tuple[int, str]:
        """GET the ingest worker's ``/readyz`` or ``/metrics``: (HTTP status, body)."""
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.status_port}{path}", timeout=10) as response:
                return response.status, response.read().decode()
        except urllib.error.HTTPError as error:
            return error.code, error.read().decode()

    def metric(self, name: str) -> float:
        """One unlabelled sample of the ingest worker's metrics (0 when absent)."""
        _, body = self.status("/metrics")
        for line in body.splitlines():
            if line.startswith(f"{name} "):
                return float(line.split()[1])
        return 0.0

    def metric_total(self, family: str) -> float:
        """The sum of a labelled family's samples (e.g. every reason of adhesion_frames_rejected_total)."""
        _, body = self.status("/metrics")
        return sum(float(line.split()[-1]) for line in body.splitlines() if line.startswith(family + "{"))

    def processed_all(self) -> bool:
        """Whether the worker has counted an outcome for every frame it received, and its queue is empty."""
        if self.ingest is None or self.ingest.popen.poll() is not None:
            return False
        received = self.metric("adhesion_frames_received_total")
        outcomes = self.metric_total("adhesion_frames_total") + self.metric_total("adhesion_frames_rejected_total")
        return received > 0 and outcomes >= received and self.metric("adhesion_ingest_queue_depth") == 0

    def output(self) -> str:
        return "\n=====\n".join(f"{' '.join(c.args)}:\n{c.output()}" for c in [*self.retired, self.router, self.ingest] if c)

    def close(self) -> None:
        for child in (self.ingest, self.router):
            if child is not None:
                child.stop(signal.SIGKILL)


class CachingSource:
    """A replaying vehicle that remembers its last payloads (a publisher cache) and can put garbage.

    ``garbage_every`` puts one undecodable payload after every that many of the first
    ``GARBAGE_BEFORE_SEQ`` frames: a frame with no identity, rejected with a reason, which takes no
    seq. Only before the faults: a frame without identity lost in transport cannot be accounted
    for by anyone (no seq, so no gap), which is why real frames always carry one.
    """

    def __init__(self, vehicle: ReplayVehicle, cache_s: int = 120, garbage_every: int | None = 5) -> None:
        self.vehicle = vehicle
        self.fleet = vehicle.fleet
        self.vehicle_id = vehicle.vehicle_id
        self.boot_id = vehicle.boot_id
        self.cache: deque[tuple[int, bytes]] = deque(maxlen=cache_s)
        self._garbage_every = garbage_every
        self._lock = threading.Lock()

    def due(self, now_ns: int) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        for seq, payload in self.vehicle.due(now_ns):
            with self._lock:
                self.cache.append((seq, payload))
            out.append((seq, payload))
            if self._garbage_every and seq < GARBAGE_BEFORE_SEQ and seq % self._garbage_every == self._garbage_every - 1:
                out.append((GARBAGE_SEQ, GARBAGE))
        return out

    def cached(self, seqs: Iterable[int] | None = None) -> list[tuple[int, bytes]]:
        with self._lock:
            items = list(self.cache)
        wanted = None if seqs is None else set(seqs)
        return [(s, p) for s, p in items if wanted is None or s in wanted]


class Fleet:
    """Vehicles publishing in real time from a thread, each put logged (one session, or one per vehicle)."""

    def __init__(self, sources: Sequence[CachingSource], endpoint: str) -> None:
        self.sources = list(sources)
        self.transport = ZenohTransport("client", connect=[endpoint])
        self.log = PublishLog()
        self.publisher = FleetPublisher(self.transport, self.sources, log=self.log)  # type: ignore[arg-type]
        self._thread = threading.Thread(target=self.publisher.run, args=(None,), daemon=True)
        self.resent = 0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self.publisher.stop()
        self._thread.join(30)
        assert not self._thread.is_alive(), "the publisher did not stop"

    def close(self) -> None:
        if self._thread.is_alive():
            self.stop()
        self.transport.close()

    def put_times(self) -> dict[tuple[str, int], float]:
        """(vehicle_id, seq) → wall-clock time it was put (s)."""
        return {(self.sources[v].vehicle_id, s): ns / 1e9 for v, s, ns in zip(self.log.vehicle, self.log.seq, self.log.published_ns)}

    def published(self) -> dict[str, list[int]]:
        """Per vehicle, the seq of each put (garbage as GARBAGE_SEQ), in order."""
        out: dict[str, list[int]] = {s.vehicle_id: [] for s in self.sources}
        for v, s in zip(self.log.vehicle, self.log.seq):
            out[self.sources[v].vehicle_id].append(s)
        return out

    def published_garbage(self) -> int:
        return sum(s == GARBAGE_SEQ for s in self.log.seq)

    def resend(self, source: CachingSource, seqs: Iterable[int] | None = None) -> int:
        """Put cached payloads again (what an advanced publisher's cache gives a late subscriber)."""
        items = source.cached(seqs)
        for _, payload in items:
            self.transport.publish(frame_key(source.fleet, source.vehicle_id), payload)
        self.resent += len(items)
        return len(items)


def start_fleets(*fleets: Fleet) -> None:
    """Start publishing, a second after the fleets' sessions opened: by then the worker's subscription has reached them."""
    time.sleep(1.0)
    for fleet in fleets:
        fleet.start()


def resend_window(fleet: Fleet, start: float, end: float) -> int:
    """Resend every cached frame the fleet put between ``start`` and ``end`` (wall clock, s)."""
    put_at = fleet.put_times()
    return sum(fleet.resend(s, [q for q, _ in s.cached() if start <= put_at[(s.vehicle_id, q)] <= end]) for s in fleet.sources)


def prerecorded_runs(cache_dir: Path) -> list[Path]:
    """The runs the fleets replay (simulated on first use; the runs_cache fixture does it once, before any thread)."""
    return prerecord(demo_lines(), ZONE, templates=3, run_s=120, directory=cache_dir)


def replay_sources(count: int, cache_dir: Path, *, first: int = 1, garbage_every: int | None = 5) -> list[CachingSource]:
    """``count`` replaying vehicles ``fault{first:04d}``… (runs simulated once, cached in ``cache_dir``)."""
    paths = prerecorded_runs(cache_dir)
    vehicles = replay_fleet(paths, count + first - 1, fleet=FLEET, seed=first)[first - 1:]
    for i, vehicle in enumerate(vehicles):
        vehicle.vehicle_id = f"fault{first + i:04d}"
    return [CachingSource(v, garbage_every=garbage_every) for v in vehicles]


@dataclass
class VehicleAccount:
    published: int  # puts, garbage included
    stored: int  # ledger rows (each frame once)
    rejected: int  # vehicles.frames_rejected
    missing: int  # vehicles.frames_missing (sequence gaps)
    accepted_counter: int  # vehicles.frames_accepted: must equal stored
    duplicates: int  # vehicles.frames_duplicate (resends recognised)
    conflicts: int
    boot_frames_seen: int  # vehicle_boots.frames_seen: must equal stored
    not_published: int  # ledger rows of seqs never put: must be 0
    unaccounted: int  # published - stored - rejected - missing: must be 0
    missing_seqs: list[int] = field(default_factory=list)  # published, neither stored nor garbage


@dataclass
class Accounting:
    vehicles: dict[str, VehicleAccount]

    def total(self, name: str) -> int:
        return sum(getattr(v, name) for v in self.vehicles.values())

    def totals(self) -> dict[str, int]:
        names = ("published", "stored", "rejected", "missing", "duplicates", "conflicts", "unaccounted", "not_published")
        return {n: self.total(n) for n in names}

    def assert_closed(self) -> None:
        """Every put is stored once, rejected, or reported missing; no counter counts anything twice."""
        problems = []
        for vid, a in self.vehicles.items():
            if a.unaccounted or a.not_published or a.conflicts:
                problems.append(f"{vid}: {a}")
            if not a.accepted_counter == a.stored == a.boot_frames_seen:
                problems.append(f"{vid}: accepted counter {a.accepted_counter}, ledger {a.stored}, boots {a.boot_frames_seen}")
            if a.missing != len(a.missing_seqs):
                problems.append(f"{vid}: {a.missing} reported missing, {len(a.missing_seqs)} not stored: {a.missing_seqs[:20]}")
        assert not problems, "\n".join(problems)


def account(url: str, fleet: Fleet | Sequence[Fleet]) -> Accounting:
    """What the database says about every frame the fleet(s) put."""
    fleets = [fleet] if isinstance(fleet, Fleet) else list(fleet)
    published: dict[str, list[int]] = {}
    boots: dict[str, str] = {}
    for f in fleets:
        published.update(f.published())
        boots.update({s.vehicle_id: s.boot_id for s in f.sources})
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            rows = {r.vehicle_id: r for r in connection.execute(select(Vehicle).where(Vehicle.fleet == FLEET))}
            ledger: dict[str, set[int]] = {}
            for r in connection.execute(select(Vehicle.vehicle_id, FrameLedgerEntry.boot_id, FrameLedgerEntry.seq)
                                        .join(Vehicle, Vehicle.id == FrameLedgerEntry.vehicle_pk).where(Vehicle.fleet == FLEET)):
                assert r.boot_id == boots[r.vehicle_id], f"{r.vehicle_id}: a boot never published: {r.boot_id}"
                ledger.setdefault(r.vehicle_id, set()).add(r.seq)
            seen = dict(connection.execute(select(Vehicle.vehicle_id, func.sum(VehicleBoot.frames_seen))
                                           .join(Vehicle, Vehicle.id == VehicleBoot.vehicle_pk).where(Vehicle.fleet == FLEET)
                                           .group_by(Vehicle.vehicle_id)).all())
    finally:
        engine.dispose()
    out = {}
    for vid, puts in published.items():
        row = rows.get(vid)
        stored = ledger.get(vid, set())
        seqs = [s for s in puts if s != GARBAGE_SEQ]
        rejected = int(row.frames_rejected) if row else 0
        missing = int(row.frames_missing) if row else 0
        out[vid] = VehicleAccount(
            published=len(puts), stored=len(stored), rejected=rejected, missing=missing,
            accepted_counter=int(row.frames_accepted) if row else 0, duplicates=int(row.frames_duplicate) if row else 0,
            conflicts=int(row.frames_conflict) if row else 0, boot_frames_seen=int(seen.get(vid) or 0),
            not_published=len(stored - set(seqs)), unaccounted=len(puts) - len(stored) - rejected - missing,
            missing_seqs=sorted(set(seqs) - stored),
        )
    return Accounting(out)


def wait_until(condition: Callable[[], bool], timeout_s: float, step_s: float = 0.5) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step_s)
    return condition()


def stored_count(url: str) -> int:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            return int(connection.scalar(select(func.count()).select_from(FrameLedgerEntry)) or 0)
    finally:
        engine.dispose()


def wait_settled(rig: Rig, timeout_s: float = 150.0, quiet_s: float = 1.0) -> int:
    """Wait until the worker has processed every frame it received (twice in a row); returns the ledger rows.

    Processed means counted under some outcome: accepted, duplicate, conflict, rejected, failed or
    dropped. A backlog after an outage can take a while on a loaded machine: the wait follows the
    worker, not a clock.
    """
    time.sleep(1.0)  # frames just put (a resend) are received before the first look
    deadline = time.monotonic() + timeout_s
    streak = 0
    while time.monotonic() < deadline:
        streak = streak + 1 if rig.processed_all() else 0
        if streak >= 2:
            break
        time.sleep(1.0)
    assert streak >= 2, f"the worker did not catch up within {timeout_s:.0f} s:\n{rig.status('/metrics')[1][:3000]}"
    time.sleep(quiet_s)  # anything still in flight would show below
    return stored_count(rig.url)


def record(directory: Path, name: str, figures: dict) -> Path:  # type: ignore[type-arg]
    """Write a fault test's figures as JSON (and print them: ``pytest -s`` shows them)."""
    path = directory / f"{name}.json"
    path.write_text(json.dumps(figures, indent=2, default=lambda o: asdict(o) if hasattr(o, "__dataclass_fields__") else str(o)))
    print(f"\nfault figures {name}: {path}\n{json.dumps(figures, default=str)}")
    shared = os.environ.get("ADHESION_FAULT_FIGURES")  # a folder that collects the figures of a whole run
    if shared:
        Path(shared).mkdir(parents=True, exist_ok=True)
        (Path(shared) / f"{name}.json").write_text(path.read_text())
    return path


class TcpProxy:
    """A loopback TCP relay that can cut its connections (a vehicle's radio link)."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.port = free_port()
        self._listener: socket.socket | None = None
        self._sockets: list[socket.socket] = []
        self._lock = threading.Lock()
        self._up = False

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def restore(self) -> None:
        """Accept connections again (the link is back)."""
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen()
        with self._lock:
            self._listener, self._up = listener, True
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def cut(self) -> None:
        """Close every connection and refuse new ones until :meth:`restore`."""
        with self._lock:
            self._up = False
            listener, self._listener = self._listener, None
            sockets, self._sockets = self._sockets, []
        if listener is not None:
            listener.close()
        for sock in sockets:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return  # cut
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target_port), timeout=5)
            except OSError:
                client.close()
                continue
            upstream.settimeout(None)
            with self._lock:
                if not self._up:
                    client.close()
                    upstream.close()
                    continue
                self._sockets += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(source: socket.socket, sink: socket.socket) -> None:
        try:
            while data := source.recv(65536):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for sock in (source, sink):
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass


def concurrently(**scenarios: Callable[[], dict]) -> dict[str, dict]:  # type: ignore[type-arg]
    """Run fault scenarios side by side (their long waits overlap); re-raise the first failure with all of them."""
    results: dict[str, dict] = {}  # type: ignore[type-arg]
    errors: dict[str, BaseException] = {}

    def run(name: str, scenario: Callable[[], dict]) -> None:  # type: ignore[type-arg]
        try:
            results[name] = scenario()
        except BaseException as error:  # reported below: a thread's exception would vanish
            errors[name] = error

    threads = [threading.Thread(target=run, args=item, name=f"fault-{item[0]}") for item in scenarios.items()]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    if errors:
        first = next(iter(errors.values()))
        summary = "; ".join(f"{name}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}" for name, e in errors.items())
        raise AssertionError(f"fault scenarios failed: {summary}") from first
    return results
