"""What the fuzzer found in the ingest path, kept as plain reproducers.

A frame whose ``seq`` jumps to the top of its valid range (0 … 2**63 - 1, wire-format.md and
codec.py) is valid; the sink adds the jump to ``vehicles.frames_missing``. Two such jumps (two
boots of one unit, or one jump on top of ordinary gaps) overflow the signed 64-bit counter:
SQLite silently turns the column into a REAL (9.223372036854776e+18), PostgreSQL raises
"bigint out of range" and the vehicle's frames of that batch are rolled back and counted as
failed instead of accepted.
"""

from __future__ import annotations

import dataclasses

from backend.codec import encode_frame

from .ingest_rig import run_stream
from .valid_frames import START_NS, simulated_frames

NOW_NS = START_NS + 3600 * 1_000_000_000
INT64_MAX = 2**63 - 1


def test_seq_jumps_to_the_top_of_the_range_keep_counters_exact(database_url: str) -> None:
    frames = simulated_frames("J1", seconds=4.0, seed=21)
    stream = []
    for boot in ("boot-1", "boot-2"):  # each boot: seq 0, 1, then a jump to the largest valid seq
        for frame, seq in zip(frames[:3], (0, 1, INT64_MAX)):
            stream.append(("adhesion/v1/fuzz/J1/imu", encode_frame(dataclasses.replace(frame, boot_id=boot, seq=seq))))
    outcome = run_stream(database_url, stream, NOW_NS)
    metrics = outcome.metrics
    assert metrics.frames_accepted == len(stream), metrics.prometheus()
    assert getattr(metrics, "frames_failed", 0) == 0 and metrics.batch_failures == 0
    missing = outcome.vehicles["J1"]["missing"]
    assert isinstance(missing, int) and 0 <= missing <= INT64_MAX, missing
