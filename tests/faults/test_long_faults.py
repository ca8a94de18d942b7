"""The faults that need long waits, side by side so that the waits overlap (each on its own rig).

A vehicle's link cut for 60 s and a router restart (test_network_faults.py) and the SQLite file
locked for 40 s by another connection (test_database_outage.py) run at the same time, each with
its own router, ingest worker, database and fleet; each is checked and its figures recorded on
its own. Together they take about as long as the vehicle cut alone.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from .harness import Rig, concurrently, record
from .test_database_outage import sqlite_lock_scenario
from .test_network_faults import router_restart_scenario, vehicle_cut_scenario


@pytest.mark.slow
def test_a_vehicle_cut_a_router_restart_and_a_locked_sqlite_file_lose_nothing_unreported(sqlite_rigs: Callable[[str], Rig],
                                                                                         runs_cache: Path, tmp_path: Path) -> None:
    cut_rig, router_rig, lock_rig = sqlite_rigs("vehicle_cut"), sqlite_rigs("router_restart"), sqlite_rigs("sqlite_lock")
    figures = concurrently(vehicle_disconnect=lambda: vehicle_cut_scenario(cut_rig, runs_cache),
                           router_restart=lambda: router_restart_scenario(router_rig, runs_cache),
                           sqlite_locked=lambda: sqlite_lock_scenario(lock_rig, runs_cache))
    for name, values in figures.items():
        record(tmp_path, name, values)
