"""A child ``adhesion`` process (router, ingest worker…) whose output is collected line by line as it comes.

Shared by the fault tests (tests/faults/harness.py) and the sharded-ingest test
(tests/backend/ingest/test_sharded_workers.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from tests.backend.cli.runner import ADHESION


def zenoh_env(database_url: str, endpoint: str) -> dict[str, str]:
    """This environment without any ``ADHESION_*`` setting, plus a database and one Zenoh endpoint to listen on and connect to."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADHESION_")}
    env.update(ADHESION_DATABASE_URL=database_url, ADHESION_ZENOH_LISTEN=endpoint, ADHESION_ZENOH_CONNECT=endpoint)
    return env


class Child:
    """A child ``adhesion`` process; stdout and stderr are read into :attr:`lines` by a thread."""

    def __init__(self, args: Sequence[str], env: dict[str, str], cwd: Path) -> None:
        self.args = list(args)
        self.popen = subprocess.Popen([str(ADHESION), *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(self.lines)

    def count(self, fragment: str) -> int:
        """How many lines so far contain ``fragment``."""
        return sum(fragment in line for line in list(self.lines))  # a copy: the reader thread appends meanwhile

    def wait_for_line(self, fragment: str, timeout_s: float = 90.0) -> None:
        """Wait for a line containing ``fragment``; fails if the process exits or ``timeout_s`` passes first."""
        deadline = time.monotonic() + timeout_s
        while not any(fragment in line for line in list(self.lines)):
            assert self.popen.poll() is None, f"{self.args} exited with {self.popen.returncode}:\n{self.output()}"
            assert time.monotonic() < deadline, f"no {fragment!r} within {timeout_s:.0f} s:\n{self.output()}"
            time.sleep(0.05)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 60.0) -> int:
        """Send ``sig`` and wait; a process still running after ``timeout_s`` is killed. Returns its exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            code = self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            code = self.popen.wait(10)
        self._reader.join(5)
        if self.popen.stdout is not None:
            self.popen.stdout.close()
        return code
