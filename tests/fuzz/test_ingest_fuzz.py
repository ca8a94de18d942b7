"""The ingest path under a fuzzed stream: valid frames among damaged ones are all still estimated.

The same valid frames go through the service twice, once alone and once interleaved with
mutants; the clean vehicles' estimates and passes must come out identical, every damaged frame
must be counted under its reason (on the vehicle its key names), and the counters must add up.
"""

from __future__ import annotations

import pytest

from .ingest_rig import fuzzed_stream, outcome_counts, run_stream
from .valid_frames import START_NS, simulated_payloads

NOW_NS = START_NS + 3600 * 1_000_000_000
SUITE_MUTANTS = 1_200


@pytest.fixture(scope="module")
def clean_vehicles() -> dict[str, tuple[bytes, ...]]:
    """Three vehicles: f4 end A, i2 end B at low adhesion, and a third with its own seed."""
    return {
        "V1": simulated_payloads("V1", seconds=40.0, mu=0.3, seed=7),
        "V2": simulated_payloads("V2", seconds=40.0, mu=0.06, seed=8, dtype="i2", leading_end="B"),
        "V3": simulated_payloads("V3", seconds=40.0, mu=0.15, seed=9),
    }


def test_valid_frames_among_bad_ones_are_all_estimated(clean_vehicles: dict[str, tuple[bytes, ...]], sqlite_url: str,
                                                        tmp_path) -> None:  # type: ignore[no-untyped-def]
    valid = [(f"adhesion/v1/fuzz/{v}/imu", p) for v, payloads in clean_vehicles.items() for p in payloads]
    reference = run_stream(f"sqlite:///{tmp_path / 'reference.db'}", valid, NOW_NS)
    sacrificial = simulated_payloads("F1", seconds=12.0, seed=11) + simulated_payloads("F1", seconds=6.0, seed=12, dtype="i2")
    stream, expected = fuzzed_stream(3, list(clean_vehicles.values()), sacrificial, SUITE_MUTANTS, NOW_NS)
    fuzzed = run_stream(sqlite_url, stream, NOW_NS)

    n_valid = sum(len(p) for p in clean_vehicles.values())
    assert reference.metrics.frames_accepted == n_valid
    for vehicle, payloads in clean_vehicles.items():
        assert len(reference.estimates.get(vehicle, [])) >= len(payloads) // 2, vehicle  # the run is estimated at all
        assert reference.passes.get(vehicle), vehicle
        assert fuzzed.estimates[vehicle] == reference.estimates[vehicle], vehicle
        assert fuzzed.passes[vehicle] == reference.passes[vehicle], vehicle
        assert fuzzed.vehicles[vehicle]["accepted"] == len(payloads)
        assert fuzzed.vehicles[vehicle]["missing"] == 0

    metrics = fuzzed.metrics
    failed, dropped = outcome_counts(metrics)
    assert metrics.batch_failures == 0 and failed == 0 and dropped == 0
    assert metrics.frames_received == expected.received == len(stream)
    assert (metrics.frames_accepted, metrics.frames_duplicate, metrics.frames_conflict) == (
        expected.accepted, expected.duplicate, expected.conflict)
    assert {r: n for r, n in metrics.rejected.items() if n} == dict(expected.rejected)
    assert metrics.frames_received == (metrics.frames_accepted + metrics.frames_duplicate + metrics.frames_conflict
                                       + sum(metrics.rejected.values()) + failed + dropped)
    # Each rejection is charged to the vehicle its key names, per reason, in the database too.
    for vehicle, reasons in expected.rejected_by_vehicle.items():
        assert fuzzed.rejections.get(vehicle, {}) == dict(reasons), vehicle
        assert fuzzed.vehicles[vehicle]["rejected"] == sum(reasons.values()), vehicle
    assert sum(expected.rejected.values()) >= SUITE_MUTANTS // 2  # most cases really were bad
    assert expected.duplicate >= 1 and expected.conflict >= 1
