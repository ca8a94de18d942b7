"""The compose topology without Docker (deploy/run_local.py): router, API, two sharded ingest
workers and a small fleet as separate processes on loopback, storing into one database."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import select

from backend.storage.db import make_engine
from backend.storage.models import Vehicle
from tests.backend.ports import free_port

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_local_topology_stores_every_vehicle(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'local.db'}"
    done = subprocess.run(
        [sys.executable, str(ROOT / "deploy" / "run_local.py"), "--workers", "2", "--vehicles", "3",
         "--duration", "75", "--database-url", url, "--api-port", str(free_port()), "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=240, check=False,
    )
    logs = "\n".join(f"--- {log.name}\n{log.read_text()[-1500:]}" for log in sorted((tmp_path / "logs").glob("*.log")))
    assert done.returncode == 0, f"{done.stderr}\n{logs}"
    assert done.stdout.count("started ingest-") == 2
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            vehicles = connection.execute(select(Vehicle.vehicle_id, Vehicle.frames_accepted, Vehicle.frames_duplicate)).all()
    finally:
        engine.dispose()
    assert len(vehicles) == 3, logs
    for vehicle_id, accepted, duplicate in vehicles:
        assert accepted >= 10, f"{vehicle_id}: {accepted} frames\n{logs}"
        assert duplicate == 0
