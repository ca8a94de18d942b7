"""Counters and latency of the ingest path, rendered in the Prometheus text format.

Latency is followed per frame that completes a stored per-second estimate (interfaces.md §3):
from its arrival here to the commit of that estimate (the publication → arrival hop is Zenoh's
and is measured by the load test, which knows when each frame was put). Recent quantiles come
from a window of samples; the cumulative histogram covers every sample since start, so a load
test can tell exactly how many estimates were stored within 2 s.
"""

from __future__ import annotations

import bisect
import gc
import threading
from collections import Counter, deque
from collections.abc import Callable, Iterable

from backend.codec import RejectReason
from backend.storage.db import SQLITE_WRITE_LOCK_WAITS, WriteLockWaits

LATENCY_WINDOW = 5000  # recent samples kept for quantiles
LATENCY_BUCKETS_S = (0.05, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0)
STAGES = ("queue_wait", "decode", "estimate", "store")


def _quantile(values: list[float], q: float) -> float:
    return values[min(len(values) - 1, int(q * len(values)))]


class IngestMetrics:
    """Thread-safe: the Zenoh callback thread, the ingest worker and the API read/write them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.frames_received = 0
        self.frames_accepted = 0
        self.frames_duplicate = 0
        self.frames_conflict = 0
        self.frames_dropped_overload = 0  # the queue stayed full: counted, never silent
        self.frames_failed = 0  # in a batch or vehicle part whose transaction failed
        self.rejected: Counter[str] = Counter()
        self.estimates_stored = 0
        self.passes_stored = 0
        self.batches = 0
        self.batch_failures = 0
        self.queue_depth = 0
        self.last_frame_monotonic: float | None = None
        self._latency: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._latency_buckets = [0] * (len(LATENCY_BUCKETS_S) + 1)
        self._latency_sum = 0.0
        self._latency_count = 0
        self.latency_max_s = 0.0
        self._stage: dict[str, deque[float]] = {name: deque(maxlen=LATENCY_WINDOW) for name in STAGES}
        #: More metric families rendered after these (e.g. the shard layer's, docs/scale_out.md).
        self.extra_sources: list[Callable[[], str]] = []

    def received(self, now_monotonic: float) -> None:
        with self._lock:
            self.frames_received += 1
            self.last_frame_monotonic = now_monotonic

    def dropped_overload(self) -> None:
        with self._lock:
            self.frames_dropped_overload += 1

    def batch(self, *, accepted: int, duplicate: int, conflict: int, rejected: Counter[str], estimates: int, passes: int,
              failed: int = 0, stages_s: dict[str, float] | None = None, queue_waits_s: Iterable[float] = (),
              latencies_s: Iterable[float] = ()) -> None:
        """One batch's outcome: stage times are per batch, queue waits and latencies per frame."""
        latencies = list(latencies_s)
        with self._lock:
            self.batches += 1
            self.frames_accepted += accepted
            self.frames_duplicate += duplicate
            self.frames_conflict += conflict
            self.frames_failed += failed
            self.rejected.update(rejected)
            self.estimates_stored += estimates
            self.passes_stored += passes
            for stage, seconds in (stages_s or {}).items():
                self._stage[stage].append(seconds)
            self._stage["queue_wait"].extend(queue_waits_s)
            self._latency.extend(latencies)
            for value in latencies:
                self._latency_buckets[bisect.bisect_left(LATENCY_BUCKETS_S, value)] += 1
                self._latency_sum += value
                self.latency_max_s = max(self.latency_max_s, value)
            self._latency_count += len(latencies)

    def failed_batch(self, frames: int = 0) -> None:
        with self._lock:
            self.batch_failures += 1
            self.frames_failed += frames

    def latency_quantile(self, q: float) -> float | None:
        with self._lock:
            values = sorted(self._latency)
        return _quantile(values, q) if values else None

    def prometheus(self) -> str:
        with self._lock:
            lines = [
                "# HELP adhesion_frames_received_total Frames received from Zenoh.",
                "# TYPE adhesion_frames_received_total counter",
                f"adhesion_frames_received_total {self.frames_received}",
                "# HELP adhesion_frames_total Frames by outcome.",
                "# TYPE adhesion_frames_total counter",
                f'adhesion_frames_total{{outcome="accepted"}} {self.frames_accepted}',
                f'adhesion_frames_total{{outcome="duplicate"}} {self.frames_duplicate}',
                f'adhesion_frames_total{{outcome="conflict"}} {self.frames_conflict}',
                f'adhesion_frames_total{{outcome="dropped_overload"}} {self.frames_dropped_overload}',
                f'adhesion_frames_total{{outcome="failed"}} {self.frames_failed}',
                "# HELP adhesion_frames_rejected_total Frames rejected, by reason (wire-format.md).",
                "# TYPE adhesion_frames_rejected_total counter",
                # Every reason, even at 0: an alert on a rate needs the series to exist before the first rejection.
                *(f'adhesion_frames_rejected_total{{reason="{r}"}} {self.rejected[r]}'
                  for r in sorted({*(m.value for m in RejectReason), *self.rejected})),
                "# HELP adhesion_frames_dropped_overload_total Frames dropped because the ingest queue stayed full.",
                "# TYPE adhesion_frames_dropped_overload_total counter",
                f"adhesion_frames_dropped_overload_total {self.frames_dropped_overload}",
                "# HELP adhesion_estimates_stored_total Per-second estimates stored.",
                "# TYPE adhesion_estimates_stored_total counter",
                f"adhesion_estimates_stored_total {self.estimates_stored}",
                "# HELP adhesion_passes_stored_total Passes stored.",
                "# TYPE adhesion_passes_stored_total counter",
                f"adhesion_passes_stored_total {self.passes_stored}",
                "# HELP adhesion_batch_failures_total Batches whose transaction failed.",
                "# TYPE adhesion_batch_failures_total counter",
                f"adhesion_batch_failures_total {self.batch_failures}",
                "# HELP adhesion_ingest_queue_depth Frames waiting for the ingest worker.",
                "# TYPE adhesion_ingest_queue_depth gauge",
                f"adhesion_ingest_queue_depth {self.queue_depth}",
            ]
            stages = {k: sorted(v) for k, v in self._stage.items()}
            latency = sorted(self._latency)
            buckets, total, count, top = list(self._latency_buckets), self._latency_sum, self._latency_count, self.latency_max_s
        lines += ["# HELP adhesion_stage_seconds Time in each ingest stage (queue_wait per frame; the others per batch), recent quantiles.",
                  "# TYPE adhesion_stage_seconds summary"]
        for stage, values in stages.items():
            for q in (0.5, 0.99):
                if values:
                    lines.append(f'adhesion_stage_seconds{{stage="{stage}",quantile="{q}"}} {_quantile(values, q):.6f}')
        lines += ["# HELP adhesion_receive_to_store_seconds From a frame's arrival to the commit of the estimate it completes (recent).",
                  "# TYPE adhesion_receive_to_store_seconds summary"]
        for q in (0.5, 0.99):
            if latency:
                lines.append(f'adhesion_receive_to_store_seconds{{quantile="{q}"}} {_quantile(latency, q):.6f}')
        lines += ["# HELP adhesion_receive_to_store_hist_seconds The same, every sample since start.",
                  "# TYPE adhesion_receive_to_store_hist_seconds histogram"]
        cumulative = 0
        for bound, n in zip((*LATENCY_BUCKETS_S, float("inf")), buckets):
            cumulative += n
            label = "+Inf" if bound == float("inf") else f"{bound:g}"
            lines.append(f'adhesion_receive_to_store_hist_seconds_bucket{{le="{label}"}} {cumulative}')
        lines += [f"adhesion_receive_to_store_hist_seconds_sum {total:.6f}", f"adhesion_receive_to_store_hist_seconds_count {count}",
                  "# HELP adhesion_receive_to_store_max_seconds Largest sample since start.",
                  "# TYPE adhesion_receive_to_store_max_seconds gauge", f"adhesion_receive_to_store_max_seconds {top:.6f}"]
        lines += garbage_collector_lines()
        lines += sqlite_write_lock_lines()
        return "\n".join(lines) + "\n" + "".join(source() for source in self.extra_sources)


def garbage_collector_lines() -> list[str]:
    """The cyclic collector's thresholds and collections per generation (a full collection pauses
    every thread of the process; backend/ingest/runtime.py: collect_garbage_less_often)."""
    lines = ["# HELP adhesion_gc_threshold Allocations before the garbage collector runs on a generation (gc.get_threshold).",
             "# TYPE adhesion_gc_threshold gauge"]
    lines += [f'adhesion_gc_threshold{{generation="{g}"}} {t}' for g, t in enumerate(gc.get_threshold())]
    lines += ["# HELP adhesion_gc_collections_total Collections of each generation since the process started (gc.get_stats).",
              "# TYPE adhesion_gc_collections_total counter"]
    lines += [f'adhesion_gc_collections_total{{generation="{g}"}} {stats["collections"]}' for g, stats in enumerate(gc.get_stats())]
    return lines


def sqlite_write_lock_lines(waits: WriteLockWaits = SQLITE_WRITE_LOCK_WAITS) -> list[str]:
    """How often and how long this process's SQLite writers waited for another's write lock
    (workers sharing one SQLite file take turns at it; backend/storage/db.py: begin_write)."""
    return ["# HELP adhesion_sqlite_write_lock_waits_total SQLite write transactions that found another connection writing.",
            "# TYPE adhesion_sqlite_write_lock_waits_total counter",
            f"adhesion_sqlite_write_lock_waits_total {waits.waits}",
            "# HELP adhesion_sqlite_write_lock_wait_seconds_total Time those transactions waited for the write lock.",
            "# TYPE adhesion_sqlite_write_lock_wait_seconds_total counter",
            f"adhesion_sqlite_write_lock_wait_seconds_total {waits.seconds:.6f}"]
