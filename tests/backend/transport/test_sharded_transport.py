"""The shard layer on the in-memory transport: ownership, hand-over buffers, liveliness."""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Sequence

import msgpack
import pytest

from backend.codec import alive_key, frame_key
from backend.transport.base import LivelinessChange, Sample
from backend.transport.memory import MemoryNetwork, MemoryTransport
from backend.transport.sharded import REMOVAL_CONFIRMATIONS, ShardedTransport, _Ring, peek_frame_id, rendezvous_owner, unit_of, worker_key

from .contract import wait_for

VEHICLES = [f"V{i:03d}" for i in range(12)]


def payload(vehicle: str, seq: int, size: int = 0) -> bytes:
    return msgpack.packb({"vehicle_id": vehicle, "boot_id": "boot-1", "seq": seq, "pad": b"x" * size}, use_bin_type=True)


def seq_of(sample: Sample) -> tuple[str, int]:
    fields = msgpack.unpackb(sample.payload, raw=False)
    return fields["vehicle_id"], fields["seq"]


class Worker:
    """A sharded transport plus what a real worker would do: store what it is given, once."""

    def __init__(self, network: MemoryNetwork, ledger: "Ledger", name: str, **options: float) -> None:
        self.ledger = ledger
        self.transport = ShardedTransport(MemoryTransport(network), "g", name, already_stored=ledger.stored,
                                          handover_delay_s=options.pop("handover_delay_s", 0.1), **options)
        self.received: list[tuple[str, int]] = []
        self.changes: list[LivelinessChange] = []
        self.transport.start()
        self.watch = self.transport.watch_liveliness("adhesion/v1/**/alive", self.changes.append)
        self.subscription = self.transport.subscribe("adhesion/v1/**/imu", self.on_sample)

    def on_sample(self, sample: Sample) -> None:
        if peek_frame_id(sample.payload) is None:
            self.received.append(("rejected", -1))  # a real worker counts a rejection
            return
        frame = seq_of(sample)
        self.received.append(frame)
        self.ledger.claim(frame)

    def stop(self) -> None:
        """As ``adhesion ingest`` stops: no more frames, store the queue, then leave the group."""
        self.subscription.close()
        self.transport.close()


class Ledger:
    """The shared frame ledger: first claim wins."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.claims: Counter[tuple[str, int]] = Counter()

    def claim(self, frame: tuple[str, int]) -> None:
        with self.lock:
            self.claims[frame] += 1

    def stored(self, fleet: str, vehicle_id: str, ids: Sequence[tuple[str, int]]) -> set[tuple[str, int]]:
        with self.lock:
            return {(boot, seq) for boot, seq in ids if self.claims[(vehicle_id, seq)]}


def publish_round(publisher: MemoryTransport, seq: int, vehicles: Sequence[str] = VEHICLES) -> None:
    for vehicle in vehicles:
        publisher.publish(frame_key("chiltern", vehicle), payload(vehicle, seq))


def test_rendezvous_moves_only_the_vehicles_of_the_worker_that_joins_or_leaves() -> None:
    units = [f"chiltern/{i}" for i in range(3000)]
    three = {u: rendezvous_owner(u, ["a", "b", "c"]) for u in units}
    assert all(900 <= n <= 1100 for n in Counter(three.values()).values()), Counter(three.values())
    four = {u: rendezvous_owner(u, ["a", "b", "c", "d"]) for u in units}
    moved = [u for u in units if three[u] != four[u]]
    assert all(four[u] == "d" for u in moved)  # nothing moves between the workers that stayed
    assert 600 <= len(moved) <= 900  # about a quarter
    two = {u: rendezvous_owner(u, ["a", "c"]) for u in units}
    assert all(two[u] == three[u] for u in units if three[u] != "b")  # only b's vehicles move
    assert rendezvous_owner("x", []) is None
    assert rendezvous_owner("chiltern/1", ["b", "a"]) == rendezvous_owner("chiltern/1", ["a", "b"])


def test_keys_ids_and_payload_peek() -> None:
    assert unit_of("adhesion/v1/chiltern/168001/imu") == unit_of("adhesion/v1/chiltern/168001/alive") == "chiltern/168001"
    assert unit_of("adhesion/v1/a/b/c/imu") == "adhesion/v1/a/b/c/imu"
    assert worker_key("g", "w-1") == "adhesion/v1/_workers/g/w-1"
    with pytest.raises(ValueError, match="worker id"):
        worker_key("g", "a/b")
    assert peek_frame_id(payload("V1", 7)) == ("boot-1", 7)
    assert peek_frame_id(b"\xc1 not msgpack") is None
    assert peek_frame_id(msgpack.packb({"boot_id": "b", "seq": True})) is None


def test_ring_is_bounded_by_age_and_bytes() -> None:
    ring = _Ring()
    evicted = sum(ring.add(float(t), Sample("k", b"x" * 100), max_age_s=5.0, max_bytes=10_000) for t in range(10))
    assert evicted == 4 and len(ring.items) == 6  # t = 4 … 9 are within 5 s of t = 9
    evicted = ring.add(9.0, Sample("k", b"y" * 9_800), max_age_s=5.0, max_bytes=10_000)
    assert ring.size == 10_000 and evicted == 4 and ring.take()[-1].payload.startswith(b"y")
    assert ring.size == 0 and not ring.items


def test_each_frame_reaches_exactly_one_worker() -> None:
    network, ledger = MemoryNetwork(), Ledger()
    a, b = Worker(network, ledger, "a"), Worker(network, ledger, "b")
    publisher = MemoryTransport(network)
    try:
        assert wait_for(lambda: a.transport.members() == b.transport.members() == {"a", "b"})
        publish_round(publisher, 0)
        assert wait_for(lambda: len(ledger.claims) == len(VEHICLES), 3.0)  # pending hand-overs done
        for seq in range(1, 20):
            publish_round(publisher, seq)
        assert wait_for(lambda: len(ledger.claims) == 20 * len(VEHICLES), 3.0)
        assert set(ledger.claims.values()) == {1}
        owners = {v for v, _ in a.received}, {v for v, _ in b.received}
        assert owners[0] and owners[1] and not owners[0] & owners[1]
        assert owners[0] == {v for v in VEHICLES if rendezvous_owner(f"chiltern/{v}", ["a", "b"]) == "a"}
    finally:
        a.stop(), b.stop(), publisher.close()


def test_a_leaving_worker_s_vehicles_are_replayed_by_the_others_without_duplicates() -> None:
    network, ledger = MemoryNetwork(), Ledger()
    a, b = Worker(network, ledger, "a"), Worker(network, ledger, "b")
    publisher = MemoryTransport(network)
    try:
        assert wait_for(lambda: a.transport.members() == {"a", "b"})
        for seq in range(10):
            publish_round(publisher, seq)
        assert wait_for(lambda: len(ledger.claims) == 10 * len(VEHICLES), 3.0)
        b.subscription.close()  # b stops taking frames and drains its queue …
        for seq in range(10, 15):
            publish_round(publisher, seq)  # … these reach only a's ring for b's vehicles
        b.transport.close()  # … then leaves
        for seq in range(15, 20):
            publish_round(publisher, seq)
        assert wait_for(lambda: len(ledger.claims) == 20 * len(VEHICLES), 3.0), sorted(set(ledger.claims) ^ {(v, s) for v in VEHICLES for s in range(20)})
        assert set(ledger.claims.values()) == {1}
        counters = a.transport.counters
        b_vehicles = {v for v in VEHICLES if rendezvous_owner(f"chiltern/{v}", ["a", "b"]) == "b"}
        # Replayed: 10 … 14 (b never took them) and whatever arrived during the hand-over delay.
        assert counters.gained == len(b_vehicles) and counters.replayed >= 5 * len(b_vehicles)
        assert counters.already_stored == 10 * len(b_vehicles)  # b had stored them: not offered again
        # In order: the replay first, then live frames.
        for vehicle in b_vehicles:
            assert [s for v, s in a.received if v == vehicle] == list(range(10, 20))
    finally:
        a.stop(), publisher.close()


def test_a_joining_worker_takes_its_share_and_the_old_owner_stops() -> None:
    network, ledger = MemoryNetwork(), Ledger()
    a = Worker(network, ledger, "a", warmup_s_per_takeover=10.0)
    publisher = MemoryTransport(network)
    b = None
    try:
        for seq in range(10):
            publish_round(publisher, seq)
        assert wait_for(lambda: len(ledger.claims) == 10 * len(VEHICLES), 3.0)
        b = Worker(network, ledger, "b", warmup_s_per_takeover=10.0)
        assert wait_for(lambda: a.transport.members() == {"a", "b"})
        for seq in range(10, 20):
            publish_round(publisher, seq)
        assert wait_for(lambda: len(ledger.claims) == 20 * len(VEHICLES), 3.0)
        assert set(ledger.claims.values()) == {1}
        b_vehicles = {v for v, _ in b.received}
        assert b_vehicles == {v for v in VEHICLES if rendezvous_owner(f"chiltern/{v}", ["a", "b"]) == "b"}
        assert not any(v in b_vehicles and s >= 10 for v, s in a.received)
        assert a.transport.counters.released == len(b_vehicles) == b.transport.counters.gained
        # Warm-up: one per vehicle taken over (its estimator windows restart on b).
        assert b.transport.counters.warmup_seconds == 10.0 * len(b_vehicles)
        assert a.transport.counters.warmup_seconds == 0.0
        assert 'adhesion_shard_warmup_seconds_total 0' in a.transport.prometheus()
        assert f'adhesion_shard_handovers_total{{direction="gained"}} {len(b_vehicles)}' in b.transport.prometheus()
    finally:
        a.stop(), publisher.close()
        if b is not None:
            b.stop()


def test_vehicle_liveliness_reaches_its_owner_only_and_follows_it() -> None:
    network, ledger = MemoryNetwork(), Ledger()
    a, b = Worker(network, ledger, "a"), Worker(network, ledger, "b")
    publisher = MemoryTransport(network)
    try:
        tokens = [publisher.declare_token(alive_key("chiltern", v)) for v in VEHICLES]
        b_vehicles = {v for v in VEHICLES if rendezvous_owner(f"chiltern/{v}", ["a", "b"]) == "b"}
        online_a = {c.key for c in a.changes if c.alive}
        assert online_a == {alive_key("chiltern", v) for v in VEHICLES if v not in b_vehicles}
        assert {c.key for c in b.changes if c.alive} == {alive_key("chiltern", v) for v in b_vehicles}
        assert a.transport.alive("adhesion/v1/**/alive") == sorted(online_a)
        b.stop()  # a takes b's vehicles: it is told they are online
        assert wait_for(lambda: {c.key for c in a.changes if c.alive} == {alive_key("chiltern", v) for v in VEHICLES})
        tokens[0].close()
        assert LivelinessChange(alive_key("chiltern", VEHICLES[0]), False) in a.changes
    finally:
        a.stop(), publisher.close()


def test_a_vehicle_that_moves_away_is_reported_offline_to_its_old_owner() -> None:
    """The ingest service then stores its open pass and drops its estimator state."""
    network, ledger = MemoryNetwork(), Ledger()
    a = Worker(network, ledger, "a")
    publisher = MemoryTransport(network)
    b = None
    try:
        publish_round(publisher, 0)  # no tokens: vehicles known from their frames only
        assert wait_for(lambda: len(ledger.claims) == len(VEHICLES), 3.0)
        b = Worker(network, ledger, "b")
        b_vehicles = {v for v in VEHICLES if rendezvous_owner(f"chiltern/{v}", ["a", "b"]) == "b"}
        offline = {c.key for c in a.changes if not c.alive}
        assert offline == {alive_key("chiltern", v) for v in b_vehicles}
    finally:
        a.stop(), publisher.close()
        if b is not None:
            b.stop()


def test_unidentified_buffered_frames_are_not_replayed() -> None:
    """An undecodable frame was rejected (and counted) by the old owner already."""
    network, ledger = MemoryNetwork(), Ledger()
    a, b = Worker(network, ledger, "a"), Worker(network, ledger, "b")
    publisher = MemoryTransport(network)
    try:
        vehicle = next(v for v in VEHICLES if rendezvous_owner(f"chiltern/{v}", ["a", "b"]) == "b")
        publish_round(publisher, 0, [vehicle])
        assert wait_for(lambda: len(ledger.claims) == 1, 3.0)
        publisher.publish(frame_key("chiltern", vehicle), b"\xc1 not msgpack")
        assert b.received[-1] == ("rejected", -1)
        b.stop()
        assert wait_for(lambda: a.transport.counters.gained == 1 and a.transport.owns("chiltern", vehicle))
        assert wait_for(lambda: a.transport.counters.unidentified == 1, 3.0)
        assert a.transport.counters.already_stored == 1 and a.received == []
    finally:
        a.stop(), publisher.close()


def test_a_membership_query_repairs_the_view_only_when_two_in_a_row_agree() -> None:
    """One odd answer (a query under load can miss tokens) must not move vehicles."""
    network, ledger = MemoryNetwork(), Ledger()
    a, b = Worker(network, ledger, "a"), Worker(network, ledger, "b")
    try:
        assert wait_for(lambda: a.transport.members() == {"a", "b"})
        with a.transport._lock:
            a.transport._members.discard("b")  # as if b's token event had been missed
        a.transport._reconcile()
        assert a.transport.members() == {"a"}  # noted, not yet repaired
        a.transport._reconcile()
        assert a.transport.members() == {"a", "b"}
    finally:
        a.stop(), b.stop()


def test_a_member_missing_from_queries_is_dropped_only_after_several_in_a_row() -> None:
    """A query under load that misses a live worker's token must not take its vehicles at once."""
    network, ledger = MemoryNetwork(), Ledger()
    a, b = Worker(network, ledger, "a"), Worker(network, ledger, "b")
    try:
        assert wait_for(lambda: a.transport.members() == {"a", "b"})
        real_alive = a.transport.upstream.alive
        a.transport.upstream.alive = lambda key_expr, *args, **kwargs: [k for k in real_alive(key_expr) if not k.endswith("/b")]
        for _ in range(REMOVAL_CONFIRMATIONS - 1):
            a.transport._reconcile()
            assert a.transport.members() == {"a", "b"}  # noted, not yet convincing
        a.transport.upstream.alive = real_alive
        a.transport._reconcile()  # b answers again: the count starts over
        a.transport.upstream.alive = lambda key_expr, *args, **kwargs: [k for k in real_alive(key_expr) if not k.endswith("/b")]
        for _ in range(REMOVAL_CONFIRMATIONS - 1):
            a.transport._reconcile()
        assert a.transport.members() == {"a", "b"}
        a.transport._reconcile()
        assert a.transport.members() == {"a"}  # missing in REMOVAL_CONFIRMATIONS queries in a row: repaired
    finally:
        a.stop(), b.stop()


def test_a_worker_that_left_unnoticed_is_dropped_while_its_frames_are_still_buffered() -> None:
    """Without its token's removal, a worker is dropped by queries alone: the first within
    reconcile_s, the confirmations at recheck_s, the takeover after handover_delay_s, all inside
    the buffer (so the takeover still holds every frame since the worker left)."""
    assert ShardedTransport(MemoryTransport(MemoryNetwork()), "g", "x").recheck_s() == pytest.approx(4.0 / 3.0)  # the defaults
    assert ShardedTransport(MemoryTransport(MemoryNetwork()), "g", "x", buffer_s=5.0).recheck_s() == 0.5  # the floor: no query storm
    network, ledger = MemoryNetwork(), Ledger()
    now = [0.0]
    a = Worker(network, ledger, "a", reconcile_s=3.0, buffer_s=7.0, handover_delay_s=1.0, clock=lambda: now[0])
    b = Worker(network, ledger, "b")
    real_alive = a.transport.upstream.alive
    try:
        assert wait_for(lambda: a.transport.members() == {"a", "b"})
        assert a.transport.recheck_s() == 1.0
        queried: list[float] = []
        real_reconcile = a.transport._reconcile
        a.transport._reconcile = lambda **kw: (queried.append(now[0]), real_reconcile(**kw))  # type: ignore[method-assign]
        a.transport.upstream.alive = lambda key_expr, *args, **kwargs: [k for k in real_alive(key_expr) if not k.endswith("/b")]
        while a.transport.members() != {"a"}:
            assert now[0] < 3.0 + (REMOVAL_CONFIRMATIONS - 1) * 1.0 + 1.5, queried  # well before 3 s x 4 queries
            now[0] += 0.25
            threading.Event().wait(0.12)  # the hand-over thread looks every 0.05 s
        assert len(queried) == REMOVAL_CONFIRMATIONS
        assert all(later - earlier < 3.0 for earlier, later in zip(queried, queried[1:]))  # rechecks, not reconcile_s
    finally:
        a.transport.upstream.alive = real_alive
        a.stop(), b.stop()
