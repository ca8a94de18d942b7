"""``adhesion serve --ingest-workers N``: N-1 ``adhesion ingest`` children beside serve's own worker.

One ingest worker is one Python thread (the estimators and the storage code hold the GIL), so
it uses one core at most. To use the machine's other cores, ``serve`` joins a shard group
(``serve-<port>``) with its in-process worker and starts N-1 child workers in the same group,
connected to serve's embedded router; the group shares the vehicles out (docs/scale_out.md).
A child that exits is started again (its vehicles go to the others meanwhile, as in any
hand-over); stopping serve stops the children first, each storing what it has queued.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from backend.transport.zenoh_config import SessionSpec

log = logging.getLogger(__name__)

RESTART_DELAY_S = 2.0
STOP_TIMEOUT_S = 60.0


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
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._watcher = threading.Thread(target=self._watch, name="ingest-workers", daemon=True)

    def command(self, index: int) -> list[str]:
        command = [sys.executable, "-m", "backend.cli"]
        if self._log_level:
            command += ["--log-level", self._log_level]
        command += ["ingest", "--shard-group", self.group, "--worker-id", f"{self.group}-{index}", "--exit-with-parent"]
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

    def pids(self) -> list[int]:
        with self._lock:
            return [child.pid for child in self._children.values()]

    def _spawn(self, index: int) -> None:
        child = subprocess.Popen(self.command(index), env=self.environment())
        with self._lock:
            self._children[index] = child
        log.info("ingest worker %s-%d started (pid %d)", self.group, index, child.pid,
                 extra={"event": "ingest_worker_started", "worker": f"{self.group}-{index}", "pid": child.pid})

    def _watch(self) -> None:
        while not self._stopping.wait(0.5):
            with self._lock:
                exited = [(index, child.returncode) for index, child in self._children.items() if child.poll() is not None]
            for index, code in exited:
                if self._stopping.is_set():
                    return
                log.error("ingest worker %s-%d exited with %s; starting it again in %.0f s", self.group, index, code, RESTART_DELAY_S,
                          extra={"event": "ingest_worker_exited", "worker": f"{self.group}-{index}", "returncode": code})
                if self._stopping.wait(RESTART_DELAY_S):
                    return
                self._spawn(index)

    def stop(self) -> None:
        """SIGTERM every child (each stores what it has queued and leaves the group), then wait."""
        self._stopping.set()
        with self._lock:
            children = list(self._children.values())
        for child in children:
            if child.poll() is None:
                child.send_signal(signal.SIGTERM)
        for child in children:
            try:
                child.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait(10)
        if self._watcher.is_alive():
            self._watcher.join(5)
