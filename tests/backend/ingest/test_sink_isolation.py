"""One vehicle's failure never costs another vehicle its frames, and never leaves stale state."""

from __future__ import annotations


import pytest
from sqlalchemy import event, func, select

from backend.storage.models import FrameLedgerEntry, Vehicle

from .test_live_ingest import frame


@pytest.fixture
def sink(sqlite_sink):
    return sqlite_sink


def test_a_failing_vehicle_does_not_take_the_batch_with_it(sink, monkeypatch: pytest.MonkeyPatch) -> None:
    sink, sessions = sink
    good = [frame(seq, vehicle="GOOD") for seq in range(3)]
    bad = [frame(seq, vehicle="BAD") for seq in range(3)]
    sink.process(good[:1] + bad[:1])  # both vehicles known, with estimator state

    original = sink._vehicles[("chiltern", "BAD")].stream.push

    def explode(f):  # type: ignore[no-untyped-def]
        raise OverflowError("estimator could not digest this frame")

    monkeypatch.setattr(sink._vehicles[("chiltern", "BAD")].stream, "push", explode)
    result = sink.process(good[1:] + bad[1:])
    assert result.accepted == 2 and result.failed == {("chiltern", "BAD"): 2}
    assert ("chiltern", "BAD") not in sink._vehicles  # its state ran ahead of the database: dropped
    with sessions() as session:
        counts = {v.vehicle_id: v.frames_accepted for v in session.scalars(select(Vehicle))}
        ledger = session.scalars(select(FrameLedgerEntry)).all()
    assert counts == {"GOOD": 3, "BAD": 1}
    assert len(ledger) == 4  # BAD's failed frames are not in the ledger: a resend is accepted
    del original
    again = sink.process(bad[1:])
    assert again.accepted == 2


def test_a_failed_transaction_leaves_no_state_behind(sink) -> None:
    sink, sessions = sink

    def database_went_away(session):  # type: ignore[no-untyped-def]
        raise RuntimeError("database went away")  # at commit: after NEW's row and state were made

    event.listen(sessions, "before_commit", database_went_away)
    try:
        with pytest.raises(RuntimeError):
            sink.process([frame(0, vehicle="NEW")])
    finally:
        event.remove(sessions, "before_commit", database_went_away)
    assert ("chiltern", "NEW") not in sink._vehicles  # no cached key of a row that was rolled back
    assert sink.process([frame(0, vehicle="NEW")]).accepted == 1
    with sessions() as session:
        assert session.scalars(select(Vehicle).where(Vehicle.vehicle_id == "NEW")).one().frames_accepted == 1


def test_frames_another_worker_stores_between_the_estimate_and_the_claim_are_counted_once(sqlite_url: str,
                                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """The estimators run before the write transaction, on the frames the ledger did not hold
    then; a frame another worker stores in between is a duplicate here, and this vehicle's
    estimators start again on what this worker did claim."""
    from .conftest import sink_on

    ours_gen, theirs_gen = sink_on(sqlite_url), sink_on(sqlite_url)
    (ours, sessions), (theirs, _) = next(ours_gen), next(theirs_gen)
    try:
        frames = [frame(seq) for seq in range(4)]
        assert ours.process(frames[:2]).accepted == 2
        stream_before = ours._vehicles[("chiltern", "168001")].stream
        original_claim = ours._claim

        def the_other_worker_stores_frame_2_first(session, plans, result, now):  # type: ignore[no-untyped-def]
            assert theirs.process([frames[2]]).accepted == 1  # committed while ours has estimated, not yet claimed
            return original_claim(session, plans, result, now)

        monkeypatch.setattr(ours, "_claim", the_other_worker_stores_frame_2_first)
        result = ours.process(frames[2:])
        assert (result.accepted, result.duplicate) == (1, 1)  # frame 3 ours, frame 2 theirs
        assert ours._vehicles[("chiltern", "168001")].stream is not stream_before  # its estimators started again
        with sessions() as session:
            assert session.scalar(select(func.count()).select_from(FrameLedgerEntry)) == 4
            vehicle = session.scalars(select(Vehicle)).one()
            assert (vehicle.frames_accepted, vehicle.frames_duplicate) == (4, 1)
    finally:
        for generator in (ours_gen, theirs_gen):
            generator.close()
