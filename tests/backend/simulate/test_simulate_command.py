"""`adhesion simulate` end to end: a recording that decodes, matches the network, and its truth."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from backend.codec import Frame, decode_frame, travel_channels
from backend.network.files import parse_network
from backend.network.matching import Fix, MapMatcher
from backend.recording import iter_recording
from estimator.vehicles import VEHICLE_CLASSES

from ..cli.runner import assert_one_line_error, run_adhesion
from ..network.geometry import ORIGIN, arc, feature, straight

POINTS = straight(ORIGIN, 60.0, 1500.0) + arc(straight(ORIGIN, 60.0, 1500.0)[-1], 60.0, 1500.0, 30.0)[1:]
NETWORK = {"type": "FeatureCollection", "features": [feature("SIM1", POINTS, start_chainage_m=1000.0)]}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sim")
    (path / "network.geojson").write_text(json.dumps(NETWORK))
    (path / "leaves.csv").write_text("from_m,to_m,mu\n1800,2100,0.04\n")
    assert run_adhesion("db", "upgrade", cwd=path).returncode == 0
    assert run_adhesion("network", "import", "network.geojson", cwd=path).returncode == 0
    return path


def simulate(workdir: Path, out: str, *extra: str) -> list[Frame]:
    result = run_adhesion(
        "simulate", "--vehicle-class", "mbv1", "--line", "SIM1", "--from-m", "1200", "--to-m", "2800",
        "--speed-kmh", "120", "--mu-profile", "leaves.csv", "--seed", "4", "--start", "2026-11-02T06:00:00Z",
        "--out", out, *extra, cwd=workdir,
    )
    assert result.returncode == 0, result.stderr
    frames = [decode_frame(p, key=None, vehicle_classes=VEHICLE_CLASSES, now_ns=2**62) for p in iter_recording(workdir / out)]
    assert all(isinstance(f, Frame) for f in frames), [f for f in frames if not isinstance(f, Frame)][:1]
    return frames  # type: ignore[return-value]


@pytest.fixture(scope="module")
def run_a(workdir: Path) -> list[Frame]:
    return simulate(workdir, "a.msgpack", "--save-states")


def test_frames_form_one_clean_sequence(run_a: list[Frame]) -> None:
    assert len(run_a) >= 45  # 1.6 km at 120 km/h ≈ 48 s
    assert [f.seq for f in run_a] == list(range(len(run_a)))
    assert {f.boot_id for f in run_a} == {run_a[0].boot_id}
    assert np.all(np.diff([f.t0_ns for f in run_a]) == 1_000_000_000)
    assert run_a[0].t0_ns == 1_793_599_200 * 1_000_000_000  # 2026-11-02T06:00:00Z
    first = run_a[0]
    assert first.rate_hz == 200.0 and first.n_samples == 200
    assert {"w1.ay", "w1.wz", "b1.ay", "b1.wz", "b2.wz"} <= set(first.channels)
    assert all(f.speed_mps == pytest.approx(120 / 3.6, rel=0.02) for f in run_a[2:-2])


def test_positions_match_the_truth_chainage(workdir: Path, run_a: list[Frame]) -> None:
    with (workdir / "a.truth.csv").open() as handle:
        truth = list(csv.DictReader(handle))
    assert len(truth) == len(run_a)
    lines = parse_network(NETWORK).lines
    matcher = MapMatcher(lines)
    state = None
    errors = []
    for frame, row in zip(run_a, truth):
        fix = Fix(frame.lon, frame.lat, frame.t0_ns / 1e9, frame.gnss_accuracy_m or 5.0, frame.heading_deg, frame.speed_mps)
        match, state = matcher.match(fix, state)
        assert match is not None and match.line_id == "SIM1" and match.direction == "increasing"
        errors.append(abs(match.chainage_m - float(row["chainage_m"])))
    assert np.median(errors) < 5.0 and max(errors) < 15.0  # metre-level GNSS noise


def test_truth_follows_the_mu_profile(workdir: Path) -> None:
    with (workdir / "a.truth.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        chainage, mu = float(row["chainage_m"]), float(row["mu"])
        assert mu == (0.04 if 1800 <= chainage < 2100 else 0.4)
    meta = json.loads((workdir / "a.truth.json").read_text())
    assert meta["mu_profile"] == [{"from_m": 1800.0, "to_m": 2100.0, "mu": 0.04}]
    assert meta["direction"] == "increasing" and meta["frames"] == len(rows)
    states = np.load(workdir / "a.states.npz")
    leaves = (states["chainage_m"] > 1850) & (states["chainage_m"] < 2050)
    assert np.allclose(states["mu"][leaves, 0], 0.04)


def test_leading_end_b_and_int16_carry_the_same_motion(workdir: Path, run_a: list[Frame]) -> None:
    run_b = simulate(workdir, "b.msgpack", "--leading-end", "B", "--dtype", "i2")
    assert len(run_b) == len(run_a) and run_b[5].leading_end == "B" and run_b[5].dtype == "i2"
    for fa, fb in zip(run_a[::10], run_b[::10]):
        ta, tb = travel_channels(fa), travel_channels(fb)
        assert ta.keys() == tb.keys()
        for name in ta:
            tolerance = 1e-4 * max(float(np.abs(ta[name]).max()), 1e-6)  # int16 quantisation
            assert np.allclose(ta[name], tb[name], atol=tolerance), name
    # In the frame's own numbering, B's w4.ay is minus A's w1.ay.
    a_w1 = run_a[7].samples[run_a[7].channels.index("w1.ay")]
    b_w4 = run_b[7].samples[run_b[7].channels.index("w4.ay")]
    assert np.allclose(b_w4, -a_w1, atol=1e-4 * float(np.abs(a_w1).max()))


def test_slope_exponent_reaches_the_contact_and_the_metadata(workdir: Path, run_a: list[Frame]) -> None:
    run_c = simulate(workdir, "c.msgpack", "--save-states", "--slope-exponent", "0.5")
    assert len(run_c) == len(run_a)
    meta_a = json.loads((workdir / "a.truth.json").read_text())
    meta_c = json.loads((workdir / "c.truth.json").read_text())
    assert (meta_a["slope_factor"], meta_a["slope_exponent"]) == (None, None)
    assert (meta_c["slope_factor"], meta_c["slope_exponent"]) == (None, 0.5)
    a, c = np.load(workdir / "a.states.npz"), np.load(workdir / "c.states.npz")
    chainage = a["chainage_m"]
    assert np.array_equal(chainage, c["chainage_m"])
    dry = chainage < 1750.0  # every wheelset before the leaves (1800-2100): the same contact, bit for bit
    leaves = (chainage > 1850.0) & (chainage < 2050.0)
    assert np.array_equal(a["lateral_creep_force_n"][dry], c["lateral_creep_force_n"][dry])
    diff = c["lateral_creep_force_n"][leaves] - a["lateral_creep_force_n"][leaves]
    assert np.sqrt(np.mean(diff**2)) > 0.2 * np.sqrt(np.mean(a["lateral_creep_force_n"][leaves] ** 2))


def test_decreasing_run(workdir: Path) -> None:
    result = run_adhesion("simulate", "--vehicle-class", "mk3-bt10", "--line", "SIM1", "--from-m", "2500", "--to-m", "1500",
                          "--speed-kmh", "100", "--seed", "1", "--out", "down.msgpack.gz", cwd=workdir)
    assert result.returncode == 0, result.stderr
    with (workdir / "down.truth.csv").open() as handle:
        chainage = [float(r["chainage_m"]) for r in csv.DictReader(handle)]
    assert chainage[0] > chainage[-1] and np.all(np.diff(chainage) < 0)
    assert (workdir / "down.msgpack.gz").read_bytes()[:2] == b"\x1f\x8b"


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("--vehicle-class", "tgv"), "unknown vehicle class"),
        (("--line", "NOPE"), "not in the network"),
        (("--from-m", "500"), "not on one continuous part"),
        (("--mu-profile", "missing.csv"), "no such file"),
        (("--mu", "3"), "--mu must be between"),
        (("--out", "run.txt"), "--out must name"),
        (("--out", "nowhere/run.msgpack"), "no such folder"),
        (("--start", "yesterday"), "ISO 8601"),
        (("--slope-exponent", "3"), "--slope-exponent must be between 0 and 2"),
        (("--slope-exponent", "-0.5"), "--slope-exponent must be between 0 and 2"),
        (("--slope-exponent", "nan"), "--slope-exponent must be between 0 and 2"),
        (("--slope-exponent", "0.5", "--slope-factor", "0.5"), "exclusive"),
    ],
)
def test_bad_input_gives_one_line(workdir: Path, args: tuple[str, ...], fragment: str) -> None:
    base = {"--vehicle-class": "mbv1", "--line": "SIM1", "--from-m": "1200", "--to-m": "1400", "--out": "x.msgpack"}
    overrides = dict(zip(args[::2], args[1::2]))
    argv = [item for key, value in {**base, **overrides}.items() for item in (key, value)]
    assert_one_line_error(run_adhesion("simulate", *argv, cwd=workdir), fragment)
