"""Vehicles' estimator streams in child processes: one ingest worker on several cores.

``ADHESION_ESTIMATOR_PROCESSES=N`` (N ≥ 1) makes an ingest worker (``serve``'s own, or
``adhesion ingest``) start N child processes and run its vehicles' estimators there, each
vehicle always in the same child (by a hash of its key). Everything else stays in the worker's
thread: Zenoh, decoding, the frame ledger, storage, passes and rollups, so there is still one
writer per worker and the sink's rules hold unchanged (it decides which frames each vehicle's
estimators see; a batch it undoes drops those vehicles' streams).

Per batch the worker sends each child the frames of its vehicles in one message (a thread per
child sends it, so the worker does not wait), and later reads the answers: the estimates
completed per frame, each vehicle's sensor-health flags and its sequence counters. The live
worker hands out the next batch before it stores the one before (``IngestSink.begin`` /
``complete``), so the children estimate while the worker writes. Messages are pickled over a
pipe.

A child that dies or does not answer within :data:`ANSWER_TIMEOUT_S` is replaced (the worker
waits the few seconds a new child takes to start). The vehicles whose answers it owed fail for
that batch: their frames are not claimed and are counted failed, as when an estimator raises.
Its other vehicles start again on the new child with empty windows (warm-up), their
sensor-health flags kept. Each child has its own fleet sensor-health reference, over the
vehicles it holds (as each sharded worker has).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import signal
import sys
import threading
import traceback
import zlib
from collections import deque
from collections.abc import Mapping, Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

from backend.codec import Frame
from backend.ingest.streams import PushOutcome, StreamHandle
from backend.network.matching import MapMatcher
from backend.pipeline.calibrations import Calibrations
from backend.pipeline.vehicle_stream import StreamCounters

log = logging.getLogger(__name__)

#: Longest wait for a child's answer to one batch [s] (a batch is a fraction of a second of work).
ANSWER_TIMEOUT_S = 120.0
#: Longest wait for a new child to start (imports, compiled kernels, estimator warm-up) [s].
START_TIMEOUT_S = 300.0

Key = tuple[str, str]


class ChildLost(RuntimeError):
    """The child process that held a vehicle's stream died or stopped answering."""


class RemoteError(RuntimeError):
    """What a vehicle's push raised in a child: its type, message and traceback, as text."""


@dataclass
class RemoteHealth:
    """The sink's view of a vehicle's sensor-health flags held in a child: the latest, and the stored."""

    current: dict[str, Any] | None = None
    stored: dict[str, Any] | None = None

    def pending(self) -> dict[str, Any] | None:
        return None if self.current is None or self.current == self.stored else self.current

    def persisted(self, health: dict[str, Any]) -> None:
        self.stored = health


@dataclass(eq=False)
class RemoteStream:
    """One vehicle's stream in a child: its counters and health flags as of the last push."""

    key: Key
    vehicle_class: str
    child: int
    generation: int  # the child's generation it was made in (a replaced child holds none of its streams)
    health: RemoteHealth = field(default_factory=RemoteHealth)
    counters: StreamCounters = field(default_factory=StreamCounters)


@dataclass(eq=False)
class Ticket:
    """One :meth:`StreamProcesses.submit`: the work, and the outcomes as they come back."""

    work: Sequence[tuple[StreamHandle, Sequence[Frame]]]
    outcomes: list[PushOutcome | None]
    waiting: dict[int, list[int]]  # child → positions in ``work`` still to be answered, in its order


class _Child:
    """One child process, the pipe to it, and a thread that sends it messages (the worker never waits
    for a child to take a message: it goes on storing the batch before while the child computes)."""

    def __init__(self, process: multiprocessing.process.BaseProcess, conn: Connection, generation: int) -> None:
        self.process, self.conn, self.generation = process, conn, generation
        self.ops: list[tuple] = []  # queued for its next message (in order: drops and makes before pushes)
        self.outstanding: deque[Ticket] = deque()  # sent, answers not read yet (the child answers in order)
        self.send_error: BaseException | None = None
        self._stopping = False
        self._outbox: queue.SimpleQueue[list[tuple] | None] = queue.SimpleQueue()
        self._sender = threading.Thread(target=self._send_loop, name=f"estimators-send-{process.name}", daemon=True)
        self._sender.start()

    def send(self, message: list[tuple]) -> None:
        self._outbox.put(message)

    def ask_to_stop(self) -> None:
        if not self._stopping:
            self._stopping = True
            self._outbox.put(None)

    def _send_loop(self) -> None:
        while (message := self._outbox.get()) is not None:
            try:
                self.conn.send(message)
            except (OSError, ValueError) as error:  # the child is gone: the reader finds out and replaces it
                self.send_error = error
                return
        with suppress(OSError, ValueError):
            self.conn.send(None)  # the child's signal to stop

    def stop(self, timeout_s: float) -> None:
        """Tell the child to stop (after what is queued), wait for it, kill it if it does not."""
        self.ask_to_stop()
        self._sender.join(timeout_s)
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(5.0)
        self.conn.close()


class StreamProcesses:
    """N child processes holding vehicles' streams (module notes); a :class:`~backend.ingest.streams.StreamHost`.

    Parameters
    ----------
    processes : int
        Children to start (≥ 1).
    matcher : MapMatcher or None
        The network the streams place estimates on (sent to each child).
    calibrations : Calibrations
    max_gap_s : float
        Longest gap a stream bridges (``VehicleStream.max_gap_s``).

    Notes
    -----
    :meth:`submit` hands a batch's work out and returns at once; :meth:`collect` waits for its
    outcomes. Batches may overlap (submit the next, then collect the one before): every child
    works through its messages in order and answers in order.
    """

    def __init__(self, processes: int, matcher: MapMatcher | None, calibrations: Calibrations, max_gap_s: float = 2.0) -> None:
        if processes < 1:
            raise ValueError("estimator processes must be at least 1")
        # spawn: a fork would copy Zenoh's and the API's threads' locks in whatever state they are
        self._context = multiprocessing.get_context("spawn")
        self._args = (matcher, calibrations, max_gap_s)
        self._lock = threading.RLock()  # the sink's thread works it; close() may come from another
        self._children: list[_Child] = []
        self._closed = False
        started: list[tuple[multiprocessing.process.BaseProcess, Connection]] = []
        try:
            for index in range(processes):  # all at once: each imports and warms up for seconds
                started.append(self._spawn(index))
            for index, (process, conn) in enumerate(started):
                self._await_ready(index, process, conn)
        except BaseException:
            for process, conn in started:
                if process.is_alive():
                    process.kill()
                conn.close()
            raise
        self._children = [_Child(process, conn, generation=0) for process, conn in started]

    @property
    def pids(self) -> list[int]:
        """The children's process ids (for CPU accounting)."""
        return [child.process.pid for child in self._children if child.process.pid is not None]

    def _spawn(self, index: int) -> tuple[multiprocessing.process.BaseProcess, Connection]:
        parent, child_end = self._context.Pipe(duplex=True)
        process = self._context.Process(target=child_main, args=(child_end, *self._args), daemon=True,
                                        name=f"adhesion-estimators-{index}")
        process.start()
        child_end.close()
        return process, parent

    @staticmethod
    def _await_ready(index: int, process: multiprocessing.process.BaseProcess, conn: Connection) -> None:
        try:
            if not conn.poll(START_TIMEOUT_S):
                raise TimeoutError(f"no word within {START_TIMEOUT_S:.0f} s")
            conn.recv()  # ("ready", pid)
        except (OSError, EOFError, TimeoutError) as error:
            raise RuntimeError(f"estimator process {index} did not start ({type(error).__name__}: {error})") from None
        log.info("estimator process %d started (pid %s)", index, process.pid, extra={"event": "estimator_process_started", "index": index})

    def new_stream(self, fleet: str, vehicle_id: str, vehicle_class: str, health_flags: Mapping[str, Any]) -> RemoteStream:
        key = (fleet, vehicle_id)
        index = self._child_of(key)
        child = self._children[index]
        stream = RemoteStream(key, vehicle_class, index, child.generation)
        stream.health.stored = dict(health_flags) if health_flags else None  # as VehicleHealthTracker.restore
        child.ops.append(("new", key, vehicle_class, dict(health_flags)))
        return stream

    def discard(self, stream: StreamHandle) -> None:
        assert isinstance(stream, RemoteStream)
        child = self._children[stream.child]
        if child.generation == stream.generation:
            child.ops.append(("drop", stream.key))

    def forget_vehicle(self, vehicle: tuple[str, str]) -> None:
        self._children[self._child_of(vehicle)].ops.append(("forget", vehicle))

    def _child_of(self, key: Key) -> int:
        return zlib.crc32(f"{key[0]}\x00{key[1]}".encode()) % len(self._children)

    def push_many(self, work: Sequence[tuple[StreamHandle, Sequence[Frame]]]) -> list[PushOutcome]:
        return self.collect(self.submit(work))

    @property
    def overlaps(self) -> bool:
        return True

    def submit(self, work: Sequence[tuple[StreamHandle, Sequence[Frame]]]) -> Ticket:
        """Send each child its vehicles' frames (and the makes and drops queued for it); returns at once."""
        with self._lock:
            if self._closed:
                raise RuntimeError("estimator processes are closed")
            ticket = Ticket(work, [None] * len(work), {})
            for position, (stream, frames) in enumerate(work):
                assert isinstance(stream, RemoteStream)
                child = self._children[stream.child]
                if child.generation != stream.generation:
                    # its child was replaced since (while other vehicles' frames were in it): the
                    # stream starts again there, windows empty, the sensor-health flags kept
                    flags = stream.health.current if stream.health.current is not None else stream.health.stored
                    child.ops.append(("new", stream.key, stream.vehicle_class, dict(flags or {})))
                    stream.generation, stream.counters = child.generation, StreamCounters()
                child.ops.append(("push", stream.key, list(frames)))
                ticket.waiting.setdefault(stream.child, []).append(position)
            for index, child in enumerate(self._children):
                if child.ops:  # a child with only makes or drops answers too (with no outcome)
                    ops, child.ops = child.ops, []
                    ticket.waiting.setdefault(index, [])
                    child.outstanding.append(ticket)
                    child.send(ops)
            return ticket

    def collect(self, ticket: Ticket) -> list[PushOutcome]:
        """Wait for ``ticket``'s outcomes (reading, in order, those of earlier tickets still unread)."""
        with self._lock:
            for index in list(ticket.waiting):
                child = self._children[index]
                while index in ticket.waiting and ticket in child.outstanding:
                    try:
                        if not child.conn.poll(ANSWER_TIMEOUT_S):
                            raise TimeoutError(f"no answer within {ANSWER_TIMEOUT_S:.0f} s")
                        answers = child.conn.recv()
                    except (OSError, EOFError, TimeoutError) as error:
                        why = f"failed ({type(error).__name__}: {error or child.send_error})"
                        self._lose(index, why)
                        child = self._children[index]
                        break
                    done = child.outstanding.popleft()
                    positions = done.waiting.pop(index)
                    for position, answer in zip(positions, answers, strict=True):
                        done.outcomes[position] = self._take(done.work[position][0], answer)
            return [outcome if outcome is not None else ChildLost("no answer") for outcome in ticket.outcomes]

    @staticmethod
    def _take(stream: StreamHandle, answer: tuple) -> PushOutcome:
        assert isinstance(stream, RemoteStream)
        records, health, counters, error = answer
        if health is not None:
            stream.health.current = health
        if counters is not None:
            stream.counters = counters
        return error if error is not None else records

    def _lose(self, index: int, why: str) -> None:
        """Replace child ``index``: every vehicle it was asked about and has not answered fails with :class:`ChildLost`."""
        old = self._children[index]
        log.error("estimator process %d (pid %s) %s; replacing it, its vehicles' estimators start again", index, old.process.pid, why,
                  extra={"event": "estimator_process_lost", "index": index})
        old.process.kill()
        old.stop(5.0)
        for ticket in old.outstanding:
            for position in ticket.waiting.pop(index, []):
                stream = ticket.work[position][0]
                assert isinstance(stream, RemoteStream)
                ticket.outcomes[position] = ChildLost(f"the estimator process holding {stream.key[0]}/{stream.key[1]} {why}")
        process, conn = self._spawn(index)
        try:
            self._await_ready(index, process, conn)
        except RuntimeError:
            process.kill()
            conn.close()
            raise
        self._children[index] = _Child(process, conn, old.generation + 1)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            for child in self._children:  # all at once, then wait for each
                child.ask_to_stop()
            for child in self._children:
                child.stop(10.0)
            self._children.clear()


def child_main(conn: Connection, matcher: MapMatcher | None, calibrations: Calibrations, max_gap_s: float) -> None:
    """A child's loop: make, drop and push streams as each message says; answer every push in order."""
    # Imported here: the parent needs none of this to hand work out.
    from backend.ingest.runtime import collect_garbage_less_often, single_threaded_blas, warm_up_estimators
    from backend.ingest.streams import LocalStreams, push_frames
    from backend.pipeline.estimators import production_specs
    from backend.pipeline.vehicle_stream import VehicleStream

    if threading.current_thread() is threading.main_thread():  # (a test runs the loop in a thread)
        # Ctrl-C in a terminal reaches the whole process group: the worker decides when its children stop.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    single_threaded_blas()
    collect_garbage_less_often()
    warm_up_estimators(calibrations)
    host = LocalStreams(calibrations, production_specs(), matcher, max_gap_s)
    streams: dict[Key, VehicleStream] = {}
    conn.send(("ready", os.getpid()))
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                break  # the worker is gone
            if message is None:
                break
            answers = []
            for op in message:
                if op[0] == "drop":
                    streams.pop(op[1], None)
                elif op[0] == "forget":
                    host.forget_vehicle(op[1])
                elif op[0] == "new":
                    _, key, vehicle_class, flags = op
                    streams[key] = host.new_stream(key[0], key[1], vehicle_class, flags)
                else:  # push
                    _, key, frames = op
                    stream = streams.get(key)
                    if stream is None:
                        answers.append(([], None, None, ChildLost(f"no estimator state for {key[0]}/{key[1]} in this process")))
                        continue
                    outcome = push_frames(stream, frames)
                    error = outcome if isinstance(outcome, BaseException) else None
                    health = stream.health.as_json() if stream.health is not None else None
                    answers.append(([] if error is not None else outcome, health, stream.counters, _remote(error)))
            try:
                conn.send(answers)
            except OSError:
                break  # the worker is gone
    finally:
        conn.close()
    if multiprocessing.parent_process() is not None and threading.current_thread() is threading.main_thread():
        # A child of the worker: nothing of its interpreter needs tearing down (2-3 s with the
        # estimators' libraries loaded), and the worker waits for it at shutdown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


def _remote(error: BaseException | None) -> RemoteError | None:
    """The error as text (type, message, traceback): any exception can cross the pipe so."""
    if error is None:
        return None
    return RemoteError("".join(traceback.format_exception(error)).rstrip())
