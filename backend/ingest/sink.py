"""The storage end of ingest, shared by live Zenoh ingest and ``adhesion replay --store``.

Each batch is one transaction: frames are claimed in the ledger (a frame seen before is dropped
as a duplicate, or a conflict when its content differs), the vehicle's counters move by what the
batch did, the estimates are stored, and the passes that ended are stored with their rollups
(and linked to their estimates). Estimator
state lives in memory, one stream per vehicle, and only ever sees frames the ledger accepted.

Vehicles are written in sorted key order, so that two workers holding the same vehicles (a
hand-over) lock their rows in the same order instead of deadlocking. A failure is either
transient (:func:`transient_database_error`: the database away or locked, a deadlock or
serialization victim), which fails the whole batch for the caller to retry, or about the data
(a frame the estimators cannot digest), which rolls back that vehicle's part only.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import sqlite3
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from zoneinfo import ZoneInfo

from sqlalchemy import exc as sa_exc
from sqlalchemy import func, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, sessionmaker

from backend.codec import Frame, Rejection, RejectReason, frame_digest
from backend.network.matching import MapMatcher
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.passes import PassBuilder
from backend.pipeline.sensor_health import FleetHealthReference, VehicleHealthTracker
from backend.pipeline.vehicle_stream import EstimateRecord, VehicleStream
from backend.storage.estimates_store import store_estimates, store_pass
from backend.storage.ledger import REJECTED_DIGEST, Claim, FrameRef, claim_frames
from backend.storage.models import Vehicle, VehicleBoot, VehicleRejection
from backend.storage.segment_index import SegmentIndex
from backend.storage.vehicles_store import frames_missing_of, load_health, refresh_frames_missing, vehicle_pk
from estimator.estimation.vehicle import EstimatorSpec, VehicleEstimators
from estimator.vehicles import VEHICLE_CLASSES


log = logging.getLogger(__name__)

UNKNOWN_CLASS = "unknown"  # a vehicle known only from rejected frames
# SQLite reports a busy or unreachable file and a bad statement with the same exception class.
# Reasons checked after the identity (bad_id, key_mismatch: codec.RejectReason's order): such a
# frame's boot and seq are its vehicle's own, so the seq is accounted as rejected, not missing.
_IDENTIFIED_REASONS = frozenset(list(RejectReason)[list(RejectReason).index(RejectReason.KEY_MISMATCH) + 1:])
_SEQ_MAX = 2**63 - 1

_SQLITE_TRANSIENT = ("database is locked", "database table is locked", "database is busy", "disk i/o error",
                     "unable to open database file")


def transient_database_error(error: BaseException) -> bool:
    """Whether the same batch may succeed later: the database is away, locked or chose a victim.

    True for a lost or refused connection (PostgreSQL restarting, a pool timeout), a deadlock or
    serialization failure, and SQLite's "database is locked" (another connection holds the lock
    past the busy timeout). False for a failure about the data (a constraint, a bad value, an
    estimator that cannot digest a frame), which retrying would only repeat. The exception's
    causes are looked at too: a rollback that fails on a dead connection hides the first error.
    """
    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, sa_exc.DisconnectionError | sa_exc.TimeoutError):  # a dead pooled connection, a full pool
            return True
        if isinstance(current, sa_exc.DBAPIError):
            if current.connection_invalidated:
                return True
            if isinstance(current.orig, sqlite3.Error):
                if isinstance(current, sa_exc.OperationalError) and any(t in str(current.orig).lower() for t in _SQLITE_TRANSIENT):
                    return True
            elif isinstance(current, sa_exc.OperationalError | sa_exc.InterfaceError):
                return True  # psycopg: connection lost or refused, deadlock, serialization, shutdown, resources
        current = current.__cause__ or current.__context__
    return False


@dataclass
class BatchResult:
    accepted: int = 0
    duplicate: int = 0
    conflict: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    estimates: int = 0
    passes: int = 0
    records: list[EstimateRecord] = field(default_factory=list)
    failed: dict[tuple[str, str], int] = field(default_factory=dict)  # frames per vehicle not processed
    completing: list[tuple[str, str, str, int]] = field(default_factory=list)  # (fleet, vehicle, boot, seq) whose estimate was stored
    estimate_s: float = 0.0  # time in the estimators (the rest of a batch is storage)

    def add(self, other: BatchResult) -> None:
        self.accepted += other.accepted
        self.duplicate += other.duplicate
        self.conflict += other.conflict
        self.rejected.update(other.rejected)
        self.estimates += other.estimates
        self.passes += other.passes
        self.records.extend(other.records)
        self.completing.extend(other.completing)
        self.estimate_s += other.estimate_s


@dataclass
class _VehicleState:
    pk: int
    stream: VehicleStream
    passes: PassBuilder = field(default_factory=PassBuilder)
    missing_reported: int = 0
    last_seq: dict[str, int] = field(default_factory=dict)  # per boot: the last seq this worker accepted


@dataclass
class _VehicleRejections:
    reasons: Counter[str] = field(default_factory=Counter)
    seqs: list[tuple[str, int]] = field(default_factory=list)  # (boot, seq) of those with a trustworthy identity


class IngestSink:
    """Stores what frames produce; one instance per ingest process."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        *,
        matcher: MapMatcher | None,
        segments: SegmentIndex,
        calibrations: Calibrations,
        specs: tuple[EstimatorSpec, ...],
        zone: ZoneInfo,
        low_threshold: float,
        max_gap_s: float = 2.0,
        now: Callable[[], dt.datetime] = lambda: dt.datetime.now(dt.UTC),
    ) -> None:
        self._sessions = sessions
        self._matcher = matcher
        self._segments = segments
        self._calibrations = calibrations
        self._specs = specs
        self._zone = zone
        self._threshold = low_threshold
        self._max_gap_s = max_gap_s
        self._now = now
        self._vehicles: dict[tuple[str, str], _VehicleState] = {}
        self._fleet_health = FleetHealthReference()  # sensor health: what is normal over the fleet

    def process(self, frames: Sequence[Frame], rejections: Sequence[Rejection] = ()) -> BatchResult:
        """Store one batch (frames of any vehicles, each vehicle's in order)."""
        result = BatchResult()
        now = self._now()
        by_vehicle: dict[tuple[str, str], list[Frame]] = defaultdict(list)
        for frame in frames:
            by_vehicle[frame.vehicle].append(frame)
        rejected = self._rejections_by_vehicle(rejections, result)
        try:
            with self._sessions() as session, session.begin():
                # Sorted: every worker locks vehicle rows in the same order (no deadlock between them).
                for key in sorted(by_vehicle.keys() | rejected.keys()):
                    vehicle_frames = by_vehicle.get(key)
                    if vehicle_frames:
                        self._store_vehicle_frames(session, key, vehicle_frames, result, now)
                    if key in rejected:  # after the frames: their boots say which rejected seqs are plausible
                        self._store_rejections(session, key, rejected[key], now)
        except Exception:
            # The transaction is gone: no in-memory state may stay ahead of it (cached keys of rows
            # that were never committed, estimator windows that saw frames the ledger does not have).
            for key in by_vehicle:
                self._vehicles.pop(key, None)
            raise
        return result

    def _store_vehicle_frames(self, session: Session, key: tuple[str, str], vehicle_frames: list[Frame], result: BatchResult,
                              now: dt.datetime) -> None:
        # One vehicle's failure (a frame its estimators cannot digest) rolls back that
        # vehicle's part only; the others in the batch are stored.
        part = BatchResult()
        try:
            with session.begin_nested():
                self._process_vehicle(session, key, vehicle_frames, part, now)
            result.add(part)
        except Exception as error:
            if transient_database_error(error):
                raise  # the transaction is lost or a deadlock victim: the caller retries the batch
            log.exception("frames of %s/%s could not be processed; counted as failed", *key,
                          extra={"event": "vehicle_frames_failed", "fleet": key[0], "vehicle_id": key[1],
                                 "frames": len(vehicle_frames),
                                 "seq_first": vehicle_frames[0].seq, "seq_last": vehicle_frames[-1].seq})
            self._vehicles.pop(key, None)  # its estimator state ran ahead of the database
            result.failed[key] = len(vehicle_frames)

    def flush(self, vehicle: tuple[str, str] | None = None) -> int:
        """End open passes (all vehicles, or one that went offline) and store them."""
        keys = [vehicle] if vehicle is not None else list(self._vehicles)
        stored = 0
        with self._sessions() as session, session.begin():
            for key in keys:
                state = self._vehicles.get(key)
                if state is None:
                    continue
                for p in state.passes.flush():
                    stored += store_pass(session, state.pk, p, self._zone, self._threshold, estimates_stored=True) is not None
        return stored

    def stream_counters(self) -> dict[str, int]:
        """Sequence accounting summed over the vehicles in memory (missing, restarts, late)."""
        totals = {"missing": 0, "restarts": 0, "late": 0}
        for state in self._vehicles.values():
            totals["missing"] += state.stream.counters.missing
            totals["restarts"] += state.stream.counters.restarts
            totals["late"] += state.stream.counters.late
        return totals

    def forget(self, vehicle: tuple[str, str]) -> None:
        """Drop a vehicle's in-memory state (it went offline); its open pass is stored first."""
        self.flush(vehicle)
        self._vehicles.pop(vehicle, None)
        self._fleet_health.forget(vehicle)

    def _state(self, session: Session, frame: Frame, now: dt.datetime) -> _VehicleState:
        state = self._vehicles.get(frame.vehicle)
        if state is None:
            pk = vehicle_pk(session, frame.fleet, frame.vehicle_id, frame.vehicle_class, now)
            # A vehicle first seen through a rejected frame was recorded with an unknown class.
            session.execute(update(Vehicle).where(Vehicle.id == pk, Vehicle.vehicle_class == UNKNOWN_CLASS).values(vehicle_class=frame.vehicle_class))
            estimators = VehicleEstimators(VEHICLE_CLASSES[frame.vehicle_class], self._calibrations.for_class(frame.vehicle_class), self._specs)
            health = VehicleHealthTracker(frame.vehicle_class, frame.vehicle, self._fleet_health)
            health.restore(load_health(session, pk))  # a restarted worker keeps the flags it had
            stream = VehicleStream(frame.fleet, frame.vehicle_id, estimators, self._matcher, self._max_gap_s, health)
            state = self._vehicles[frame.vehicle] = _VehicleState(pk, stream)
        return state

    def _process_vehicle(self, session: Session, key: tuple[str, str], frames: list[Frame], result: BatchResult, now: dt.datetime) -> None:
        state = self._state(session, frames[0], now)
        refs = [FrameRef(f.boot_id, f.seq, f.t0_ns, frame_digest(f)) for f in frames]
        claims = claim_frames(session, state.pk, refs, now)
        accepted = [f for f, c in zip(frames, claims) if c in (Claim.ACCEPTED, Claim.RECLAIMED)]
        new_seqs = [f for f, c in zip(frames, claims) if c is Claim.ACCEPTED]  # a reclaimed seq was counted when rejected
        duplicate = sum(c is Claim.DUPLICATE for c in claims)
        conflict = sum(c is Claim.CONFLICT for c in claims)
        records: list[EstimateRecord] = []
        started = time.perf_counter()
        for frame in accepted:
            completed = state.stream.push(frame)
            if any(math.isfinite(r.mu) for r in completed):
                result.completing.append((frame.fleet, frame.vehicle_id, frame.boot_id, frame.seq))
            records.extend(completed)
        result.estimate_s += time.perf_counter() - started
        # Estimates are stored with the frame that completes them (latency, interfaces.md §3)
        # and linked to their pass when it ends. Off the map, or direction not known yet: in no pass.
        located = []
        for record in records:
            segment = self._segments.find(record.line_id, record.chainage_m)
            located.append((record, segment if segment is not None and record.direction is not None else None))
        store_estimates(session, state.pk, located)
        for record, segment in located:
            for p in state.passes.add(record, segment):
                result.passes += store_pass(session, state.pk, p, self._zone, self._threshold, estimates_stored=True) is not None
        result.estimates += sum(math.isfinite(r.mu) for r in records)
        result.records.extend(records)
        for boot_id, seqs in _max_seq_by_boot(new_seqs).items():
            _note_boot(session, state.pk, boot_id, seqs, now)
        last = max(accepted, key=lambda f: f.t_end_ns) if accepted else None
        values: dict = {
            "frames_accepted": Vehicle.frames_accepted + len(accepted),
            "frames_duplicate": Vehicle.frames_duplicate + duplicate,
            "frames_conflict": Vehicle.frames_conflict + conflict,
            "frames_off_map": Vehicle.frames_off_map + sum(r.line_id is None for r in records),
        }
        if not _continues(state.last_seq, accepted):
            # From the boots and the ledger, not this worker's memory: right over restarts and
            # workers. Frames that only extend a boot's run seamlessly cannot change it (max_seq
            # and frames_seen grow together), so the steady state skips the subquery.
            values["frames_missing"] = frames_missing_of(session.get_bind().dialect.name, Vehicle.id)
        for frame in accepted:
            state.last_seq[frame.boot_id] = max(frame.seq, state.last_seq.get(frame.boot_id, frame.seq))
        if last is not None:
            placed = next((r for r in reversed(records) if r.line_id is not None), None)
            values.update(last_frame_at=dt.datetime.fromtimestamp(last.t_end_ns / 1e9, tz=dt.UTC), last_lat=last.lat, last_lon=last.lon)
            if placed is not None:
                values.update(last_line_id=placed.line_id, last_chainage_m=placed.chainage_m)
        health = state.stream.health.pending() if state.stream.health is not None else None
        if health is not None:
            values["health"] = health
        session.execute(update(Vehicle).where(Vehicle.id == state.pk).values(**values))
        if health is not None:
            state.stream.health.persisted(health)  # a failed batch drops the whole state anyway
        result.accepted += len(accepted)
        result.duplicate += duplicate
        result.conflict += conflict

    @staticmethod
    @staticmethod
    def _rejections_by_vehicle(rejections: Sequence[Rejection], result: BatchResult) -> dict[tuple[str, str], _VehicleRejections]:
        """Counts every rejection in ``result``; returns those that name a vehicle, per vehicle."""
        per_vehicle: dict[tuple[str, str], _VehicleRejections] = defaultdict(_VehicleRejections)
        for rejection in rejections:
            result.rejected[rejection.reason.value] += 1
            if rejection.fleet and rejection.vehicle_id:
                mine = per_vehicle[(rejection.fleet, rejection.vehicle_id)]
                mine.reasons[rejection.reason.value] += 1
                if (rejection.reason in _IDENTIFIED_REASONS and isinstance(rejection.boot_id, str) and isinstance(rejection.seq, int)
                        and 0 <= rejection.seq <= _SEQ_MAX):
                    mine.seqs.append((rejection.boot_id, rejection.seq))
        return per_vehicle

    def _store_rejections(self, session: Session, key: tuple[str, str], rejected: _VehicleRejections, now: dt.datetime) -> None:
        fleet, vehicle_id = key
        reasons = rejected.reasons
        state = self._vehicles.get(key)
        pk = state.pk if state else vehicle_pk(session, fleet, vehicle_id, UNKNOWN_CLASS, now)
        session.execute(update(Vehicle).where(Vehicle.id == pk).values(frames_rejected=Vehicle.frames_rejected + sum(reasons.values())))
        plausible = _plausible_seqs(session, pk, rejected.seqs)
        if plausible:
            # The seq is accounted for (rejected), so its boot's gap accounting must not count it
            # missing: a ledger entry marks it, and the boot has seen it. A later valid copy takes
            # the entry over (ledger.Claim.RECLAIMED) and is stored; a frame already stored wins.
            refs = [FrameRef(boot_id, seq, 0, REJECTED_DIGEST) for boot_id, seq in plausible]
            claims = claim_frames(session, pk, refs, now)
            seen: dict[str, list[int]] = defaultdict(list)
            for (boot_id, seq), claim in zip(plausible, claims):
                if claim is Claim.ACCEPTED:
                    seen[boot_id].append(seq)
            for boot_id, seqs in sorted(seen.items()):
                _note_boot(session, pk, boot_id, (max(seqs), len(seqs)), now)
            if seen:
                refresh_frames_missing(session, pk)
        insert = postgresql.insert if session.get_bind().dialect.name == "postgresql" else sqlite.insert
        for reason, count in sorted(reasons.items()):
            statement = insert(VehicleRejection).values(vehicle_pk=pk, reason=reason, count=count)
            session.execute(statement.on_conflict_do_update(
                index_elements=["vehicle_pk", "reason"], set_={"count": VehicleRejection.count + statement.excluded.count}
            ))


def _plausible_seqs(session: Session, pk: int, seqs: Sequence[tuple[str, int]]) -> list[tuple[str, int]]:
    """The rejected (boot, seq) that lie within a known boot's run, or extend it by one at a time.

    A rejected frame's seq may be as damaged as its content: one far beyond its boot would open
    a gap of frames never sent. Within the run it fills a gap (or duplicates a frame stored); the
    next seq after the run is the frame that came next.
    """
    boots = sorted({boot_id for boot_id, _ in seqs})
    top = dict(session.execute(select(VehicleBoot.boot_id, VehicleBoot.max_seq)
                               .where(VehicleBoot.vehicle_pk == pk, VehicleBoot.boot_id.in_(boots))).all())
    out = []
    for boot_id, seq in sorted(set(seqs)):
        if boot_id in top and seq <= top[boot_id] + 1:
            out.append((boot_id, seq))
            top[boot_id] = max(top[boot_id], seq)
    return out


def _greatest(session: Session, statement):  # type: ignore[no-untyped-def]
    """max(stored, new) as SQL: GREATEST on PostgreSQL, the two-argument MAX on SQLite."""
    if session.get_bind().dialect.name == "postgresql":
        return func.greatest(VehicleBoot.max_seq, statement.excluded.max_seq)
    return func.max(VehicleBoot.max_seq, statement.excluded.max_seq)


def _max_seq_by_boot(frames: Sequence[Frame]) -> dict[str, tuple[int, int]]:
    out: dict[str, tuple[int, int]] = {}
    for frame in frames:
        top, n = out.get(frame.boot_id, (-1, 0))
        out[frame.boot_id] = (max(top, frame.seq), n + 1)
    return out


def _continues(last_seq: dict[str, int], accepted: Sequence[Frame]) -> bool:
    """Whether ``accepted`` (in order) only extends, seq by seq, runs this worker already holds."""
    expected = dict(last_seq)
    for frame in accepted:
        if expected.get(frame.boot_id) != frame.seq - 1:
            return False
        expected[frame.boot_id] = frame.seq
    return True


def _note_boot(session: Session, pk: int, boot_id: str, seqs: tuple[int, int], now: dt.datetime) -> None:
    top, n = seqs
    insert = postgresql.insert if session.get_bind().dialect.name == "postgresql" else sqlite.insert
    statement = insert(VehicleBoot).values(vehicle_pk=pk, boot_id=boot_id, first_seen_at=now, max_seq=top, frames_seen=n)
    # Upsert: a worker taking over a vehicle mid-boot must not fail on the other worker's row.
    session.execute(statement.on_conflict_do_update(
        index_elements=["vehicle_pk", "boot_id"],
        set_={"max_seq": _greatest(session, statement),
              "frames_seen": VehicleBoot.frames_seen + statement.excluded.frames_seen},
    ))
