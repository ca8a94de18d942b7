"""``adhesion ingest`` killed (SIGKILL) mid-run and restarted: the frames it never stored are reported missing.

What the design promises: a frame is stored once it is committed with its batch. The frames in
the killed worker's queue and those put while no worker was subscribed are lost to the
transport (plain Zenoh keeps no copy), and the backend reports each of them as missing through
the seq gap of the vehicle's boot: nothing vanishes unreported, and nothing is lost outside the
window from the kill to the new worker's subscription. A publisher that keeps a cache (Zenoh's
advanced publisher) can resend; the resent frames fill the gaps and the ones already stored count
as duplicates, never twice.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from .harness import Fleet, Rig, account, record, replay_sources, resend_window, start_fleets, wait_settled

VEHICLES = 6
BEFORE_KILL_S = 12.0  # past the estimators' warm-up: passes and rollups are being written
DOWN_S = 3.0  # from the kill to the start of the new worker (its start-up comes on top)
AFTER_S = 10.0


@pytest.mark.slow
def test_a_killed_worker_loses_only_its_window_and_reports_it(sqlite_rig: Rig, runs_cache: Path, tmp_path: Path) -> None:
    rig = sqlite_rig
    rig.start()
    sources = replay_sources(VEHICLES, runs_cache)
    fleet = Fleet(sources, rig.endpoint)
    try:
        start_fleets(fleet)
        time.sleep(BEFORE_KILL_S)
        killed_at = time.time()
        assert rig.stop_ingest(signal.SIGKILL) == -signal.SIGKILL
        time.sleep(DOWN_S)
        rig.start_ingest()
        ready_at = time.time()
        time.sleep(AFTER_S)
        fleet.stop()
        wait_settled(rig)
        before = account(rig.url, fleet)
        before.assert_closed()

        # The window the design gives up, and nothing outside it.
        put_at = fleet.put_times()
        lost = [(vid, seq) for vid, a in before.vehicles.items() for seq in a.missing_seqs]
        assert lost, "a SIGKILL mid-run lost nothing: the fault was not injected"
        outside = [(vid, seq, put_at[(vid, seq)] - killed_at) for vid, seq in lost
                   if not killed_at - 2.0 <= put_at[(vid, seq)] <= ready_at + 2.0]
        assert not outside, f"frames lost outside the kill window (s after the kill): {outside}\n{rig.output()}"
        rejected = before.total("rejected")
        assert rejected == sum(s == -1 for puts in fleet.published().values() for s in puts) > 0  # every garbage put, once

        # A publisher cache resends the window: the gaps fill, the frames already stored are duplicates.
        resent = resend_window(fleet, killed_at - 5.0, ready_at + 2.0)
        wait_settled(rig)
        after = account(rig.url, fleet)
        after.assert_closed()
        assert after.total("missing") == 0, {v: a.missing_seqs for v, a in after.vehicles.items()}
        assert after.total("stored") == before.total("stored") + len(lost)
        assert after.total("duplicates") == resent - len(lost)  # counted once as a duplicate, never as a frame
        assert rig.stop_ingest() == 0
        down_s = ready_at - killed_at
    finally:
        fleet.close()
    record(tmp_path, "ingest_sigkill", {
        "fault": f"adhesion ingest SIGKILL after {BEFORE_KILL_S:.0f} s, new worker started {DOWN_S:.0f} s later "
                 f"(subscribed {down_s:.1f} s after the kill)",
        "vehicles": VEHICLES, "before_resend": before.totals(), "resent": resent, "after_resend": after.totals(),
        "recovered_by_resend": len(lost),
    })
