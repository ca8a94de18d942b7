"""The load-test fleet: replayed runs decode as valid frames, each vehicle as itself, and cost little."""

from __future__ import annotations

import time
from importlib import resources
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from backend.codec import Frame, decode_frame
from backend.fleet.prerecorded import ALL_CHANNELS_LABEL, INDICATOR_CHANNELS, channel_list, prerecord, replay_fleet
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


def test_a_fleet_can_send_only_the_indicator_channels(runs: list[Path]) -> None:
    full, ten = replay_fleet(runs, 2, seed=3), replay_fleet(runs, 2, seed=3, channels=INDICATOR_CHANNELS)
    now = time.time_ns()
    for a, b in zip(full, ten, strict=True):
        a.due(now), b.due(now)  # each vehicle's phase fixed, as a publisher's first tick does
        (_, whole), (_, part) = a.due(now + 2 * NS)[0], b.due(now + 2 * NS)[0]
        fa = decode_frame(whole, key=a.key, vehicle_classes=VEHICLE_CLASSES, now_ns=now + 3 * NS)
        fb = decode_frame(part, key=b.key, vehicle_classes=VEHICLE_CLASSES, now_ns=now + 3 * NS)
        assert isinstance(fa, Frame) and isinstance(fb, Frame)
        assert len(fa.channels) == 14 and sorted(fb.channels) == sorted(INDICATOR_CHANNELS)
        assert ALL_CHANNELS_LABEL == f"all {len(fa.channels)}"  # what the reports call the default
        # the same samples on the channels kept (same seed: same gain and noise draws)
        for name in fb.channels:
            assert np.array_equal(fb.samples[fb.channels.index(name)], fa.samples[fa.channels.index(name)])


def test_channel_lists_are_checked(runs: list[Path]) -> None:
    assert channel_list(None) is None and channel_list("indicators") == INDICATOR_CHANNELS
    assert channel_list("w1.ay, w1.wz,w1.ay") == ("w1.ay", "w1.wz")
    with pytest.raises(ValueError, match="comma-separated"):
        channel_list("w1.ay,,w1.wz")
    with pytest.raises(ValueError, match="no channel w9.ay"):
        replay_fleet(runs, 1, channels=("w1.ay", "w9.ay"))
