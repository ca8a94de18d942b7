"""A transport that gives each worker of a shard group its own vehicles (docs/scale_out.md).

Every worker of a group subscribes to all the frames and declares the liveliness token
``adhesion/v1/_workers/<group>/<worker_id>``. A vehicle belongs to the live worker with the
highest rendezvous weight for it, so a worker joining or leaving moves only the vehicles it
gains or loses (about 1/n of them). Frames of a vehicle this worker owns reach the wrapped
handler; frames of the others are kept in a short ring (the last ``buffer_s`` seconds, bounded in
bytes) so that when a vehicle moves here — its owner left or died, or this worker just joined —
the frames its old owner may not have stored are replayed first, then live ones.

A hand-over waits ``handover_delay_s`` (the old owner finishes the batches it has queued), then
asks ``already_stored`` (the shared frame ledger) which buffered frames are stored and replays
only the others: frames stored by the old owner are not offered again, so they do not show up
as duplicates in the vehicle's counters. Whatever slips through (an old owner still draining a
long queue) is still stored once: the ledger's unique key decides.

The ownership test reads the vehicle from the key; payloads are only opened (for boot_id and
seq) when buffered frames are replayed.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import msgpack

from backend.codec import is_valid_id, parse_alive_key, parse_frame_key
from backend.transport.base import LivelinessChange, Sample, Transport
from backend.transport.keyexpr import matches

log = logging.getLogger(__name__)

WORKERS_PREFIX = "adhesion/v1/_workers"
REMOVAL_CONFIRMATIONS = 4  # membership queries in a row that must miss a worker before it is dropped (see _reconcile)
RECHECK_MIN_S = 0.5  # the shortest interval between membership queries while an answer awaits confirmation

FrameId = tuple[str, int]  # (boot_id, seq)
#: ``(fleet, vehicle_id, frame ids) -> the ids already stored`` (the shared frame ledger).
StoredLookup = Callable[[str, str, Sequence[FrameId]], set[FrameId]]


def worker_key(group: str, worker_id: str) -> str:
    """The liveliness token of one worker of a shard group."""
    for name, value in (("shard group", group), ("worker id", worker_id)):
        if not is_valid_id(value):
            raise ValueError(f"{name} {value!r} must match [A-Za-z0-9_.-]{{1,64}}")
    return f"{WORKERS_PREFIX}/{group}/{worker_id}"


def group_keyexpr(group: str) -> str:
    """Key expression of the tokens of every worker of a shard group."""
    return f"{WORKERS_PREFIX}/{group}/*"


def rendezvous_owner(unit: str, members: Iterable[str]) -> str | None:
    """The member with the highest rendezvous weight for ``unit`` (None without members).

    Weights come from BLAKE2b, not ``hash()``, so every process agrees on them.
    """
    return max(members, key=lambda member: (_weight(member, unit), member), default=None)


def _weight(member: str, unit: str) -> int:
    return int.from_bytes(hashlib.blake2b(f"{member}\x00{unit}".encode(), digest_size=8).digest(), "big")


def unit_of(key: str) -> str:
    """What ownership is decided on: ``fleet/vehicle_id`` of a frame or alive key, else the key."""
    vehicle = parse_frame_key(key) or parse_alive_key(key)
    return f"{vehicle[0]}/{vehicle[1]}" if vehicle is not None else key


def peek_frame_id(payload: bytes) -> FrameId | None:
    """``(boot_id, seq)`` of an encoded frame, or None if the payload does not say."""
    try:
        fields = msgpack.unpackb(payload, raw=False)
    except Exception:  # any undecodable payload: the ingest service rejects it with its reason
        return None
    if not isinstance(fields, dict):
        return None
    boot_id, seq = fields.get("boot_id"), fields.get("seq")
    if not isinstance(boot_id, str) or not isinstance(seq, int) or isinstance(seq, bool):
        return None
    return boot_id, seq


@dataclass
class ShardCounters:
    """What the shard layer did with frames; read with :meth:`ShardedTransport.prometheus`."""

    delivered: int = 0  # live frames of owned vehicles handed to the service
    buffered: int = 0  # frames of other workers' vehicles kept in the ring
    evicted: int = 0  # ring entries dropped for age or size (their owner had them)
    replayed: int = 0  # buffered frames handed over at a takeover
    already_stored: int = 0  # buffered frames not replayed: the ledger had them
    unidentified: int = 0  # buffered frames not replayed: no boot_id/seq to check
    gained: int = 0  # vehicles taken over from another worker
    released: int = 0  # vehicles handed to another worker
    warmup_seconds: float = 0.0  # estimator-window refill after takeovers (not loss)


@dataclass
class _Ring:
    """One vehicle's recent frames, oldest first, bounded by age and bytes."""

    items: deque[tuple[float, Sample]] = field(default_factory=deque)
    size: int = 0

    def add(self, now: float, sample: Sample, max_age_s: float, max_bytes: int) -> int:
        self.items.append((now, sample))
        self.size += len(sample.payload)
        evicted = 0
        while self.items and (self.items[0][0] < now - max_age_s or self.size > max_bytes):
            self.size -= len(self.items.popleft()[1].payload)
            evicted += 1
        return evicted

    def take(self) -> list[Sample]:
        samples = [sample for _, sample in self.items]
        self.items.clear()
        self.size = 0
        return samples


AWAY, PENDING, LIVE = "away", "pending", "live"


@dataclass
class _Unit:
    """One vehicle as seen by one frame subscription."""

    mode: str
    ring: _Ring = field(default_factory=_Ring)
    deadline: float = 0.0
    epoch: int = 0  # bumped on every mode change: a takeover in flight checks it did not move
    warmup_due: bool = False


@dataclass
class _FrameSubscription:
    key_expr: str
    handler: Callable[[Sample], None]
    units: dict[str, _Unit] = field(default_factory=dict)
    upstream: object | None = None
    closed: bool = False


@dataclass
class _Watch:
    key_expr: str
    handler: Callable[[LivelinessChange], None]
    alive: dict[str, str] = field(default_factory=dict)  # unit -> alive key, every vehicle
    told: set[str] = field(default_factory=set)  # units this watch was told are online
    upstream: object | None = None
    closed: bool = False


class _Handle:
    def __init__(self, on_close: Callable[[], None]) -> None:
        self._on_close: Callable[[], None] | None = on_close

    def close(self) -> None:
        if self._on_close is not None:
            on_close, self._on_close = self._on_close, None
            on_close()


class ShardedTransport:
    """Wraps a :class:`Transport`; subscribers see only the vehicles this worker owns.

    :meth:`start` learns the group; the first :meth:`subscribe` joins it (subscription first,
    token second); :meth:`close` leaves it, so close it only after the ingest service stopped.

    Parameters
    ----------
    upstream
        The session to the router (its ``close`` is called by :meth:`close`).
    group, worker_id
        The shard group and this worker's id in it, each matching ``[A-Za-z0-9_.-]{1,64}``.
    buffer_s
        Seconds of other workers' frames kept per vehicle, for a takeover.
    buffer_bytes_per_vehicle
        Cap on one vehicle's ring, bytes (memory: vehicles × this, at most).
    handover_delay_s
        Seconds a takeover waits before replaying (the old owner stores what it has queued).
    reconcile_s
        Period of the full membership query that repairs a missed liveliness event, seconds.
    already_stored
        Which buffered frames are already stored (the shared ledger); None replays them all.
    warmup_s_per_takeover
        Seconds of per-second estimates a takeover costs while the estimator windows refill.
    """

    def __init__(
        self,
        upstream: Transport,
        group: str,
        worker_id: str,
        *,
        buffer_s: float = 15.0,
        buffer_bytes_per_vehicle: int = 2 * 1024 * 1024,
        handover_delay_s: float = 1.0,
        reconcile_s: float = 10.0,
        already_stored: StoredLookup | None = None,
        warmup_s_per_takeover: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.token_key = worker_key(group, worker_id)
        if buffer_s <= 0 or buffer_bytes_per_vehicle <= 0:
            raise ValueError("the takeover buffer needs a positive duration and size")
        self.upstream = upstream
        self.group = group
        self.worker_id = worker_id
        self.buffer_s = buffer_s
        self.buffer_bytes_per_vehicle = buffer_bytes_per_vehicle
        self.handover_delay_s = handover_delay_s
        self.reconcile_s = reconcile_s
        self.already_stored = already_stored
        self.warmup_s_per_takeover = warmup_s_per_takeover
        self.counters = ShardCounters()
        self._clock = clock
        self._lock = threading.RLock()
        self._members: set[str] = set()
        self._member_log: list[LivelinessChange] | None = None  # events seen during a reconcile
        self._suspect: set[str] | None = None  # a query's member set that differed, to confirm
        self._suspect_count = 0  # how many queries in a row have answered it
        self._joined_until: float | None = None  # None: not joined; else end of the join hand-over
        self._frames: list[_FrameSubscription] = []
        self._watches: list[_Watch] = []
        self._token: object | None = None
        self._group_watch: object | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Learn the group's members and start the hand-over thread (this worker joins later,
        with its first frame subscription, so that it buffers before anyone stops delivering)."""
        self._group_watch = self.upstream.watch_liveliness(group_keyexpr(self.group), self._on_member)
        self._reconcile(confirm=False)  # not a member yet: nothing is delivered on this view
        self._thread = threading.Thread(target=self._run, name=f"shard-{self.group}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Leave the group (other workers take this worker's vehicles over) and end the session."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._token is not None:
            self._token.close()  # type: ignore[attr-defined]
        if self._group_watch is not None:
            self._group_watch.close()  # type: ignore[attr-defined]
        for entry in [*self._frames, *self._watches]:
            if entry.upstream is not None:
                entry.upstream.close()  # type: ignore[attr-defined]
        self.upstream.close()

    # ------------------------------------------------------------------ Transport

    def publish(self, key: str, payload: bytes) -> None:
        self.upstream.publish(key, payload)

    def declare_token(self, key: str) -> object:
        return self.upstream.declare_token(key)

    def subscribe(self, key_expr: str, handler: Callable[[Sample], None]) -> _Handle:
        entry = _FrameSubscription(key_expr, handler)
        with self._lock:
            self._frames.append(entry)
        entry.upstream = self.upstream.subscribe(key_expr, lambda sample: self._on_frame(entry, sample))
        self._join()
        return _Handle(lambda: self._close_entry(entry, self._frames))

    def watch_liveliness(self, key_expr: str, handler: Callable[[LivelinessChange], None]) -> _Handle:
        entry = _Watch(key_expr, handler)
        with self._lock:
            self._watches.append(entry)
        entry.upstream = self.upstream.watch_liveliness(key_expr, lambda change: self._on_vehicle_liveliness(entry, change))
        return _Handle(lambda: self._close_entry(entry, self._watches))

    def alive(self, key_expr: str) -> list[str]:
        keys = self.upstream.alive(key_expr)
        with self._lock:
            return [k for k in keys if parse_alive_key(k) is None or self._owns(unit_of(k))]

    # ------------------------------------------------------------------ state

    def members(self) -> set[str]:
        with self._lock:
            return set(self._members)

    def owns(self, fleet: str, vehicle_id: str) -> bool:
        with self._lock:
            return self._owns(f"{fleet}/{vehicle_id}")

    def buffered_bytes(self) -> int:
        with self._lock:
            return sum(u.ring.size for s in self._frames for u in s.units.values())

    def prometheus(self) -> str:
        """The shard layer's metrics in the Prometheus text format."""
        with self._lock:
            c = self.counters
            members = len(self._members)
            owned = len({name for s in self._frames for name, u in s.units.items() if u.mode != AWAY})
            size = sum(u.ring.size for s in self._frames for u in s.units.values())
            frames = {"delivered": c.delivered, "buffered": c.buffered, "evicted": c.evicted, "replayed": c.replayed,
                      "already_stored": c.already_stored, "unidentified": c.unidentified}
            lines = [
                "# HELP adhesion_shard_members Live workers of this worker's shard group.",
                "# TYPE adhesion_shard_members gauge",
                f"adhesion_shard_members {members}",
                "# HELP adhesion_shard_owned_vehicles Vehicles this worker owns.",
                "# TYPE adhesion_shard_owned_vehicles gauge",
                f"adhesion_shard_owned_vehicles {owned}",
                "# HELP adhesion_shard_buffer_bytes Bytes of other workers' frames kept for a takeover.",
                "# TYPE adhesion_shard_buffer_bytes gauge",
                f"adhesion_shard_buffer_bytes {size}",
                "# HELP adhesion_shard_frames_total Frames by what the shard layer did with them.",
                "# TYPE adhesion_shard_frames_total counter",
                *(f'adhesion_shard_frames_total{{path="{path}"}} {n}' for path, n in frames.items()),
                "# HELP adhesion_shard_handovers_total Vehicles gained from or released to another worker.",
                "# TYPE adhesion_shard_handovers_total counter",
                f'adhesion_shard_handovers_total{{direction="gained"}} {c.gained}',
                f'adhesion_shard_handovers_total{{direction="released"}} {c.released}',
                "# HELP adhesion_shard_warmup_seconds_total Estimate-seconds spent refilling estimator windows after takeovers (warm-up, not loss).",
                "# TYPE adhesion_shard_warmup_seconds_total counter",
                f"adhesion_shard_warmup_seconds_total {c.warmup_seconds:g}",
            ]
        return "\n".join(lines) + "\n"

    def summary(self) -> str:
        """One line for the log at shutdown."""
        with self._lock:
            c = self.counters
            return (f"worker {self.worker_id} of shard group {self.group}: {c.delivered} frames delivered, "
                    f"{c.replayed} replayed, {c.already_stored} already stored, {c.gained} vehicles gained, "
                    f"{c.released} released, warm-up {c.warmup_seconds:g} s")

    # ------------------------------------------------------------------ internals

    def _owns(self, unit: str) -> bool:
        return self._joined_until is not None and rendezvous_owner(unit, self._members) == self.worker_id

    def _join(self) -> None:
        with self._lock:
            if self._joined_until is not None or self._closed:
                return
        # Let the subscription reach the router before the others see the token and stop.
        time.sleep(0.2)
        self._token = self.upstream.declare_token(self.token_key)
        with self._lock:
            # Alone in the group, nobody had the vehicles: no previous owner to wait for.
            others = bool(self._members - {self.worker_id})
            self._joined_until = self._clock() + (self.handover_delay_s if others else 0.0)
            self._members.add(self.worker_id)
            self._rebalance()
        log.info("worker %s joined shard group %s (%d members)", self.worker_id, self.group, len(self._members))

    def _on_member(self, change: LivelinessChange) -> None:
        worker = change.key.rsplit("/", 1)[-1]
        with self._lock:
            if self._member_log is not None:
                self._member_log.append(change)
            if worker == self.worker_id:
                return  # this worker is a member from its join until it closes
            before = set(self._members)
            (self._members.add if change.alive else self._members.discard)(worker)
            if self._members != before:
                log.info("shard group %s: worker %s %s (%d members)", self.group, worker,
                         "joined" if change.alive else "left", len(self._members))
                self._rebalance()

    def _reconcile(self, *, confirm: bool = True) -> None:
        """Compare the member set with a full query; repair it when queries in a row agree.

        Liveliness events are the source of truth. A query answered while this process (or the
        router's) is under load can miss tokens (its replies wait behind blocked callbacks), so
        an odd answer is only noted, and events seen while it ran cancel it. A member the query
        adds is repaired on the second answer in a row; one it drops only on the
        :data:`REMOVAL_CONFIRMATIONS`-th (a wrong removal moves that worker's vehicles twice,
        and a worker that really left has its token's removal delivered as an event anyway).
        """
        with self._lock:
            self._member_log = []
        try:
            keys = self.upstream.alive(group_keyexpr(self.group))
        except Exception:
            log.exception("shard group %s: membership query failed", self.group)
            with self._lock:
                self._member_log = None
            return
        with self._lock:
            events, self._member_log = self._member_log or [], None
            members = {k.rsplit("/", 1)[-1] for k in keys}
            for change in events:
                (members.add if change.alive else members.discard)(change.key.rsplit("/", 1)[-1])
            members.discard(self.worker_id)
            if self._joined_until is not None:
                members.add(self.worker_id)
            if members == self._members:
                self._suspect, self._suspect_count = None, 0
                return
            if confirm and (events or self._suspect != members):
                self._suspect, self._suspect_count = (None, 0) if events else (members, 1)
                return
            if confirm and self._members - members and self._suspect_count + 1 < REMOVAL_CONFIRMATIONS:
                self._suspect_count += 1  # the same members missing again: not yet convincing
                return
            if confirm:
                log.warning("shard group %s: membership repaired to %s", self.group, sorted(members))
            self._suspect, self._suspect_count = None, 0
            self._members = members
            self._rebalance()

    def _rebalance(self) -> None:
        """Apply the current membership to every vehicle (called with the lock held)."""
        now = self._clock()
        released: set[str] = set()
        for entry in self._frames:
            for name, unit in entry.units.items():
                owned = self._owns(name)
                if owned and unit.mode == AWAY:
                    unit.mode, unit.deadline, unit.warmup_due = PENDING, now + self.handover_delay_s, True
                    unit.epoch += 1
                    self.counters.gained += 1
                elif not owned and unit.mode != AWAY:
                    if unit.mode == LIVE:
                        unit.ring = _Ring()  # from now on, kept for the next takeover
                    unit.mode = AWAY
                    unit.epoch += 1
                    self.counters.released += 1
                    released.add(name)
        for watch in self._watches:
            for name, key in list(watch.alive.items()):
                owned = self._owns(name)
                if owned and name not in watch.told:
                    watch.told.add(name)
                    watch.handler(LivelinessChange(key, True))
                elif not owned and name in watch.told:
                    watch.told.discard(name)
                    watch.handler(LivelinessChange(key, False))
                    released.discard(name)
            # A vehicle that moved away without a token still has state in the service: an
            # offline makes the service store its open pass and drop its estimator windows.
            for name in released:
                fleet, _, vehicle_id = name.partition("/")
                key = f"adhesion/v1/{fleet}/{vehicle_id}/alive"
                if parse_alive_key(key) is not None and matches(watch.key_expr, key):
                    watch.handler(LivelinessChange(key, False))

    def _on_vehicle_liveliness(self, watch: _Watch, change: LivelinessChange) -> None:
        if parse_alive_key(change.key) is None:
            watch.handler(change)  # not a vehicle's token: nothing to share out
            return
        name = unit_of(change.key)
        with self._lock:
            if watch.closed:
                return
            if change.alive:
                watch.alive[name] = change.key
            else:
                watch.alive.pop(name, None)
            if change.alive and self._owns(name):
                watch.told.add(name)
                watch.handler(change)
            elif not change.alive and name in watch.told:
                watch.told.discard(name)
                watch.handler(change)

    def _on_frame(self, entry: _FrameSubscription, sample: Sample) -> None:
        now = self._clock()
        name = unit_of(sample.key)
        with self._lock:
            if entry.closed:
                return
            unit = entry.units.get(name)
            if unit is None:
                unit = entry.units[name] = self._new_unit(name, now)
            if unit.mode == LIVE:
                self._deliver(entry, unit, sample)
                self.counters.delivered += 1
                return
            self.counters.buffered += 1
            self.counters.evicted += unit.ring.add(now, sample, self.buffer_s, self.buffer_bytes_per_vehicle)

    def _new_unit(self, name: str, now: float) -> _Unit:
        if not self._owns(name):
            return _Unit(AWAY)
        assert self._joined_until is not None
        if now < self._joined_until:
            # Just joined: the vehicle's previous owner may still be storing its frames.
            self.counters.gained += 1
            return _Unit(PENDING, deadline=self._joined_until, warmup_due=True)
        return _Unit(LIVE)  # a vehicle new to the group: nobody had it

    def _deliver(self, entry: _FrameSubscription, unit: _Unit, sample: Sample) -> None:
        if unit.warmup_due:
            unit.warmup_due = False
            self.counters.warmup_seconds += self.warmup_s_per_takeover
        entry.handler(sample)

    def recheck_s(self) -> float:
        """Seconds to the next membership query while an odd answer awaits confirmation.

        A worker that left without its token's removal reaching us is seen missing by a query
        at most ``reconcile_s`` later, and dropped after REMOVAL_CONFIRMATIONS - 1 more; its
        vehicles are then replayed from the buffer after ``handover_delay_s``. The rechecks are
        spaced so that all of this fits in ``buffer_s`` (15 s by default: rechecks every 1.3 s),
        else the oldest buffered frames of those vehicles would be gone by the takeover.
        """
        spare = self.buffer_s - self.reconcile_s - self.handover_delay_s
        return min(self.reconcile_s, max(RECHECK_MIN_S, spare / (REMOVAL_CONFIRMATIONS - 1)))

    def _run(self) -> None:
        next_reconcile = self._clock() + self.reconcile_s
        while not self._stop.wait(0.05):
            try:
                self._complete_takeovers()
                if self._clock() >= next_reconcile:
                    self._reconcile()
                    with self._lock:
                        pending = self._suspect is not None
                    next_reconcile = self._clock() + (self.recheck_s() if pending else self.reconcile_s)
            except Exception:  # keep sharding alive whatever one takeover does
                log.exception("shard group %s: hand-over step failed", self.group)

    def _complete_takeovers(self) -> None:
        now = self._clock()
        with self._lock:
            due = [(entry, name, unit, unit.epoch, [s for _, s in unit.ring.items])
                   for entry in self._frames for name, unit in entry.units.items()
                   if unit.mode == PENDING and unit.deadline <= now]
        for entry, name, unit, epoch, snapshot in due:
            ids = {id(sample): peek_frame_id(sample.payload) for sample in snapshot}
            stored = self._stored(name, [i for i in ids.values() if i is not None])
            with self._lock:
                if unit.mode != PENDING or unit.epoch != epoch or entry.closed:
                    continue  # it moved again while the ledger was asked
                replayed = skipped = unidentified = 0
                for sample in unit.ring.take():
                    checked = id(sample) in ids
                    frame_id = ids.get(id(sample))
                    if checked and frame_id is None:
                        unidentified += 1  # the old owner rejected it already (and counted it)
                    elif checked and frame_id in stored:
                        skipped += 1
                    else:
                        self._deliver(entry, unit, sample)
                        replayed += 1
                unit.mode = LIVE
                unit.epoch += 1
                self.counters.replayed += replayed
                self.counters.already_stored += skipped
                self.counters.unidentified += unidentified
            if snapshot:
                log.info("worker %s took over %s: %d frames replayed, %d already stored", self.worker_id, name, replayed, skipped)

    def _stored(self, name: str, ids: list[FrameId]) -> set[FrameId]:
        fleet, _, vehicle_id = name.partition("/")
        if self.already_stored is None or not ids or not vehicle_id:
            return set()
        try:
            return self.already_stored(fleet, vehicle_id, ids)
        except Exception:  # the ledger still drops what is stored: replay all, count duplicates
            log.exception("could not ask the ledger about %s; replaying every buffered frame", name)
            return set()

    def _close_entry(self, entry: _FrameSubscription | _Watch, entries: list) -> None:  # type: ignore[type-arg]
        with self._lock:
            entry.closed = True
            if entry in entries:
                entries.remove(entry)
        if entry.upstream is not None:
            entry.upstream.close()  # type: ignore[attr-defined]
            entry.upstream = None
