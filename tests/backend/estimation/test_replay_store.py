"""`adhesion replay --store`: the live ingest storage path, idempotent through the frame ledger."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from sqlalchemy import func, select

from backend.calibration_runs import simulate_calibration_runs
from backend.storage.db import make_engine, session_factory
from backend.storage.models import Estimate, FrameLedgerEntry, Pass, SegmentDayRollup, Vehicle

from ..cli.runner import run_adhesion
from ..storage.day_hours import hour_records
from ..network.geometry import ORIGIN, feature, straight

NETWORK = {"type": "FeatureCollection", "features": [feature("STO1", straight(ORIGIN, 45.0, 5000.0))]}


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("store")
    manifest = simulate_calibration_runs("mbv1", folder, mus=(0.4, 0.05), speeds_kmh=(120.0,), duration_s=25.0)
    assert run_adhesion("calibrate", str(manifest), "--out", "cal.json", cwd=folder).returncode == 0
    (folder / "network.geojson").write_text(json.dumps(NETWORK))
    (folder / "leaves.csv").write_text("from_m,to_m,mu\n1600,2400,0.05\n")
    assert run_adhesion("db", "upgrade", cwd=folder).returncode == 0
    assert run_adhesion("network", "import", "network.geojson", cwd=folder).returncode == 0
    sim = run_adhesion("simulate", "--vehicle-class", "mbv1", "--line", "STO1", "--from-m", "500", "--to-m", "3500",
                       "--speed-kmh", "120", "--mu-profile", "leaves.csv", "--seed", "5", "--start", "2026-11-02T06:30:00Z",
                       "--out", "run.msgpack", cwd=folder)
    assert sim.returncode == 0, sim.stderr
    return folder


def counts(url: str) -> dict[str, int]:
    engine = make_engine(url)
    try:
        with session_factory(engine)() as session:
            out = {model.__tablename__: int(session.scalar(select(func.count()).select_from(model)) or 0)
                   for model in (Estimate, Pass, SegmentDayRollup, FrameLedgerEntry)}
            out["hours"] = len(hour_records(session))
            vehicle = session.scalars(select(Vehicle)).one()
            out["accepted"], out["duplicate"] = vehicle.frames_accepted, vehicle.frames_duplicate
            return out
    finally:
        engine.dispose()


def test_store_twice_counts_once(recording: Path, database_url: str, tmp_path: Path) -> None:
    env = {"ADHESION_DATABASE_URL": database_url}
    assert run_adhesion("db", "upgrade", cwd=tmp_path, env=env).returncode == 0
    assert run_adhesion("network", "import", str(recording / "network.geojson"), cwd=tmp_path, env=env).returncode == 0
    args = ("replay", str(recording / "run.msgpack"), "--out", "est.csv", "--calibration", str(recording / "cal.json"), "--store")
    first = run_adhesion(*args, cwd=tmp_path, env=env)
    assert first.returncode == 0, first.stderr
    after_first = counts(database_url)
    frames = json.loads((recording / "run.truth.json").read_text())["frames"]
    assert after_first["accepted"] == frames == after_first["frame_ledger"]
    assert after_first["passes"] >= 12  # 3 km of 200 m segments
    assert after_first["estimates"] > 60 and after_first["rollup_segment_day"] > 0
    second = run_adhesion(*args, cwd=tmp_path, env=env)
    assert second.returncode == 0, second.stderr
    assert f"{frames} frames already stored" in second.stdout
    after_second = counts(database_url)
    assert after_second["duplicate"] == frames
    assert {k: v for k, v in after_second.items() if k != "duplicate"} == {k: v for k, v in after_first.items() if k != "duplicate"}


def test_stored_rollups_show_the_leaf_patch(recording: Path, sqlite_url: str, tmp_path: Path) -> None:
    env = {"ADHESION_DATABASE_URL": sqlite_url}
    assert run_adhesion("db", "upgrade", cwd=tmp_path, env=env).returncode == 0
    assert run_adhesion("network", "import", str(recording / "network.geojson"), cwd=tmp_path, env=env).returncode == 0
    result = run_adhesion("replay", str(recording / "run.msgpack"), "--out", "est.csv", "--calibration", str(recording / "cal.json"), "--store", cwd=tmp_path, env=env)
    assert result.returncode == 0, result.stderr
    engine = make_engine(sqlite_url)
    try:
        with session_factory(engine)() as session:
            rows = session.execute(select(SegmentDayRollup.segment_id, SegmentDayRollup.mu_p10, SegmentDayRollup.n_passes,
                                          SegmentDayRollup.low_hours).where(SegmentDayRollup.direction == "both")).all()
    finally:
        engine.dispose()
    by_start = {int(r.segment_id.split(":")[1].split("-")[0]): r for r in rows}
    inside = [by_start[c] for c in (1800, 2000) if c in by_start]
    outside = [by_start[c] for c in (800, 1000, 3000) if c in by_start]
    assert inside and outside
    assert all(r.mu_p10 < 0.09 for r in inside) and all(r.mu_p10 > 0.09 for r in outside)
    assert all(r.n_passes == 1 for r in inside + outside)
    # 06:30 UTC on 2 November is 06:30 in London (GMT): the low hour is 6.
    assert all(r.low_hours == 1 << 6 for r in inside)
