"""``adhesion serve --ingest-workers N``: N-1 ``adhesion ingest`` children beside serve's own worker.

One ingest worker is one Python thread (the estimators and the storage code hold the GIL), so
it uses one core at most. To use the machine's other cores, ``serve`` joins a shard group
(``serve-<port>``) with its in-process worker and starts N-1 child workers in the same group,
connected to serve's embedded router; the group shares the vehicles out (docs/scale_out.md).
A child that fails (a non-zero exit, or killed by anything but SIGTERM/SIGINT) is started again
after a delay that doubles while it keeps failing (its vehicles go to the others meanwhile, as in
any hand-over); a child that exits cleanly was told to stop and is left alone. Stopping serve
stops the children first, each storing what it has queued. The children run in their own session,
so a Ctrl-C at serve's terminal reaches serve alone, which then stops them in order. Each child
serves its status on a loopback port of its own, which serve's ``/metrics``
and ``/readyz`` read (:mod:`backend.ingest.worker_status`).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from backend.transport.zenoh_config import SessionSpec

log = logging.getLogger(__name__)

RESTART_DELAY_S = 2.0  # first delay before a failed child is started again; doubles up to RESTART_DELAY_MAX_S
RESTART_DELAY_MAX_S = 60.0
HEALTHY_RUN_S = 300.0  # a child that ran this long before failing starts again after the first delay
STOP_TIMEOUT_S = 60.0  # for all the children together
_DELIBERATE = (-signal.SIGTERM, -signal.SIGINT)  # someone stopped the child on purpose: not restarted


def restarts(returncode: int) -> bool:
    """Whether a child that exited with ``returncode`` is started again (only after a failure)."""
    return returncode != 0 and returncode not in _DELIBERATE


def worker_connect_endpoint(spec: SessionSpec) -> str:
    """The endpoint the children connect to: serve's first tcp/ listen endpoint, on loopback
    when it listens on every address."""
    endpoint = next(e for e in spec.listen if e.startswith("tcp/"))
    host_port = endpoint.removeprefix("tcp/")
    host, _, port = host_port.rpartition(":")
    if host in ("0.0.0.0", "[::]", "::"):
        host = "127.0.0.1"
    return f"tcp/{host}:{port}"


class IngestWorkers:
    """The child ingest processes of one ``serve``."""

    def __init__(self, count: int, group: str, spec: SessionSpec, args: argparse.Namespace) -> None:
        self.count = count
        self.group = group
        self._connect = worker_connect_endpoint(spec)
        self._config = spec.config_file
        self._latency_log: Path | None = args.latency_log
        self._log_level: str | None = getattr(args, "log_level", None)
        self._children: dict[int, subprocess.Popen[bytes]] = {}
        self._status_ports: dict[int, int] = {}  # chosen at each start (a port taken meanwhile costs one restart)
        self._started_at: dict[int, float] = {}  # monotonic
        self._delays: dict[int, float] = {}  # the next restart delay per child
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._watcher = threading.Thread(target=self._watch, name="ingest-workers", daemon=True)

    def command(self, index: int) -> list[str]:
        command = [sys.executable, "-m", "backend.cli"]
        if self._log_level:
            command += ["--log-level", self._log_level]
        command += ["ingest", "--shard-group", self.group, "--worker-id", f"{self.group}-{index}",
                    "--exit-with-parent", str(os.getpid())]
        command += ["--status-host", "127.0.0.1", "--status-port", str(self._status_ports[index])]
        if self._config:
            command += ["--config", self._config]
        if self._latency_log is not None:
            command += ["--latency-log", f"{self._latency_log}.{index}"]
        return command

    def environment(self) -> dict[str, str]:
        return {**os.environ, "ADHESION_ZENOH_CONNECT": self._connect}

    def start(self) -> IngestWorkers:
        for index in range(1, self.count + 1):
            self._spawn(index)
        self._watcher.start()
        return self

    def status_urls(self) -> dict[str, str]:
        """Each child's worker id and the base URL of its status endpoint."""
        with self._lock:
            return {f"{self.group}-{index}": f"http://127.0.0.1:{port}" for index, port in sorted(self._status_ports.items())}

    def pids(self) -> list[int]:
        with self._lock:
            return [child.pid for child in self._children.values()]

    def _spawn(self, index: int) -> None:
        with self._lock:  # under the lock: stop() either sees the child or makes this a no-op
            if self._stopping.is_set():
                return
            self._status_ports[index] = _free_loopback_port()
            child = subprocess.Popen(self.command(index), env=self.environment(), start_new_session=True)
            self._children[index] = child
            self._started_at[index] = time.monotonic()
        log.info("ingest worker %s-%d started (pid %d)", self.group, index, child.pid,
                 extra={"event": "ingest_worker_started", "worker": f"{self.group}-{index}", "pid": child.pid})

    def _watch(self) -> None:
        due: dict[int, float] = {}  # failed children and when (monotonic) to start them again
        while not self._stopping.wait(0.5):
            with self._lock:
                exited = [(index, child.returncode) for index, child in self._children.items()
                          if index not in due and child.poll() is not None]
            now = time.monotonic()
            for index, code in exited:
                worker = f"{self.group}-{index}"
                if not restarts(code):
                    log.warning("ingest worker %s exited with %s; not started again", worker, code,
                                extra={"event": "ingest_worker_exited", "worker": worker, "returncode": code})
                    due[index] = math.inf
                    continue
                delay = self._next_delay(index, now)
                log.error("ingest worker %s exited with %s; starting it again in %.0f s", worker, code, delay,
                          extra={"event": "ingest_worker_exited", "worker": worker, "returncode": code})
                due[index] = now + delay
            for index, at in list(due.items()):
                if at <= now:
                    del due[index]
                    self._spawn(index)

    def _next_delay(self, index: int, now: float) -> float:
        """RESTART_DELAY_S after a healthy run, else twice the last delay (at most RESTART_DELAY_MAX_S)."""
        if now - self._started_at.get(index, now) >= HEALTHY_RUN_S:
            self._delays.pop(index, None)
        delay = self._delays.get(index, RESTART_DELAY_S)
        self._delays[index] = min(2.0 * delay, RESTART_DELAY_MAX_S)
        return delay

    def stop(self) -> None:
        """SIGTERM every child (each stores what it has queued and leaves the group), then wait for
        them together, STOP_TIMEOUT_S in all; a child still running then is killed."""
        with self._lock:
            self._stopping.set()
            children = list(self._children.values())
        for child in children:
            if child.poll() is None:
                child.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for child in children:
            try:
                child.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.error("ingest worker pid %d did not stop within %.0f s; killed", child.pid, STOP_TIMEOUT_S)
                child.kill()
                child.wait(10)
        if self._watcher.is_alive():
            self._watcher.join(5)


def _free_loopback_port() -> int:
    """A port free on loopback now (the child binds it a moment later; should another process
    take it first, the child fails to start and is started again on a new port)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])
