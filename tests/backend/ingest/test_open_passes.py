"""A vehicle's open pass survives what undoes its state: its estimates are stored already, so the
pass must still be stored (and its estimates linked and rolled up), whatever fails after them."""

from __future__ import annotations

import sqlite3
from zoneinfo import ZoneInfo

import pytest
from sqlalchemy import event, exc, select

from backend.ingest import sink as sink_module
from backend.ingest.sink import IngestSink
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.estimators import production_specs
from backend.pipeline.vehicle_stream import VehicleStream
from backend.storage.models import Estimate, Pass

from .test_live_ingest import frame
from .test_load_path import T0_NS, _record, placed_sink  # noqa: F401 (placed_sink is a fixture)

VEHICLE = ("chiltern", "168001")


@pytest.fixture
def records_from_seq(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every vehicle stream (also those made anew) gives one placed estimate per frame from seq 1:
    chainage 50 m × seq, so seqs 1–3 are one pass over segment 0–200 m and 5–7 the next."""
    monkeypatch.setattr(VehicleStream, "push", lambda self, f: [_record(f.seq)] if f.seq >= 1 else [])


def frames(*seqs: int) -> list:
    return [frame(seq, t0_ns=T0_NS + seq * 1_000_000_000) for seq in seqs]


def stored(sessions) -> tuple[list[tuple[str, int]], list]:  # type: ignore[no-untyped-def]
    with sessions() as session:
        passes = [(p.segment_id, p.n_obs) for p in session.scalars(select(Pass).order_by(Pass.entered_at))]
        unlinked = session.scalars(select(Estimate.time).where(Estimate.pass_id.is_(None))).all()
    return passes, unlinked


def fail_next_commit(sessions) -> None:  # type: ignore[no-untyped-def]
    def database_went_away(session):  # type: ignore[no-untyped-def]
        if session.in_nested_transaction():
            return  # a savepoint: the batch's own commit is the one to fail
        event.remove(sessions, "before_commit", database_went_away)
        raise RuntimeError("database went away")

    event.listen(sessions, "before_commit", database_went_away)


def test_a_failed_batch_keeps_the_open_pass_and_the_retry_goes_on_with_it(placed_sink, records_from_seq) -> None:
    sink, sessions = placed_sink
    sink.process(frames(1, 2))  # pass over 0–200 m open, two estimates stored
    fail_next_commit(sessions)
    with pytest.raises(RuntimeError):
        sink.process(frames(3))
    assert VEHICLE not in sink._vehicles  # the estimators ran ahead of the database: dropped
    sink.process(frames(3))  # the batch again (as the service retries it): a new state takes the pass over
    sink.process(frames(5, 6))  # the vehicle has left the segment: the pass ends
    passes, _ = stored(sessions)
    assert passes[0] == ("TST:0000000-0000200", 3)  # 1, 2 from before the failure and 3 from the retry
    sink.flush()
    assert stored(sessions)[1] == []  # every stored estimate is in a pass


def test_a_parked_pass_is_stored_by_the_next_flush(placed_sink, records_from_seq) -> None:
    sink, sessions = placed_sink
    sink.process(frames(1, 2))
    fail_next_commit(sessions)
    with pytest.raises(RuntimeError):
        sink.process(frames(3))
    assert sink.flush() == 1  # the vehicle never came back (e.g. the batch failed for good)
    passes, unlinked = stored(sessions)
    assert passes == [("TST:0000000-0000200", 2)] and unlinked == []
    assert sink._parked == {}


def test_a_failed_flush_keeps_the_pass_for_the_next_one(placed_sink, records_from_seq, monkeypatch: pytest.MonkeyPatch) -> None:
    sink, sessions = placed_sink
    sink.process(frames(1, 2))
    original = sink_module.store_passes
    calls = []

    def locked(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(1)
        raise exc.OperationalError("INSERT INTO passes", {}, sqlite3.OperationalError("database is locked"))

    monkeypatch.setattr(sink_module, "FLUSH_RETRY_DELAYS_S", (0.01, 0.01))
    monkeypatch.setattr(sink_module, "store_passes", locked)
    with pytest.raises(exc.OperationalError):
        sink.forget(VEHICLE)  # the vehicle went offline while the database is locked
    assert len(calls) == 3  # tried, then retried twice
    assert VEHICLE not in sink._vehicles and VEHICLE in sink._parked
    monkeypatch.setattr(sink_module, "store_passes", original)
    assert sink.flush() == 1
    passes, unlinked = stored(sessions)
    assert passes == [("TST:0000000-0000200", 2)] and unlinked == []


def test_a_flush_stores_every_vehicle_in_one_call_in_key_order(placed_sink, records_from_seq, monkeypatch: pytest.MonkeyPatch) -> None:
    sink, _ = placed_sink
    for vehicle in ("168003", "168001", "168002"):
        sink.process([frame(seq, vehicle=vehicle, t0_ns=T0_NS + seq * 1_000_000_000) for seq in (1, 2)])
    pks = {key[1]: state.pk for key, state in sink._vehicles.items()}
    original = sink_module.store_passes
    calls = []

    def recording(session, ended, *args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append([pk for pk, _ in ended])
        return original(session, ended, *args, **kwargs)

    monkeypatch.setattr(sink_module, "store_passes", recording)
    assert sink.flush() == 3
    assert calls == [[pks["168001"], pks["168002"], pks["168003"]]]


def test_a_vehicle_whose_state_cannot_be_made_costs_only_its_own_frames(placed_sink, monkeypatch: pytest.MonkeyPatch) -> None:
    sink, sessions = placed_sink
    original = sink._new_state

    def no_state_for_bad(f, *args, **kwargs):  # type: ignore[no-untyped-def]
        if f.vehicle_id == "BAD":
            raise KeyError("no calibration for this vehicle")
        return original(f, *args, **kwargs)

    monkeypatch.setattr(sink, "_new_state", no_state_for_bad)
    result = sink.process([frame(0, vehicle="BAD"), frame(0, vehicle="GOOD"), frame(1, vehicle="GOOD")])
    assert result.accepted == 2 and result.failed == {("chiltern", "BAD"): 1}
    assert ("chiltern", "GOOD") in sink._vehicles and ("chiltern", "BAD") not in sink._vehicles


def test_the_open_pass_goes_on_when_another_worker_stored_a_frame_meanwhile(placed_sink, records_from_seq,
                                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """A hand-over race: the claim differs from the estimate, the estimators start again, and the
    pass they had (estimates 1 and 2, stored) is still this worker's to end and store."""
    ours, sessions = placed_sink
    theirs = IngestSink(sessions, matcher=None, segments=ours._segments, calibrations=Calibrations(), specs=production_specs(),
                        zone=ZoneInfo("Europe/London"), low_threshold=0.09)
    ours.process(frames(1, 2))
    original_claim = ours._claim

    def the_other_worker_stores_frame_3_first(session, plans, result, now):  # type: ignore[no-untyped-def]
        assert theirs.process(frames(3)).accepted == 1
        return original_claim(session, plans, result, now)

    monkeypatch.setattr(ours, "_claim", the_other_worker_stores_frame_3_first)
    assert ours.process(frames(3)).duplicate == 1
    monkeypatch.setattr(ours, "_claim", original_claim)
    ours.process(frames(5, 6))  # ours leaves the segment: its pass ends
    theirs.flush()
    passes, _ = stored(sessions)
    assert sorted(passes) == [("TST:0000000-0000200", 1), ("TST:0000000-0000200", 2)]  # theirs (3), ours (1, 2)


def test_a_pass_the_database_refuses_costs_only_its_vehicle(placed_sink, records_from_seq, monkeypatch: pytest.MonkeyPatch) -> None:
    sink, sessions = placed_sink
    for vehicle in ("168001", "168002"):
        sink.process([frame(seq, vehicle=vehicle, t0_ns=T0_NS + seq * 1_000_000_000) for seq in (1, 2)])
    bad_pk = sink._vehicles[("chiltern", "168001")].pk
    original = sink_module.store_passes

    def refuses_one_vehicle(session, ended, *args, **kwargs):  # type: ignore[no-untyped-def]
        if any(pk == bad_pk for pk, _ in ended):
            raise exc.IntegrityError("INSERT INTO passes", {}, sqlite3.IntegrityError("CHECK constraint failed"))
        return original(session, ended, *args, **kwargs)

    monkeypatch.setattr(sink_module, "store_passes", refuses_one_vehicle)
    assert sink.flush() == 1  # the other vehicle's pass is stored
    assert sink.flush() == 0  # and the refused one is not tried for ever
    with sessions() as session:
        assert session.scalars(select(Pass.vehicle_pk)).all() == [sink._vehicles[("chiltern", "168002")].pk]
