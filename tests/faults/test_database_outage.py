"""The database away for a while: PostgreSQL stopped for 30 s, SQLite locked by another connection.

(The SQLite case runs beside the vehicle cut, in test_long_faults.py: their long waits overlap.)

What the design promises: nothing is lost. A batch whose transaction fails for a transient reason
is kept and retried with backoff until the database is back, while the Zenoh callback keeps
queueing (the queue holds far more than this outage); the worker's ``/readyz`` says degraded
meanwhile. Every frame put is then stored exactly once.

PostgreSQL here is a private cluster the test creates with ``initdb`` on its own port: only that
cluster is stopped, never the machine's shared server.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from .conftest import PrivatePostgres
from .harness import Fleet, Rig, account, record, replay_sources, start_fleets, wait_settled

VEHICLES = 6
BEFORE_S = 12.0  # past the warm-up: estimates, passes and rollups are in the batches that fail
PG_DOWN_S = 30.0
SQLITE_LOCK_S = 40.0  # past the 30 s busy timeout, so that batches do fail with "database is locked"
AFTER_S = 8.0


class ReadinessWatch:
    """Polls the worker's /readyz from a thread; keeps every degraded answer's reasons."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.degraded: list[list[str]] = []
        self.polls = 0
        self.unanswered = 0  # no answer within the client's timeout (a probe must never hang)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.5):
            try:
                status, body = self.rig.status("/readyz")
            except OSError:
                self.unanswered += 1
                continue
            self.polls += 1
            if status == 503:
                self.degraded.append(json.loads(body)["reasons"])

    def __enter__(self) -> ReadinessWatch:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(15)


def run_outage(rig: Rig, runs_cache: Path, outage: Callable[[], float]) -> tuple[Fleet, dict]:  # type: ignore[type-arg]
    """Publish, run ``outage`` (returns how long it lasted) in the middle, then check nothing was lost."""
    rig.start()
    fleet = Fleet(replay_sources(VEHICLES, runs_cache), rig.endpoint)
    try:
        start_fleets(fleet)
        time.sleep(BEFORE_S)
        with ReadinessWatch(rig) as watch:
            lasted = outage()
            time.sleep(AFTER_S)
        fleet.stop()
        published = sum(len(p) for p in fleet.published().values())
        wait_settled(rig)
        result = account(rig.url, fleet)
        result.assert_closed()
        retries = rig.metric("adhesion_batch_retries_total")
        outages = rig.metric("adhesion_storage_outages_total")
        failures = rig.metric("adhesion_batch_failures_total")
        dropped = rig.metric("adhesion_frames_dropped_overload_total")
        assert rig.stop_ingest() == 0
    finally:
        fleet.close()
    missing = {v: a.missing_seqs for v, a in result.vehicles.items() if a.missing_seqs}
    assert not missing, f"frames lost in a database outage: {missing}\n{rig.output()}"
    assert result.total("stored") == published - result.total("rejected") > 0
    assert (failures, dropped) == (0, 0), rig.output()
    assert retries >= 1 and outages >= 1, f"no batch was retried: the fault was not injected\n{rig.output()}"
    storage = [r for reasons in watch.degraded for r in reasons if r.startswith("storage failing")]
    assert storage, f"/readyz never said degraded while storage failed ({watch.polls} polls: {watch.degraded})"
    assert watch.unanswered == 0, f"/readyz did not answer {watch.unanswered} times during the outage"
    return fleet, {"vehicles": VEHICLES, "outage_s": round(lasted, 1), **result.totals(), "batch_retries": retries,
                   "storage_outages": outages, "batch_failures": failures, "dropped_overload": dropped,
                   "readyz_degraded_polls": len(watch.degraded), "readyz_polls": watch.polls, "readyz_unanswered": watch.unanswered,
                   "readyz_reasons": sorted({r.split(" (")[0].split(" for ")[0] for reasons in watch.degraded for r in reasons})}


@pytest.mark.slow
def test_postgresql_stopped_for_30_s_loses_nothing(postgres_rig: tuple[Rig, PrivatePostgres], runs_cache: Path,
                                                   tmp_path: Path) -> None:
    rig, cluster = postgres_rig

    def stop_and_start() -> float:
        started = time.monotonic()
        cluster.stop()
        time.sleep(PG_DOWN_S)
        cluster.start()
        return time.monotonic() - started

    _, figures = run_outage(rig, runs_cache, stop_and_start)
    record(tmp_path, "postgresql_stopped", {"fault": f"private PostgreSQL cluster stopped (pg_ctl -m fast) for {PG_DOWN_S:.0f} s, "
                                                     "then started", **figures})


def sqlite_lock_scenario(rig: Rig, runs_cache: Path) -> dict:  # type: ignore[type-arg]
    """Another connection holds an exclusive lock on the SQLite file; run beside the 60 s vehicle cut (test_long_faults.py)."""
    path = rig.url.removeprefix("sqlite:///")

    def hold_exclusive_lock() -> float:
        started = time.monotonic()
        other = sqlite3.connect(path, isolation_level=None, timeout=30)
        try:
            other.execute("BEGIN EXCLUSIVE")
            time.sleep(SQLITE_LOCK_S)
            other.execute("ROLLBACK")
        finally:
            other.close()
        return time.monotonic() - started

    _, figures = run_outage(rig, runs_cache, hold_exclusive_lock)
    return {"fault": f"another connection holds BEGIN EXCLUSIVE on the SQLite file for {SQLITE_LOCK_S:.0f} s "
                     "(the ingest engine's busy timeout is 30 s)", **figures}
