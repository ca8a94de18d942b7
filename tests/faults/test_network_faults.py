"""Network faults: the Zenoh router restarted, one vehicle's link cut for 60 s (both run in test_long_faults.py).

What the design promises: sessions reconnect by themselves (the worker's and the vehicles'), and
every frame put while there was no route to the worker is reported missing by the seq gap of
its vehicle's boot; nothing else is lost. A vehicle that goes offline has its open pass stored
and its state dropped; when it comes back its frames are stored again after an estimator warm-up.
A publisher cache (Zenoh's advanced publisher; here the test resends from the vehicles' caches)
recovers the gap, and the frames already stored count as duplicates, never twice.
"""

from __future__ import annotations

import datetime as dt
import signal
import time
from pathlib import Path

from sqlalchemy import func, select

from backend.storage.db import make_engine
from backend.storage.models import Estimate, Vehicle

from .harness import FLEET, Fleet, Rig, TcpProxy, account, replay_sources, resend_window, start_fleets, wait_settled

VEHICLES = 6
BEFORE_S = 12.0
ROUTER_DOWN_S = 2.0  # from the kill to the new router's start (its start-up comes on top)
ROUTER_AFTER_S = 15.0  # reconnection, then traffic again
CUT_S = 60.0
CUT_AFTER_S = 20.0  # reconnection, warm-up, estimates again
RECONNECT_MARGIN_S = 10.0  # a Zenoh client retries its router within this (its backoff)


def router_restart_scenario(rig: Rig, runs_cache: Path) -> dict:  # type: ignore[type-arg]
    """The router killed and started again: sessions reconnect, the gap is reported (run in test_long_faults.py)."""
    rig.start()
    fleet = Fleet(replay_sources(VEHICLES, runs_cache), rig.endpoint)
    try:
        start_fleets(fleet)
        time.sleep(BEFORE_S)
        killed_at = time.time()
        assert rig.stop_router(signal.SIGKILL) == -signal.SIGKILL
        time.sleep(ROUTER_DOWN_S)
        rig.start_router()
        ready_at = time.time()
        time.sleep(ROUTER_AFTER_S)
        fleet.stop()
        wait_settled(rig)
        before = account(rig.url, fleet)
        before.assert_closed()
        put_at = fleet.put_times()
        lost = [(v, q) for v, a in before.vehicles.items() for q in a.missing_seqs]
        assert lost, "a router restart lost nothing: the fault was not injected"
        outside = [(v, q, round(put_at[(v, q)] - killed_at, 1)) for v, q in lost
                   if not killed_at - 1.0 <= put_at[(v, q)] <= ready_at + RECONNECT_MARGIN_S]
        assert not outside, f"frames lost outside the router's window (s after the kill): {outside}\n{rig.output()}"
        assert all(a.stored and max(a.missing_seqs) < max(s for s in fleet.published()[v]) for v, a in before.vehicles.items()), \
            "a vehicle's frames were not stored again after the restart"
        assert rig.ingest is not None and rig.ingest.count("offline: its open pass is stored") >= VEHICLES, rig.output()

        resent = resend_window(fleet, killed_at - 3.0, ready_at + RECONNECT_MARGIN_S)
        wait_settled(rig)
        after = account(rig.url, fleet)
        after.assert_closed()
        assert after.total("missing") == 0 and after.total("duplicates") == resent - len(lost)
        assert rig.stop_ingest() == 0
    finally:
        fleet.close()
    return {
        "fault": f"zenoh router SIGKILL after {BEFORE_S:.0f} s, new router started {ROUTER_DOWN_S:.0f} s later "
                 f"(listening {ready_at - killed_at:.1f} s after the kill)",
        "vehicles": VEHICLES, "before_resend": before.totals(), "resent": resent, "after_resend": after.totals(),
        "recovered_by_resend": len(lost),
    }


def vehicle_cut_scenario(rig: Rig, runs_cache: Path) -> dict:  # type: ignore[type-arg]
    """One vehicle's link cut for 60 s: dropped, back, its gap reported (run in test_long_faults.py)."""
    rig.start()
    proxy = TcpProxy(int(rig.endpoint.rsplit(":", 1)[1]))
    proxy.restore()
    fleet = Fleet(replay_sources(VEHICLES - 1, runs_cache), rig.endpoint)
    cut_off = Fleet(replay_sources(1, runs_cache, first=VEHICLES), proxy.endpoint)  # its own link, through the proxy
    vehicle = cut_off.sources[0].vehicle_id
    try:
        start_fleets(fleet, cut_off)
        time.sleep(BEFORE_S)
        cut_at = time.time()
        proxy.cut()
        offline = f"vehicle {FLEET}/{vehicle} offline"
        assert rig.ingest is not None
        rig.ingest.wait_for_line(offline, timeout_s=30)  # the router saw the link go: liveliness, then state dropped
        offline_after_s = time.time() - cut_at
        time.sleep(max(0.0, CUT_S - (time.time() - cut_at)))
        proxy.restore()
        restored_at = time.time()
        time.sleep(CUT_AFTER_S)
        fleet.stop()
        cut_off.stop()
        wait_settled(rig)
        before = account(rig.url, [fleet, cut_off])
        before.assert_closed()
        others = {v: a.missing for v, a in before.vehicles.items() if v != vehicle}
        assert others == {v: 0 for v in others}, f"a vehicle that stayed connected lost frames: {others}"
        put_at = cut_off.put_times()
        lost = before.vehicles[vehicle].missing_seqs
        assert len(lost) >= CUT_S - 2, f"{len(lost)} frames missing for a {CUT_S:.0f} s cut"
        outside = [(q, round(put_at[(vehicle, q)] - cut_at, 1)) for q in lost
                   if not cut_at - 1.0 <= put_at[(vehicle, q)] <= restored_at + RECONNECT_MARGIN_S]
        assert not outside, f"frames lost outside the cut (s after it): {outside}"
        assert max(lost) < max(cut_off.published()[vehicle]) - 5, "the vehicle's frames were not stored again after the link came back"
        back = estimates_since(rig.url, vehicle, restored_at)
        assert back > 0, "no estimate after the vehicle came back (state not rebuilt)"

        resent = resend_window(cut_off, cut_at - 3.0, restored_at + RECONNECT_MARGIN_S)
        wait_settled(rig)
        after = account(rig.url, [fleet, cut_off])
        after.assert_closed()
        assert after.total("missing") == 0 and after.total("duplicates") == resent - len(lost)
        assert rig.stop_ingest() == 0
    finally:
        fleet.close()
        cut_off.close()
        proxy.cut()
    return {
        "fault": f"one vehicle's link to the router cut for {CUT_S:.0f} s (TCP proxy), then restored; "
                 f"{VEHICLES - 1} others stay connected",
        "vehicles": VEHICLES, "offline_seen_after_s": round(offline_after_s, 1), "estimates_after_return": back,
        "before_resend": before.totals(), "cut_vehicle_missing": len(lost), "resent": resent, "after_resend": after.totals(),
        "recovered_by_resend": len(lost),
    }


def estimates_since(url: str, vehicle_id: str, since_s: float) -> int:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            return int(connection.scalar(
                select(func.count()).select_from(Estimate).join(Vehicle, Vehicle.id == Estimate.vehicle_pk)
                .where(Vehicle.vehicle_id == vehicle_id, Estimate.time >= dt.datetime.fromtimestamp(since_s, dt.UTC))
            ) or 0)
    finally:
        engine.dispose()
