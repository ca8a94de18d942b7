"""The load-test fleet: replayed runs decode as valid frames, each vehicle as itself, and cost little."""

from __future__ import annotations

import time
from importlib import resources
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from backend.codec import Frame, decode_frame
from backend.fleet.prerecorded import prerecord, replay_fleet
from backend.network.files import read_network_file
from estimator.vehicles import VEHICLE_CLASSES

NS = 1_000_000_000


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    lines = read_network_file(str(resources.files("backend.data").joinpath("demo_network.geojson"))).lines
    directory = tmp_path_factory.mktemp("prerecorded")
    paths = prerecord(lines, ZoneInfo("Europe/London"), templates=2, run_s=20, directory=directory)
    mtimes = [p.stat().st_mtime_ns for p in paths]
    assert prerecord(lines, ZoneInfo("Europe/London"), templates=2, run_s=20, directory=directory) == paths  # cached
    assert [p.stat().st_mtime_ns for p in paths] == mtimes
    return paths


def test_each_vehicle_publishes_valid_frames_as_itself(runs: list[Path]) -> None:
    fleet = replay_fleet(runs, 4)
    now = time.time_ns()
    frames: dict[str, list[Frame]] = {}
    for step in range(4):
        for vehicle in fleet:
            for seq, payload in vehicle.due(now + step * NS):
                decoded = decode_frame(payload, key=vehicle.key, vehicle_classes=VEHICLE_CLASSES, now_ns=now + 10 * NS)
                assert isinstance(decoded, Frame), decoded
                assert decoded.seq == seq and decoded.boot_id == vehicle.boot_id
                frames.setdefault(vehicle.vehicle_id, []).append(decoded)
    assert sorted(frames) == ["sim0001", "sim0002", "sim0003", "sim0004"]
    for vehicle_frames in frames.values():
        assert [f.seq for f in vehicle_frames] == list(range(len(vehicle_frames))) and len(vehicle_frames) >= 3
        assert all(b.t0_ns - a.t0_ns == NS for a, b in zip(vehicle_frames, vehicle_frames[1:]))  # 1 s apart
        assert vehicle_frames[-1].t_end_ns <= now + 3 * NS  # sent once their second is over
    # sim0001 and sim0003 replay the same run, yet neither their samples nor their fixes are equal.
    a, b = frames["sim0001"][0], frames["sim0003"][0]
    assert not np.array_equal(a.samples, b.samples)
    assert (a.lat, a.lon) != (b.lat, b.lon)
