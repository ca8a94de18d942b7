"""Live ingest: Zenoh samples → a bounded queue → batches → the storage sink.

The Zenoh callback only enqueues. When the queue is full it blocks for a while, so that
back-pressure reaches the publishers through Zenoh's reliable, blocking congestion control; if
the queue is still full after that, the frame is dropped and counted
(``frames_dropped_overload``), so that the accounting of what was published stays exact and a
stuck worker cannot stall the router for everyone. One worker thread drains the queue in
batches — decode, ledger, estimators, storage in one transaction per batch — because per-frame
transactions would cost far more than estimation.

A batch that fails for a transient reason (the database stopped, locked or restarting, a deadlock
victim: ``backend.ingest.sink.transient_database_error``) is kept and retried with backoff until
the database is back; meanwhile the queue fills (and, once full, drops and counts), and the
service reports the outage (:meth:`IngestService.storage_problem`, shown by ``/readyz``). The
sink has dropped the state of the batch's vehicles, so the retried frames claim the ledger again
and their estimator windows start afresh. A batch that fails for a data reason is not retried:
its frames are counted as failed (``frames_failed``).

The queue holds about 100 s of a 500-vehicle fleet (50 000 frames of ≈ 12 KiB, ≈ 600 MiB at
worst): enough to ride out a slow commit or a checkpoint, while a fleet the worker cannot keep
up with shows as a growing ``adhesion_ingest_queue_depth`` long before anything is dropped.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from backend.codec import FRAMES_ALL_KEYEXPR, Frame, Rejection, decode_frame, parse_alive_key
from backend.core.clock import Clock, SystemClock
from backend.ingest.metrics import IngestMetrics
from backend.ingest.sink import BatchResult, IngestSink, PendingBatch, transient_database_error
from backend.transport.base import LivelinessChange, Sample, Transport
from estimator.vehicles import VEHICLE_CLASSES

log = logging.getLogger(__name__)

ALIVE_KEYEXPR = "adhesion/v1/**/alive"
RETRY_FIRST_S = 0.5  # first wait before a failed batch is tried again; doubles up to RETRY_MAX_S
RETRY_MAX_S = 5.0  # a restarted database is used within this long of accepting connections
IDLE_POLL_S = 0.25  # longest wait for a first frame before the worker looks at its stop flag again
STOP_RETRY_S = 10.0  # when stopping, how long a failing batch is still retried before it is counted as failed


@dataclass(slots=True)
class _InFlight:
    """A decoded batch on its way through the sink (begun, or to be processed whole)."""

    batch: list[_Queued]
    started: float
    decoded_at: float
    frames: list[Frame]
    rejections: list[Rejection]
    received: dict[tuple[str, str, str, int], float]
    pending: PendingBatch | None = None
    begin_error: BaseException | None = None


@dataclass(frozen=True, slots=True)
class _Queued:
    sample: Sample
    received_monotonic: float


class Liveliness:
    """Which vehicles are online (their liveliness token is alive)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._online: set[tuple[str, str]] = set()

    def change(self, key: str, alive: bool) -> tuple[str, str] | None:
        vehicle = parse_alive_key(key)
        if vehicle is None:
            return None
        with self._lock:
            (self._online.add if alive else self._online.discard)(vehicle)
        return vehicle

    def online(self) -> set[tuple[str, str]]:
        with self._lock:
            return set(self._online)


class IngestService:
    def __init__(
        self,
        transport: Transport,
        sink: IngestSink,
        *,
        key_expr: str = FRAMES_ALL_KEYEXPR,
        clock: Clock | None = None,
        batch_max: int = 500,
        batch_interval_s: float = 0.25,
        queue_max: int = 50_000,
        overload_block_s: float = 2.0,
        metrics: IngestMetrics | None = None,
        latency_log: Path | None = None,
    ) -> None:
        self.transport = transport
        self.sink = sink
        self.key_expr = key_expr
        self.clock = clock or SystemClock()
        self.batch_max = batch_max
        self.batch_interval_s = batch_interval_s
        self.overload_block_s = overload_block_s
        # Load tests: (fleet, vehicle, boot, seq, commit wall-clock ns) of each frame that
        # completes a stored estimate, joined with the publisher's log of when it was put.
        self._latency_log: TextIO | None = open(latency_log, "a", encoding="utf-8") if latency_log else None  # noqa: SIM115
        self.metrics = metrics or IngestMetrics()
        self.liveliness = Liveliness()
        self._queue: queue.Queue[_Queued] = queue.Queue(maxsize=queue_max)
        self._offline: queue.Queue[tuple[str, str]] = queue.Queue()
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._subscriptions: list = []
        self.on_batch: Callable[[int], None] | None = None  # e.g. notify live map clients
        # Storage outages: a batch kept for retry, and since when (monotonic) it has been failing.
        self.batch_retries = 0
        self.storage_outages = 0
        self._failing_since: float | None = None
        self._failing_error = ""
        self._stop_requested_at: float | None = None
        self.metrics.extra_sources.append(self._retry_metrics)

    def start(self) -> None:
        self._worker = threading.Thread(target=self._run, name="ingest-worker", daemon=True)
        self._worker.start()
        self._subscriptions.append(self.transport.watch_liveliness(ALIVE_KEYEXPR, self._on_liveliness))
        self._subscriptions.append(self.transport.subscribe(self.key_expr, self._on_sample))

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop taking frames, store what is queued and the open passes, then return."""
        for subscription in self._subscriptions:
            subscription.close()
        self._subscriptions.clear()
        self._stop_requested_at = time.monotonic()
        self._stop.set()
        if self._worker is not None:
            self._worker.join(timeout_s)
            if self._worker.is_alive():
                # Never touch the sink from here while the worker still uses it.
                log.error("ingest worker still draining after %.0f s (%d frames queued)", timeout_s, self._queue.qsize())
                return
        self.sink.close()
        if self._latency_log is not None:
            self._latency_log.close()
            self._latency_log = None

    def storage_problem(self) -> str | None:
        """Why batches are not being stored right now (None: the last batch was stored)."""
        since = self._failing_since
        if since is None:
            return None
        return f"storage failing for {time.monotonic() - since:.0f} s, batch kept and retried ({self._failing_error})"

    def _retry_metrics(self) -> str:
        since = self._failing_since
        return "\n".join([
            "# HELP adhesion_batch_retries_total Batches tried again after a transient storage failure.",
            "# TYPE adhesion_batch_retries_total counter",
            f"adhesion_batch_retries_total {self.batch_retries}",
            "# HELP adhesion_storage_outages_total Times storage started failing (a batch had to be kept for retry).",
            "# TYPE adhesion_storage_outages_total counter",
            f"adhesion_storage_outages_total {self.storage_outages}",
            "# HELP adhesion_storage_failing_seconds How long storage has been failing (0: the last batch was stored).",
            "# TYPE adhesion_storage_failing_seconds gauge",
            f"adhesion_storage_failing_seconds {0.0 if since is None else time.monotonic() - since:.3f}",
        ]) + "\n"

    def _on_sample(self, sample: Sample) -> None:
        now = self.clock.monotonic()
        self.metrics.received(now)
        try:
            self._queue.put(_Queued(sample, now), timeout=self.overload_block_s)  # back-pressure first
        except queue.Full:
            self.metrics.dropped_overload()
            if self.metrics.frames_dropped_overload % 1000 == 1:  # one line per thousand, not a flood
                log.warning("ingest queue full for %.1f s: frame on %s dropped (%d so far, counted)", self.overload_block_s,
                            sample.key, self.metrics.frames_dropped_overload)

    def _on_liveliness(self, change: LivelinessChange) -> None:
        vehicle = self.liveliness.change(change.key, change.alive)
        if vehicle is not None and not change.alive:
            self._offline.put(vehicle)

    def _take_batch(self, wait: bool = True) -> list[_Queued]:
        """The next batch: closed ``batch_interval_s`` after its oldest frame was received, or at
        ``batch_max`` frames (empty: nothing came for ``IDLE_POLL_S`` or the interval). Without
        ``wait``, only what is queued now (empty: nothing is).

        Counted from the oldest frame's arrival, not from when this batch was started: frames that
        queued up while the previous batch was processed are taken at once, so a busy worker does
        not add a full interval of waiting to every batch (that made the batch cycle the interval
        divided by one minus the worker's load: 1.25 s at 80 % of a core, for a 0.25 s interval).
        """
        try:
            first = self._queue.get(timeout=min(self.batch_interval_s, IDLE_POLL_S)) if wait else self._queue.get_nowait()
        except queue.Empty:
            return []
        if not wait:
            batch = [first]
            while len(batch) < self.batch_max:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            return batch
        batch = [first]
        deadline = first.received_monotonic + self.batch_interval_s
        while len(batch) < self.batch_max:
            remaining = deadline - self.clock.monotonic()
            try:
                batch.append(self._queue.get(timeout=remaining) if remaining > 0 else self._queue.get_nowait())
            except queue.Empty:
                break
        return batch

    def _run(self) -> None:
        try:
            self._drain()
        finally:
            try:
                self.sink.flush()  # the open passes, stored by the only thread that uses the sink
            except Exception:  # the database may be the reason we are stopping
                log.exception("could not store the open passes at shutdown")

    def _drain(self) -> None:
        # Where the estimators run in other processes, the next batch is handed to them before the
        # batch before is stored, so that they work while this thread writes (IngestSink.begin).
        overlapping = bool(getattr(getattr(self.sink, "streams", None), "overlaps", False))
        in_flight: _InFlight | None = None
        while not (self._stop.is_set() and self._queue.empty()):
            if in_flight is not None and in_flight.pending is None:
                # to be processed whole (abandoned, or its beginning failed): before any batch is begun after it
                self._finish(in_flight)
                in_flight = None
            batch = self._take_batch(wait=in_flight is None)  # a batch in flight is completed at once when nothing waits
            self.metrics.queue_depth = self._queue.qsize()
            if overlapping:
                begun = self._begin(batch) if batch else None
                if in_flight is not None:
                    self._finish(in_flight, following=begun)
                in_flight = begun
            elif batch:
                self._process(batch)
            self._forget_offline()
        if in_flight is not None:
            self._finish(in_flight)

    def _forget_offline(self) -> None:
        while not self._offline.empty():
            vehicle = self._offline.get()
            log.info("vehicle %s/%s offline: its open pass is stored and its state dropped", *vehicle,
                     extra={"event": "vehicle_offline", "fleet": vehicle[0], "vehicle_id": vehicle[1]})
            try:
                self.sink.forget(vehicle)  # its state is dropped; its open pass is stored
            except Exception:
                log.exception("could not store the open pass of %s/%s", *vehicle)

    def _process(self, batch: list[_Queued]) -> None:
        decoded = self._decode(batch)
        self._finish(decoded)

    def _begin(self, batch: list[_Queued]) -> _InFlight:
        """Decode a batch and hand it to the estimators (the sink's first half); stored by :meth:`_finish`."""
        flight = self._decode(batch)
        try:
            flight.pending = self.sink.begin(flight.frames, flight.rejections)
        except Exception as error:  # the database was not readable: _finish retries the whole batch
            flight.begin_error = error
        return flight

    def _finish(self, flight: _InFlight, following: _InFlight | None = None) -> None:
        """Store a batch (complete what was begun, retrying the whole batch on a transient failure).

        ``following``: the batch begun after it. If this one fails, or was not begun, that one is
        abandoned before this one is processed whole (its vehicles' states would see its frames
        before this batch's), and is processed whole after it.
        """
        decoded_at = time.monotonic()
        first = (lambda: self.sink.complete(flight.pending)) if flight.pending is not None else None

        def abandon_following() -> None:
            if following is not None and following.pending is not None:
                pending, following.pending = following.pending, None
                try:
                    self.sink.abandon(pending)
                except Exception:  # its frames are processed whole anyway
                    log.exception("could not abandon the batch begun after a failed one")

        if first is None:  # processed whole, so after the one begun after it: that one goes first
            abandon_following()
        result = self._store(flight.frames, flight.rejections, len(flight.batch), first=first, first_error=flight.begin_error,
                             on_failure=abandon_following)
        if result is None:
            return
        stored_at = time.monotonic()
        committed_ns = time.time_ns()
        sink_s = stored_at - decoded_at
        started, received = flight.started, flight.received
        batch = flight.batch
        self.metrics.batch(
            accepted=result.accepted, duplicate=result.duplicate, conflict=result.conflict, rejected=result.rejected,
            estimates=result.estimates, passes=result.passes, failed=sum(result.failed.values()),
            stages_s={"decode": flight.decoded_at - started, "estimate": result.estimate_s, "store": max(0.0, sink_s - result.estimate_s)},
            queue_waits_s=[started - item.received_monotonic for item in batch],
            latencies_s=[stored_at - received[key] for key in result.completing if key in received],
        )
        if self._latency_log is not None and result.completing:
            self._latency_log.write("".join(f"{f}\t{v}\t{b}\t{q}\t{committed_ns}\n" for f, v, b, q in result.completing))
            self._latency_log.flush()
        if self.on_batch is not None:
            self.on_batch(result.estimates)

    def _decode(self, batch: list[_Queued]) -> _InFlight:
        started = time.monotonic()
        now_ns = self.clock.now_ns()
        frames: list[Frame] = []
        rejections: list[Rejection] = []
        received: dict[tuple[str, str, str, int], float] = {}
        for item in batch:
            decoded = decode_frame(item.sample.payload, key=item.sample.key, vehicle_classes=VEHICLE_CLASSES, now_ns=now_ns)
            if isinstance(decoded, Rejection):
                log.warning("frame rejected: %s: %s (fleet=%s vehicle=%s seq=%s)", decoded.reason.value, decoded.detail,
                            decoded.fleet, decoded.vehicle_id, decoded.seq,
                            extra={"event": "frame_rejected", "reason": decoded.reason.value, "fleet": decoded.fleet,
                                   "vehicle_id": decoded.vehicle_id, "boot_id": decoded.boot_id, "seq": decoded.seq})
                rejections.append(decoded)
            else:
                frames.append(decoded)
                received.setdefault((decoded.fleet, decoded.vehicle_id, decoded.boot_id, decoded.seq), item.received_monotonic)
        return _InFlight(batch, started, time.monotonic(), frames, rejections, received)

    def _store(self, frames: list[Frame], rejections: list[Rejection], size: int, *,
               first: Callable[[], BatchResult] | None = None, first_error: BaseException | None = None,
               on_failure: Callable[[], None] | None = None) -> BatchResult | None:
        """The sink's result for the batch, retried while the failure is transient (None: counted as failed).

        ``first``: the first try (the completion of a batch begun earlier), or ``first_error``, how
        its beginning failed; the retries process the batch whole. ``on_failure`` is called once,
        after the first failure.
        """
        delay = RETRY_FIRST_S
        while True:
            try:
                if first_error is not None:
                    failed, first_error, first = first_error, None, None
                    raise failed
                attempt, first = first or (lambda: self.sink.process(frames, rejections)), None
                result = attempt()
            except Exception as error:
                if on_failure is not None:
                    on_failure, failure_hook = None, on_failure
                    failure_hook()
                transient = transient_database_error(error)
                if not transient or self._give_up_retrying():
                    if not transient:
                        self._failing_since = None  # the database answered: this batch's data is the problem
                    log.exception("batch of %d frames failed; it was not stored", size,
                                  extra={"event": "batch_failed", "frames": size})
                    self.metrics.failed_batch(size)
                    return None
                self._note_failure(error, size, delay)
                time.sleep(delay)  # not the stop event: a stop must not end the retries at once
                delay = min(2.0 * delay, RETRY_MAX_S)
                self.batch_retries += 1
                continue
            if self._failing_since is not None:
                log.warning("storage back after %.1f s; the kept batch of %d frames is stored",
                            time.monotonic() - self._failing_since, size, extra={"event": "storage_recovered"})
                self._failing_since = None
            return result

    def _note_failure(self, error: BaseException, size: int, delay: float) -> None:
        self._failing_error = f"{type(error).__name__}: {str(error).strip().splitlines()[0][:120] if str(error).strip() else ''}"
        if self._failing_since is None:
            self._failing_since = time.monotonic()
            self.storage_outages += 1
            log.warning("storage failing (%s): batch of %d frames kept, retried with backoff", self._failing_error, size,
                        extra={"event": "storage_failing", "frames": size})
        else:
            log.info("storage still failing after %.0f s (%s); next try in %.1f s", time.monotonic() - self._failing_since,
                     self._failing_error, delay)

    def _give_up_retrying(self) -> bool:
        """Only a stopping service gives up, and only after STOP_RETRY_S (the process is going away)."""
        stop_at = self._stop_requested_at
        return stop_at is not None and time.monotonic() - stop_at > STOP_RETRY_S
