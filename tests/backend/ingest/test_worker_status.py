"""Serve's metrics and readiness over its ingest workers: merged by family, labelled by worker."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from backend.ingest.metrics import IngestMetrics
from backend.ingest.status_server import StatusServer
from backend.ingest.worker_status import WorkerStatus, merged_metrics

from ..ports import free_port

OWN = """# HELP adhesion_frames_total Frames by outcome.
# TYPE adhesion_frames_total counter
adhesion_frames_total{outcome="accepted"} 10
adhesion_frames_total{outcome="duplicate"} 1
# HELP adhesion_queue_depth Frames queued.
# TYPE adhesion_queue_depth gauge
adhesion_queue_depth 3
"""
CHILD = """# HELP adhesion_frames_total Frames by outcome.
# TYPE adhesion_frames_total counter
adhesion_frames_total{outcome="accepted"} 7
# HELP adhesion_latency_seconds Latency.
# TYPE adhesion_latency_seconds histogram
adhesion_latency_seconds_bucket{le="0.5"} 2
adhesion_latency_seconds_bucket{le="+Inf"} 3
adhesion_latency_seconds_sum 1.5
adhesion_latency_seconds_count 3
# TYPE adhesion_queue_depth gauge
adhesion_queue_depth 0
"""


def test_the_families_stay_grouped_and_every_sample_names_its_worker() -> None:
    lines = merged_metrics({"w-0": OWN, "w-1": CHILD}).splitlines()
    assert lines[:5] == [
        "# HELP adhesion_frames_total Frames by outcome.", "# TYPE adhesion_frames_total counter",
        'adhesion_frames_total{worker="w-0",outcome="accepted"} 10', 'adhesion_frames_total{worker="w-0",outcome="duplicate"} 1',
        'adhesion_frames_total{worker="w-1",outcome="accepted"} 7',
    ]
    assert 'adhesion_queue_depth{worker="w-0"} 3' in lines and 'adhesion_queue_depth{worker="w-1"} 0' in lines
    assert 'adhesion_latency_seconds_bucket{worker="w-1",le="+Inf"} 3' in lines
    assert 'adhesion_latency_seconds_sum{worker="w-1"} 1.5' in lines
    # each family's header once, its samples right after it (the text format's rule)
    types = [line.split()[2] for line in lines if line.startswith("# TYPE")]
    assert types == ["adhesion_frames_total", "adhesion_queue_depth", "adhesion_latency_seconds"]
    queue = lines.index("# TYPE adhesion_queue_depth gauge")
    assert lines[queue + 1:queue + 3] == ['adhesion_queue_depth{worker="w-0"} 3', 'adhesion_queue_depth{worker="w-1"} 0']


def test_real_ingest_metrics_parse_back_into_the_same_samples() -> None:
    metrics = IngestMetrics()
    metrics.batch(accepted=5, duplicate=0, conflict=0, rejected={"bad_crc": 2}, estimates=4, passes=1, failed=0,
                  stages_s={"decode": 0.01, "estimate": 0.02, "store": 0.03}, queue_waits_s=[0.1], latencies_s=[0.4])
    text = metrics.prometheus()
    samples = [line for line in text.splitlines() if line and not line.startswith("#")]
    merged = [line for line in merged_metrics({"a": text}).splitlines() if line and not line.startswith("#")]
    assert len(merged) == len(samples)
    assert all('worker="a"' in line for line in merged)
    assert [line.replace('worker="a",', "").replace('{worker="a"}', "") for line in merged] == samples


@pytest.fixture
def child() -> Iterator[tuple[str, list[list[str]]]]:
    reasons: list[list[str]] = [[]]
    server = StatusServer("127.0.0.1", free_port(), metrics=lambda: CHILD, problems=lambda: reasons[0])
    server.start()
    try:
        yield f"http://127.0.0.1:{server.port}", reasons
    finally:
        server.stop()


def test_serve_reads_its_children_and_reports_one_that_does_not_answer(child) -> None:
    url, reasons = child
    dead = f"http://127.0.0.1:{free_port()}"  # nobody listens there: a child being restarted
    status = WorkerStatus("g-0", lambda: OWN, lambda: {"g-1": url, "g-2": dead})
    try:
        body = status.metrics()
        assert 'adhesion_frames_total{worker="g-0",outcome="accepted"} 10' in body
        assert 'adhesion_frames_total{worker="g-1",outcome="accepted"} 7' in body
        assert 'adhesion_ingest_worker_up{worker="g-1"} 1' in body and 'adhesion_ingest_worker_up{worker="g-2"} 0' in body
        problems = status.problems()
        assert len(problems) == 1 and problems[0].startswith("ingest worker g-2: not answering")
        reasons[0] = ["no frames received yet"]
        assert status.problems()[0] == "ingest worker g-1: no frames received yet"
    finally:
        status.close()
