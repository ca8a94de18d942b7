"""The storage end of ingest, shared by live Zenoh ingest and ``adhesion replay --store``.

Each batch is one transaction: frames are claimed in the ledger (a frame seen before is dropped
as a duplicate, or a conflict when its content differs), the vehicles' counters move by what the
batch did, the estimates are stored, and the passes that ended are stored with their rollups
(and linked to their estimates). Estimator state lives in memory, one stream per vehicle, and
only ever sees frames the ledger accepted.

A batch is planned, then written: the ledger claims every vehicle's frames in one statement,
each vehicle's estimators run in memory, and then each table gets one statement for the whole
batch (estimates, passes, rollups, boots, counters). The cost of storage is then per batch, not
per vehicle or per pass. Vehicles are written in sorted key order, so that two workers holding
the same vehicles (a hand-over) lock their rows in the same order instead of deadlocking.

A failure is either transient (:func:`transient_database_error`: the database away or locked, a
deadlock or serialization victim), which fails the whole batch for the caller to retry, or about
the data. A frame the estimators cannot digest undoes that vehicle's claims only; a write that
fails for a data reason is retried vehicle by vehicle (each in a savepoint), so only the vehicle
at fault loses its frames, and the others keep their estimator state.

The estimators run where the sink's :class:`~backend.ingest.streams.StreamHost` puts them: in
this thread, or in child processes (``ADHESION_ESTIMATOR_PROCESSES``). A batch is then
:meth:`IngestSink.begin`-ed (read, and handed to the estimators) and later
:meth:`IngestSink.complete`-d (claimed and written), so that the live worker writes one batch
while the next is estimated; :meth:`IngestSink.process` does both at once.

A vehicle's estimator state that ran ahead of the database (its batch was undone) is dropped,
but not its open pass as it was before the batch: that pass's estimates are stored already, so
it is kept (:attr:`IngestSink._parked`) until the vehicle's state is made again (the pass goes
on) or the next :meth:`IngestSink.flush` stores it. Otherwise those estimates would stay in no
pass and in no rollup.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import sqlite3
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field, replace
from zoneinfo import ZoneInfo

from sqlalchemy import exc as sa_exc
from sqlalchemy import select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, sessionmaker

from backend.codec import Frame, Rejection, RejectReason, frame_digest
from backend.ingest.streams import LocalStreams, PushOutcome, StreamHandle, StreamHost
from backend.network.matching import MapMatcher
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.passes import Pass, PassBuilder
from backend.pipeline.vehicle_stream import EstimateRecord
from backend.storage.db import read_session_factory
from backend.storage.estimates_store import estimate_rows, insert_estimate_rows, store_passes
from backend.storage.key_sets import key_join, key_params
from backend.storage.ledger import REJECTED_DIGEST, Claim, FrameRef, claim_frames, claim_many, peek_many, peek_unknown, unclaim
from backend.storage.models import Vehicle, VehicleRejection
from backend.storage.segment_index import SegmentIndex
from backend.storage.vehicles_store import (CounterUpdate, add_counters, find_vehicle_pks, load_health, note_boots, plausible_seqs,
                                            refresh_frames_missing, refresh_frames_missing_many, vehicle_pk)
from estimator.estimation.vehicle import EstimatorSpec


log = logging.getLogger(__name__)

UNKNOWN_CLASS = "unknown"  # a vehicle known only from rejected frames
# SQLite reports a busy or unreachable file and a bad statement with the same exception class.
# Reasons checked after the identity (bad_id, key_mismatch: codec.RejectReason's order): such a
# frame's boot and seq are its vehicle's own, so the seq is accounted as rejected, not missing.
_IDENTIFIED_REASONS = frozenset(list(RejectReason)[list(RejectReason).index(RejectReason.KEY_MISMATCH) + 1:])
_SEQ_MAX = 2**63 - 1

FLUSH_RETRY_DELAYS_S = (0.5, 1.0, 2.0, 4.0)  # a flush retried on transient errors, then left for the next one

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
    pk: int | None  # None until the vehicle's row is created (in the batch's write transaction)
    stream: StreamHandle  # a VehicleStream where the sink's own thread runs the estimators (LocalStreams)
    first_write: bool = True  # the state is new in this process: its first batch checks the row's class
    passes: PassBuilder = field(default_factory=PassBuilder)
    missing_reported: int = 0
    last_seq: dict[str, int] = field(default_factory=dict)  # per boot: the last seq this worker accepted


@dataclass
class _VehiclePlan:
    """One vehicle's part of a batch, computed before anything of it is written."""

    key: tuple[str, str]
    state: _VehicleState
    part: BatchResult  # added to the batch's result once written
    frames: list[Frame]
    refs: list[FrameRef]
    claims: list[Claim]  # those the estimators went by (predicted, then confirmed by the claim)
    located: list[tuple[EstimateRecord, str | None]]  # each estimate and its segment (None: in no pass)
    ended: list[Pass]  # passes that ended in this batch
    boots: list[tuple[str, int, int]]  # (boot_id, highest new seq, new seqs)
    counters: CounterUpdate
    refresh_missing: bool
    health: dict | None
    accepted: list[Frame]
    passes_before: PassBuilder  # the vehicle's passes before this batch (what a failure goes back to)


#: A vehicle's part of a batch between begin and complete: (key, state, frames, predicted claims).
_Ready = tuple[tuple[str, str], _VehicleState, list[Frame], list[Claim]]


@dataclass
class PendingBatch:
    """A batch between :meth:`IngestSink.begin` and :meth:`IngestSink.complete`."""

    rejections: Sequence[Rejection]
    by_vehicle: dict[tuple[str, str], list[Frame]]  # sorted by key
    refs: dict[tuple[str, str], list[FrameRef]]
    ready: list[_Ready]  # the vehicles whose frames were handed to their estimators
    ticket: object  # the estimators' work (StreamHost.submit)
    result: BatchResult
    again: dict[int, PushOutcome] = field(default_factory=dict)  # by position in ready: pushed again (IngestSink._push_again)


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
        streams: StreamHost | None = None,
    ) -> None:
        self._sessions = sessions
        self._read_sessions = read_session_factory(sessions)
        self._matcher = matcher
        self._segments = segments
        self._calibrations = calibrations
        self._specs = specs
        self._zone = zone
        self._threshold = low_threshold
        self._max_gap_s = max_gap_s
        self._now = now
        self._vehicles: dict[tuple[str, str], _VehicleState] = {}
        # Open passes of vehicles whose state was dropped (vehicle pk, builder): stored estimates
        # waiting for their pass, continued by the vehicle's next state or stored by flush().
        self._parked: dict[tuple[str, str], tuple[int, PassBuilder]] = {}
        #: Where the vehicles' estimators run (default: here, in the caller's thread).
        self.streams: StreamHost = streams if streams is not None else LocalStreams(calibrations, specs, matcher, max_gap_s)
        self._pending: list[PendingBatch] = []  # begun, not completed yet, in the order begun

    def close(self) -> None:
        """Stop the estimator processes, if any (the sink takes no batch after this)."""
        self.streams.close()

    def process(self, frames: Sequence[Frame], rejections: Sequence[Rejection] = ()) -> BatchResult:
        """Store one batch (frames of any vehicles, each vehicle's in order)."""
        if self._pending:
            raise RuntimeError("batches must be completed in the order they were begun: complete or abandon the pending ones first")
        return self.complete(self.begin(frames, rejections))

    def begin(self, frames: Sequence[Frame], rejections: Sequence[Rejection] = ()) -> PendingBatch:
        """The first half of :meth:`process`: read what the database holds of the batch's frames and
        hand every vehicle's new frames to its estimators.

        Where the estimators run in other processes (``streams.overlaps``) they work while the
        caller completes the batch before: ``begin(next)``, then ``complete(previous)``, then
        ``complete(next)``; batches are completed in the order begun. Each vehicle's frames reach
        its estimators in order: where a vehicle's state was dropped or replaced after a batch
        was begun (one of its frames failed, its claims changed, it went offline), that batch's
        frames are pushed again through its state now, before a later batch's (here) or at
        :meth:`complete`. If a batch fails as a whole, the one begun after it must be
        :meth:`abandon`-ed before the failed one is retried, and then processed again.
        """
        result = BatchResult()
        grouped: dict[tuple[str, str], list[Frame]] = defaultdict(list)
        for frame in frames:
            grouped[frame.vehicle].append(frame)
        # Sorted: every worker locks vehicle rows in the same order (no deadlock between them).
        by_vehicle = {key: grouped[key] for key in sorted(grouped)}
        try:
            refs, ready = self._prepare(by_vehicle, result)
            started = time.perf_counter()
            for earlier in self._pending:  # their frames first, where a vehicle's state changed since
                self._push_again(earlier, only=by_vehicle.keys())
            ticket = self.streams.submit([(state.stream, _accepted(frames, predicted)) for _key, state, frames, predicted in ready])
            result.estimate_s += time.perf_counter() - started
        except Exception:
            for key in by_vehicle:  # no state may stay ahead of the database (see complete)
                self._drop_state(key, None)
            raise
        pending = PendingBatch(rejections, by_vehicle, refs, ready, ticket, result)
        self._pending.append(pending)
        return pending

    def abandon(self, pending: PendingBatch) -> None:
        """Give up a begun batch (the one before it failed): its vehicles' states, which saw its
        frames, are dropped (their open passes kept); process its frames again afterwards."""
        self._pending.remove(pending)
        self.streams.collect(pending.ticket)  # read and ignored: a child answers in order
        for key, state, _frames, _predicted in pending.ready:
            if self._vehicles.get(key) is state:
                self._drop_state(key, state.passes.copy())  # none of its records were added to the passes

    def complete(self, pending: PendingBatch) -> BatchResult:
        """The second half of :meth:`process`: take the estimates, claim the frames and store the batch."""
        if not self._pending or self._pending[0] is not pending:
            raise RuntimeError("batches must be completed in the order they were begun")
        self._pending.pop(0)
        result = pending.result
        now = self._now()
        rejected = self._rejections_by_vehicle(pending.rejections, result)
        keys = list(pending.by_vehicle)
        plans: list[_VehiclePlan] = []
        try:
            started = time.perf_counter()
            pushed = self.streams.collect(pending.ticket)
            self._push_again(pending)
            pushed = [pending.again.get(i, outcome) for i, outcome in enumerate(pushed)]
            result.estimate_s += time.perf_counter() - started
            plans = self._plans(pending, pushed, result)
            with self._sessions() as session, session.begin():
                _lock_vehicle_rows(session, sorted(set(keys) | set(rejected)))
                plans = self._claim(session, plans, result, now)
                self._write(session, plans, result, now)
                for key in sorted(rejected):  # after the frames: their boots say which rejected seqs are plausible
                    self._store_rejections(session, key, rejected[key], now)
        except Exception:
            # The transaction is gone: no in-memory state may stay ahead of it (cached keys of rows
            # that were never committed, estimator windows that saw frames the ledger does not have).
            before = {plan.key: plan.passes_before for plan in plans}
            for key in pending.by_vehicle:
                self._drop_state(key, before.get(key))
            raise
        return result

    def _drop_state(self, key: tuple[str, str], passes_before: PassBuilder | None) -> None:
        """Forget a vehicle's state that ran ahead of the database, keeping the open pass it had
        before (``passes_before``: its estimates were committed by an earlier batch)."""
        state = self._pop_state(key)
        if state is not None and state.pk is not None and passes_before is not None and passes_before.pending():
            self._parked[key] = (state.pk, passes_before)

    def _pop_state(self, key: tuple[str, str]) -> _VehicleState | None:
        state = self._vehicles.pop(key, None)
        if state is not None:
            self.streams.discard(state.stream)
        return state

    def _prepare(self, by_vehicle: dict[tuple[str, str], list[Frame]], result: BatchResult
                 ) -> tuple[dict[tuple[str, str], list[FrameRef]], list[_Ready]]:
        """What the ledger holds of each vehicle's frames, and each vehicle's state (made if new),
        before the write transaction (reads only: on SQLite, other workers write meanwhile)."""
        with self._read_sessions() as session:
            pks = self._known_pks(session, list(by_vehicle))
            refs = {key: [FrameRef(f.boot_id, f.seq, f.t0_ns, frame_digest(f)) for f in frames] for key, frames in by_vehicle.items()}
            known = {key: pk for key, pk in pks.items() if pk is not None}
            peeked = peek_many(session, {pk: refs[key] for key, pk in known.items()})
            health = {key: load_health(session, pk) for key, pk in known.items() if key not in self._vehicles}
        ready = []
        for key, frames in by_vehicle.items():
            # A vehicle the database has never seen holds no frame yet (repeats in the batch aside).
            predicted = peeked[known[key]] if key in known else peek_unknown(refs[key])
            try:
                state = self._vehicles.get(key) or self._new_state(frames[0], pks[key], health.get(key, {}))
            except Exception as error:  # one vehicle's bad data (or a bug its data triggers) costs that vehicle only
                self._log_failed(key, frames, error)
                self._drop_state(key, None)
                result.failed[key] = len(frames)
                continue
            ready.append((key, state, frames, predicted))
        return refs, ready

    def _push_again(self, pending: PendingBatch, only: Collection[tuple[str, str]] | None = None) -> None:
        """Push the frames of every vehicle (of ``only``) whose state changed since ``pending`` was
        begun again through its state now (made anew if it has none); the outcomes go to
        ``pending.again``, so that no estimate comes from a dropped state."""
        stale = [i for i, (key, state, _frames, _predicted) in enumerate(pending.ready)
                 if (only is None or key in only) and self._vehicles.get(key) is not state]
        if not stale:
            return
        keys = [pending.ready[i][0] for i in stale]
        with self._read_sessions() as session:
            pks = self._known_pks(session, keys)
            health = {key: load_health(session, pk) for key, pk in pks.items() if pk is not None and key not in self._vehicles}
        redo = []
        for i in stale:
            key, _old, frames, predicted = pending.ready[i]
            try:
                state = self._vehicles.get(key) or self._new_state(frames[0], pks[key], health.get(key, {}))
            except Exception as error:
                pending.again[i] = error
                continue
            pending.ready[i] = (key, state, frames, predicted)
            redo.append(i)
        again = self.streams.push_many([(pending.ready[i][1].stream, _accepted(pending.ready[i][2], pending.ready[i][3])) for i in redo])
        pending.again.update(zip(redo, again, strict=True))

    def _plans(self, pending: PendingBatch, pushed: list[PushOutcome], result: BatchResult) -> list[_VehiclePlan]:
        """Each vehicle's part of the batch from what its estimators gave (a vehicle that failed: counted, its state dropped)."""
        plans = []
        for (key, state, frames, predicted), outcome in zip(pending.ready, pushed, strict=True):
            passes_before = state.passes.copy()  # as the batch before left them (complete runs in batch order)
            try:
                plan = self._estimate(key, state, frames, pending.refs[key], predicted, passes_before, outcome)
            except Exception as error:
                self._log_failed(key, frames, error)
                plan = None
            if plan is None:  # nothing of it is claimed
                self._drop_state(key, passes_before)
                result.failed[key] = len(frames)
            else:
                plans.append(plan)
        return plans

    def _known_pks(self, session: Session, keys: list[tuple[str, str]]) -> dict[tuple[str, str], int | None]:
        pks: dict[tuple[str, str], int | None] = {key: state.pk for key in keys if (state := self._vehicles.get(key)) is not None}
        missing = [key for key in keys if pks.get(key) is None]
        pks.update(find_vehicle_pks(session, missing))
        return pks

    def _claim(self, session: Session, plans: list[_VehiclePlan], result: BatchResult, now: dt.datetime) -> list[_VehiclePlan]:
        """Create the rows of vehicles seen for the first time, claim every frame (one ledger
        statement), and re-estimate a vehicle whose claims differ from what was predicted."""
        kept = []
        for plan in plans:
            if plan.state.pk is None and not self._create_vehicle(session, plan, result, now):
                continue
            if plan.state.first_write:
                # A vehicle first seen through a rejected frame was recorded with an unknown class.
                session.execute(update(Vehicle).where(Vehicle.id == plan.state.pk, Vehicle.vehicle_class == UNKNOWN_CLASS)
                                .values(vehicle_class=plan.frames[0].vehicle_class))
            kept.append(plan)
        claims = claim_many(session, {plan.state.pk: plan.refs for plan in kept}, now)
        out = []
        for plan in kept:
            actual = claims[plan.state.pk]
            if actual != plan.claims:
                # Another worker stored some of these frames since the peek (a hand-over): the
                # estimators saw the wrong frames, so they start again on what this worker claimed.
                log.info("claims of %s/%s changed since the estimate; its estimators restart", *plan.key,
                         extra={"event": "claims_changed", "fleet": plan.key[0], "vehicle_id": plan.key[1]})
                pk = plan.state.pk
                self._pop_state(plan.key)
                health_flags = load_health(session, pk)
                try:
                    state = self._new_state(plan.frames[0], pk, health_flags, passes=plan.passes_before.copy())
                    started = time.perf_counter()
                    [outcome] = self.streams.push_many([(state.stream, _accepted(plan.frames, actual))])
                    elapsed = time.perf_counter() - started
                    redone = self._estimate(plan.key, state, plan.frames, plan.refs, actual, plan.passes_before, outcome)
                    if redone is not None:
                        redone.part.estimate_s += elapsed
                except Exception as error:
                    self._log_failed(plan.key, plan.frames, error)
                    redone = None
                if redone is None:
                    self._fail(session, replace(plan, claims=actual), result)
                    continue
                plan = redone
            out.append(plan)
        return out

    def _create_vehicle(self, session: Session, plan: _VehiclePlan, result: BatchResult, now: dt.datetime) -> bool:
        """First sight: the vehicle's row, in its own savepoint (a bad row costs this vehicle only)."""
        frame = plan.frames[0]
        try:
            with session.begin_nested():
                pk = vehicle_pk(session, frame.fleet, frame.vehicle_id, frame.vehicle_class, now)
        except Exception as error:
            if transient_database_error(error):
                raise
            self._log_failed(plan.key, plan.frames, error)
            self._pop_state(plan.key)  # new in this batch: it has no earlier pass to keep
            result.failed[plan.key] = len(plan.frames)
            return False
        plan.state.pk = pk
        return True

    def _new_state(self, frame: Frame, pk: int | None, health_flags: dict, passes: PassBuilder | None = None) -> _VehicleState:
        """A vehicle's state, going on with ``passes`` or else with its parked open pass, if any."""
        stream = self.streams.new_stream(frame.fleet, frame.vehicle_id, frame.vehicle_class, health_flags)
        parked = self._parked.get(frame.vehicle)
        if passes is None and parked is not None and parked[0] == pk:
            passes = self._parked.pop(frame.vehicle)[1]
        state = self._vehicles[frame.vehicle] = _VehicleState(pk, stream, passes=passes or PassBuilder())
        return state

    def _estimate(self, key: tuple[str, str], state: _VehicleState, frames: list[Frame], refs: list[FrameRef],
                  claims: list[Claim], passes_before: PassBuilder, pushed: PushOutcome) -> _VehiclePlan | None:
        """One vehicle's part of the batch, computed in memory (None: its estimators failed).

        ``passes_before`` is a copy of the vehicle's passes as they were before this batch;
        ``pushed``, what its stream gave for the frames ``claims`` accept (:func:`_accepted`).
        """
        accepted = _accepted(frames, claims)
        part = BatchResult(accepted=len(accepted), duplicate=sum(c is Claim.DUPLICATE for c in claims),
                           conflict=sum(c is Claim.CONFLICT for c in claims))
        if isinstance(pushed, BaseException):
            self._log_failed(key, frames, pushed)
            return None
        records: list[EstimateRecord] = []
        for frame, completed in zip(accepted, pushed, strict=True):
            if any(math.isfinite(r.mu) for r in completed):
                part.completing.append((frame.fleet, frame.vehicle_id, frame.boot_id, frame.seq))
            records.extend(completed)
        # Estimates are stored with the frame that completes them (latency, interfaces.md §3)
        # and linked to their pass when it ends. Off the map, or direction not known yet: in no pass.
        located = []
        for record in records:
            segment = self._segments.find(record.line_id, record.chainage_m)
            located.append((record, segment if segment is not None and record.direction is not None else None))
        ended = [p for record, segment in located for p in state.passes.add(record, segment)]
        part.estimates = sum(math.isfinite(r.mu) for r in records)
        part.records = records
        new_seqs = [f for f, c in zip(frames, claims) if c is Claim.ACCEPTED]  # a reclaimed seq was counted when rejected
        last = max(accepted, key=lambda f: f.t_end_ns) if accepted else None
        placed = next((r for r in reversed(records) if r.line_id is not None), None) if last is not None else None
        counters = CounterUpdate(
            0, len(accepted), part.duplicate, part.conflict, sum(r.line_id is None for r in records),  # pk set when written
            last_frame_at=dt.datetime.fromtimestamp(last.t_end_ns / 1e9, tz=dt.UTC) if last is not None else None,
            last_lat=last.lat if last is not None else None, last_lon=last.lon if last is not None else None,
            last_line_id=placed.line_id if placed is not None else None,
            last_chainage_m=placed.chainage_m if placed is not None else None, placed=placed is not None,
        )
        return _VehiclePlan(
            key, state, part, frames, refs, claims, located, ended,
            [(boot_id, top, n) for boot_id, (top, n) in _max_seq_by_boot(new_seqs).items()], counters,
            # From the boots and the ledger, not this worker's memory: right over restarts and
            # workers. Frames that only extend a boot's run seamlessly cannot change it (max_seq
            # and frames_seen grow together), so the steady state skips the subquery.
            refresh_missing=not _continues(state.last_seq, accepted),
            health=state.stream.health.pending() if state.stream.health is not None else None,
            accepted=accepted,
            passes_before=passes_before,
        )

    def _write(self, session: Session, plans: list[_VehiclePlan], result: BatchResult, now: dt.datetime) -> None:
        """Every vehicle's part in one set of statements; if that fails for a reason in the data,
        each vehicle's part on its own, so that one bad vehicle costs only its own frames."""
        try:
            with session.begin_nested():
                self._write_parts(session, plans, now)
            done = plans
        except Exception as error:
            if transient_database_error(error):
                raise  # the transaction is lost or a deadlock victim: the caller retries the batch
            log.warning("a batch of %d vehicles could not be written together (%s); writing each on its own", len(plans), error,
                        extra={"event": "batch_write_split", "vehicles": len(plans)})
            done = []
            for plan in plans:
                try:
                    with session.begin_nested():
                        self._write_parts(session, [plan], now)
                    done.append(plan)
                except Exception as vehicle_error:
                    if transient_database_error(vehicle_error):
                        raise
                    self._log_failed(plan.key, plan.accepted, vehicle_error)
                    self._fail(session, plan, result)
        for plan in done:
            plan.state.first_write = False
            for frame in plan.accepted:
                plan.state.last_seq[frame.boot_id] = max(frame.seq, plan.state.last_seq.get(frame.boot_id, frame.seq))
            if plan.health is not None:
                plan.state.stream.health.persisted(plan.health)  # a failed batch drops the whole state anyway
            result.add(plan.part)

    def _write_parts(self, session: Session, plans: Sequence[_VehiclePlan], now: dt.datetime) -> None:
        insert_estimate_rows(session, [row for plan in plans for row in estimate_rows(plan.state.pk, plan.located)])
        ended = [(plan.state.pk, p) for plan in plans for p in plan.ended]
        ids = iter(store_passes(session, ended, self._zone, self._threshold, estimates_stored=True))
        for plan in plans:
            plan.part.passes = sum(next(ids) is not None for _ in plan.ended)
        note_boots(session, [(plan.state.pk, *boot) for plan in plans for boot in plan.boots], now)
        add_counters(session, [replace(plan.counters, pk=plan.state.pk) for plan in plans])
        refresh_frames_missing_many(session, [plan.state.pk for plan in plans if plan.refresh_missing])
        for plan in plans:
            if plan.health is not None:
                session.execute(update(Vehicle).where(Vehicle.id == plan.state.pk).values(health=plan.health))

    def _fail(self, session: Session, plan: _VehiclePlan, result: BatchResult) -> None:
        """Undo a vehicle's claims in this batch and drop its state (it ran ahead of the database)."""
        unclaim(session, plan.state.pk, [r for r, c in zip(plan.refs, plan.claims) if c is Claim.ACCEPTED],
                [r for r, c in zip(plan.refs, plan.claims) if c is Claim.RECLAIMED])
        self._drop_state(plan.key, plan.passes_before)
        result.failed[plan.key] = len(plan.refs)

    @staticmethod
    def _log_failed(key: tuple[str, str], frames: Sequence[Frame], error: BaseException) -> None:
        log.error("frames of %s/%s could not be processed; counted as failed", *key, exc_info=error,
                  extra={"event": "vehicle_frames_failed", "fleet": key[0], "vehicle_id": key[1], "frames": len(frames),
                         "seq_first": frames[0].seq if frames else None, "seq_last": frames[-1].seq if frames else None})

    def flush(self, vehicle: tuple[str, str] | None = None) -> int:
        """End open passes (all vehicles, or one that went offline, and those parked) and store them.

        One transaction, the passes in vehicle order (the lock order of :meth:`process`), retried
        on transient errors (:data:`FLUSH_RETRY_DELAYS_S`). If it still fails, the passes stay
        open in memory and the error is raised: the next flush tries them again. A vehicle whose
        passes the database refuses for a reason in the data loses those passes only.
        """
        builders = [(key, state.pk, state.passes) for key, state in self._vehicles.items()
                    if (vehicle is None or key == vehicle) and state.pk is not None]
        builders += [(key, pk, passes) for key, (pk, passes) in self._parked.items()]
        builders.sort(key=lambda item: item[0])
        groups = [[(pk, p) for p in passes.pending()] for _, pk, passes in builders]
        groups = [group for group in groups if group]
        stored = self._store_ended(groups) if groups else 0
        for key, _, passes in builders:
            passes.flush()
            self._parked.pop(key, None)
        return stored

    def _store_ended(self, groups: list[list[tuple[int, Pass]]]) -> int:
        """Store each vehicle's ended passes (``groups``) in one transaction; the number stored."""
        for delay in (*FLUSH_RETRY_DELAYS_S, None):
            try:
                with self._sessions() as session, session.begin():
                    return self._store_groups(session, groups)
            except Exception as error:
                if delay is None or not transient_database_error(error):
                    raise
                log.warning("storing the open passes of %d vehicles failed (%s); trying again in %.1f s", len(groups), error, delay,
                            extra={"event": "flush_retry", "vehicles": len(groups)})
                time.sleep(delay)
        raise AssertionError("unreachable")

    def _store_groups(self, session: Session, groups: list[list[tuple[int, Pass]]]) -> int:
        def store(ended: list[tuple[int, Pass]]) -> int:
            with session.begin_nested():
                return sum(i is not None for i in store_passes(session, ended, self._zone, self._threshold, estimates_stored=True))

        try:
            return store([item for group in groups for item in group])
        except Exception as error:
            if transient_database_error(error):
                raise
        stored = 0
        for group in groups:  # one vehicle's bad pass must not keep the others' from being stored
            try:
                stored += store(group)
            except Exception as error:
                if transient_database_error(error):
                    raise
                log.exception("the open passes of vehicle %d could not be stored; dropped", group[0][0],
                              extra={"event": "passes_failed", "vehicle_pk": group[0][0], "passes": len(group)})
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
        """Drop a vehicle's in-memory state (it went offline); its open pass is stored first (or,
        if that fails, parked for the next flush)."""
        try:
            self.flush(vehicle)
        finally:
            state = self._pop_state(vehicle)
            if state is not None and state.pk is not None and state.passes.pending():
                self._parked[vehicle] = (state.pk, state.passes)
            self.streams.forget_vehicle(vehicle)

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
        plausible = plausible_seqs(session, pk, rejected.seqs)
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
            note_boots(session, [(pk, boot_id, max(seqs), len(seqs)) for boot_id, seqs in sorted(seen.items())], now)
            if seen:
                refresh_frames_missing(session, pk)
        insert = postgresql.insert if session.get_bind().dialect.name == "postgresql" else sqlite.insert
        for reason, count in sorted(reasons.items()):
            statement = insert(VehicleRejection).values(vehicle_pk=pk, reason=reason, count=count)
            session.execute(statement.on_conflict_do_update(
                index_elements=["vehicle_pk", "reason"], set_={"count": VehicleRejection.count + statement.excluded.count}
            ))


def _accepted(frames: Sequence[Frame], claims: Sequence[Claim]) -> list[Frame]:
    """The frames the ledger gives (or would give) this worker: its estimators see these."""
    return [f for f, c in zip(frames, claims) if c in (Claim.ACCEPTED, Claim.RECLAIMED)]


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


def _lock_vehicle_rows(session: Session, keys: Sequence[tuple[str, str]]) -> None:
    """On PostgreSQL, lock the batch's existing vehicle rows first, in key order (byte order, as
    Python sorts), so that whatever the batch later touches per vehicle (counters, boots,
    rejections) never takes a vehicle lock out of that order. SQLite locks the whole file."""
    if not keys or session.get_bind().dialect.name != "postgresql":
        return
    session.execute(_LOCK_VEHICLES, key_params("postgresql", keys, _VEHICLE_KINDS))


_VEHICLE_KINDS = ("str", "str")  # fleet, vehicle_id
_LOCK_VEHICLES = (select(Vehicle.id)
                  .select_from(key_join("postgresql", Vehicle.__table__, (Vehicle.fleet, Vehicle.vehicle_id), _VEHICLE_KINDS))
                  .order_by(Vehicle.fleet.collate("C"), Vehicle.vehicle_id.collate("C")).with_for_update(of=Vehicle.__table__))
