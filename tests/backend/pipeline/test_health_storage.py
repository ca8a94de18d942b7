"""Sensor-health flags through the ingest sink: stored with the batch, kept over a restart."""

from __future__ import annotations

from .conftest import noise_frame, stored_vehicle


def test_flags_are_stored_with_the_batch_and_survive_a_restart(sinks) -> None:  # type: ignore[no-untyped-def]
    new_sink, sessions = sinks
    sink = new_sink()
    sink.process([noise_frame(s) for s in range(10)])
    assert stored_vehicle(sessions).health == {"status": "ok", "channels": {}}
    sink.process([noise_frame(s, dead="w1.ay") for s in range(10, 14)])
    health = stored_vehicle(sessions).health
    assert health["status"] == "degraded" and list(health["channels"]) == ["w1.ay"]
    entry = health["channels"]["w1.ay"]
    assert entry["fault"] == "dead" and entry["since"] == "2025-12-06T05:46:52Z"  # seq 12: the third dead second
    # A restarted worker starts from the stored flags: it abstains at once, before new evidence.
    restarted = new_sink()
    restarted.process([noise_frame(14, dead="w1.ay")])
    state = restarted._vehicles[("chiltern", "168001")]  # noqa: SLF001 - the estimators' view
    assert state.stream.health is not None and state.stream.health.monitor.unhealthy == {"w1.ay"}
    assert stored_vehicle(sessions).health["channels"]["w1.ay"]["since"] == entry["since"]
    # Clean again for 30 s: healthy, and stored as such.
    restarted.process([noise_frame(s) for s in range(15, 45)])
    assert stored_vehicle(sessions).health == {"status": "ok", "channels": {}}


def test_a_failed_batch_leaves_no_flags_ahead_of_the_database(sinks) -> None:  # type: ignore[no-untyped-def]
    new_sink, sessions = sinks
    sink = new_sink()
    sink.process([noise_frame(s, dead="b1.wz") for s in range(5)])
    assert list(stored_vehicle(sessions).health["channels"]) == ["b1.wz"]
    # Duplicates only: nothing accepted, the flags stay as stored (no rewrite, no loss).
    sink.process([noise_frame(s, dead="b1.wz") for s in range(5)])
    assert list(stored_vehicle(sessions).health["channels"]) == ["b1.wz"]
