"""frames_missing comes from the database (boots and ledger): right over restarts, workers, late frames."""

from __future__ import annotations

from backend.storage.vehicles_query import list_vehicles

from .conftest import noise_frame, stored_vehicle


def missing(sessions, vehicle_id: str = "168001") -> int:  # type: ignore[no-untyped-def]
    """The counter as stored by the sink, checked against the listing's read-time derivation."""
    column = stored_vehicle(sessions, vehicle_id).frames_missing
    with sessions() as session:
        listed = {row.vehicle.vehicle_id: row.frames_missing for row in list_vehicles(session, 100, 0)}
    assert listed[vehicle_id] == column
    return column


def test_a_gap_counts_and_late_frames_fill_it(sinks) -> None:  # type: ignore[no-untyped-def]
    new_sink, sessions = sinks
    sink = new_sink()
    sink.process([noise_frame(s) for s in (0, 1, 2, 6, 7)])
    assert missing(sessions) == 3
    sink.process([noise_frame(4)])  # late: fills one of the three
    assert missing(sessions) == 2
    sink.process([noise_frame(3), noise_frame(5), noise_frame(6)])  # the rest, and a resend of 6
    assert missing(sessions) == 0
    vehicle = stored_vehicle(sessions)
    assert (vehicle.frames_accepted, vehicle.frames_duplicate) == (8, 1)


def test_duplicates_never_count(sinks) -> None:  # type: ignore[no-untyped-def]
    new_sink, sessions = sinks
    sink = new_sink()
    sink.process([noise_frame(0), noise_frame(0), noise_frame(3)])
    sink.process([noise_frame(3), noise_frame(0)])
    assert missing(sessions) == 2  # 1 and 2; the copies of 0 and 3 neither fill nor widen the gap
    assert stored_vehicle(sessions).frames_duplicate == 3


def test_a_restarted_sink_counts_the_gap_across_the_restart(sinks) -> None:  # type: ignore[no-untyped-def]
    new_sink, sessions = sinks
    new_sink().process([noise_frame(s) for s in range(5)])
    assert missing(sessions) == 0
    # A new process: its memory starts empty, the database does not.
    restarted = new_sink()
    restarted.process([noise_frame(8), noise_frame(9)])
    assert missing(sessions) == 3
    restarted.process([noise_frame(s) for s in (5, 6, 7)])  # the outage's frames, resent
    assert missing(sessions) == 0


def test_two_workers_on_one_vehicle_agree(sinks) -> None:  # type: ignore[no-untyped-def]
    new_sink, sessions = sinks
    first, second = new_sink(), new_sink()
    first.process([noise_frame(s) for s in (0, 1, 5)])
    second.process([noise_frame(s) for s in (2, 9)])  # a hand-over: the other worker's frames
    assert missing(sessions) == 5  # 3, 4, 6, 7, 8
    first.process([noise_frame(s) for s in (3, 4, 9)])  # 9 again: a duplicate for this worker
    second.process([noise_frame(s) for s in (6, 7, 8)])
    assert missing(sessions) == 0
    assert stored_vehicle(sessions).frames_accepted == 10


def test_each_boot_is_its_own_sequence(sinks) -> None:  # type: ignore[no-untyped-def]
    new_sink, sessions = sinks
    sink = new_sink()
    sink.process([noise_frame(s, boot="boot-a") for s in (0, 1, 3)])
    # A boot first seen mid-way: frames before the first one received are not counted.
    sink.process([noise_frame(s, boot="boot-b") for s in (100, 101, 104)])
    assert missing(sessions) == 1 + 2
    sink.process([noise_frame(2, boot="boot-a")])
    assert missing(sessions) == 2
    # Another vehicle's gaps are its own.
    sink.process([noise_frame(s, vehicle="168002") for s in (0, 5)])
    assert missing(sessions, "168002") == 4 and missing(sessions) == 2
