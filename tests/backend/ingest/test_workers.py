"""``serve --ingest-workers``: which children are started again, and how they are stopped.

The children here are small Python scripts standing in for ``adhesion ingest`` (the real ones are
run in tests/backend/cli/test_serve_workers.py): what is tested is the supervision.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from backend.ingest import workers
from backend.ingest.workers import IngestWorkers, restarts
from backend.transport.zenoh_config import SessionSpec

SPEC = SessionSpec("router", ["tcp/0.0.0.0:7447"], [])


class ScriptedWorkers(IngestWorkers):
    """Children that run ``script`` (with the child's index and a folder as arguments)."""

    def __init__(self, count: int, script: str, folder: Path) -> None:
        super().__init__(count, "serve-test", SPEC, argparse.Namespace(latency_log=None))
        self.script = script
        self.folder = folder

    def command(self, index: int) -> list[str]:
        return [sys.executable, "-c", self.script, str(index), str(self.folder)]


def wait_for(condition, timeout_s: float = 30.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.05)


# Each start appends a line to starts-<index>, then the child does what the test wants.
RECORD = "import sys, pathlib; pathlib.Path(sys.argv[2], 'starts-' + sys.argv[1]).open('a').write('x\\n')\n"


def starts(folder: Path, index: int = 1) -> int:
    path = folder / f"starts-{index}"
    return len(path.read_text().splitlines()) if path.exists() else 0


def test_only_a_failure_restarts_a_child() -> None:
    assert restarts(1) and restarts(-signal.SIGKILL) and restarts(-signal.SIGSEGV)
    assert not restarts(0)  # it was told to stop (or its parent looked gone) and stopped cleanly
    assert not restarts(-signal.SIGTERM) and not restarts(-signal.SIGINT)  # someone stopped it on purpose


def test_the_endpoint_children_connect_to() -> None:
    assert workers.worker_connect_endpoint(SPEC) == "tcp/127.0.0.1:7447"
    assert workers.worker_connect_endpoint(SessionSpec("router", ["udp/1.2.3.4:1", "tcp/10.0.0.2:7448"], [])) == "tcp/10.0.0.2:7448"


def test_a_failing_child_is_started_again_with_a_growing_delay(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(workers, "RESTART_DELAY_S", 0.2)
    supervisor = ScriptedWorkers(1, RECORD + "sys.exit(3)", tmp_path).start()
    try:
        wait_for(lambda: starts(tmp_path) >= 3)
    finally:
        supervisor.stop()
    assert supervisor._delays[1] >= 0.8  # 0.2, then 0.4, then 0.8 ...: doubled at each failure
    stopped_at = starts(tmp_path)
    time.sleep(1.0)
    assert starts(tmp_path) == stopped_at  # nothing is started once stopped


def test_a_child_that_exits_cleanly_or_is_terminated_stays_stopped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(workers, "RESTART_DELAY_S", 0.1)
    script = RECORD + "import time\nif sys.argv[1] == '1': sys.exit(0)\ntime.sleep(600)\n"
    supervisor = ScriptedWorkers(2, script, tmp_path).start()
    try:
        wait_for(lambda: starts(tmp_path, 1) == 1 and starts(tmp_path, 2) == 1)
        os.kill(supervisor._children[2].pid, signal.SIGTERM)
        wait_for(lambda: supervisor._children[2].poll() is not None)
        time.sleep(1.5)  # several watch rounds and restart delays
        assert starts(tmp_path, 1) == 1 and starts(tmp_path, 2) == 1
    finally:
        supervisor.stop()


def test_children_run_in_their_own_session(tmp_path: Path) -> None:
    """A Ctrl-C at serve's terminal goes to serve's process group only; serve stops the children."""
    supervisor = ScriptedWorkers(1, RECORD + "import time; time.sleep(600)", tmp_path).start()
    try:
        wait_for(lambda: starts(tmp_path) == 1)
        child = supervisor._children[1]
        assert os.getsid(child.pid) == child.pid != os.getsid(0)
    finally:
        supervisor.stop()
    assert child.returncode == -signal.SIGTERM


def test_stop_waits_for_all_the_children_together(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Children that ignore SIGTERM are killed once one shared timeout has passed, not one each."""
    monkeypatch.setattr(workers, "STOP_TIMEOUT_S", 2.0)
    script = RECORD + "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\ntime.sleep(600)\n"
    supervisor = ScriptedWorkers(3, script, tmp_path).start()
    wait_for(lambda: all(starts(tmp_path, i) == 1 for i in (1, 2, 3)))
    started = time.monotonic()
    supervisor.stop()
    elapsed = time.monotonic() - started
    assert all(child.returncode == -signal.SIGKILL for child in supervisor._children.values())
    assert elapsed < 3 * 2.0  # one timeout for all three (sequential timeouts would be 6 s or more)


def test_no_child_is_started_after_stop(tmp_path: Path) -> None:
    supervisor = ScriptedWorkers(1, RECORD, tmp_path)
    supervisor.stop()
    supervisor._spawn(1)
    assert supervisor._children == {}


def test_each_child_gets_its_own_status_port_and_a_new_one_when_started_again(tmp_path: Path,
                                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """A port chosen at each start: one another process took meanwhile costs one restart, not all."""
    monkeypatch.setattr(workers, "RESTART_DELAY_S", 0.2)
    ports = iter(range(40001, 40100))
    monkeypatch.setattr(workers, "_free_loopback_port", lambda: next(ports))
    script = RECORD + "import time\nif sys.argv[1] == '1': sys.exit(3)\ntime.sleep(600)\n"
    supervisor = ScriptedWorkers(2, script, tmp_path).start()
    try:
        assert supervisor.status_urls() == {"serve-test-1": "http://127.0.0.1:40001", "serve-test-2": "http://127.0.0.1:40002"}
        wait_for(lambda: starts(tmp_path, 1) >= 2)
        urls = supervisor.status_urls()
        assert urls["serve-test-2"] == "http://127.0.0.1:40002"  # still running: the same port
        assert urls["serve-test-1"] not in ("http://127.0.0.1:40001", "http://127.0.0.1:40002")
        assert IngestWorkers.command(supervisor, 1)[-2:] == ["--status-port", urls["serve-test-1"].rsplit(":", 1)[1]]
    finally:
        supervisor.stop()
