"""Every ``adhesion`` command on bad files and bad options: one readable line, exit status 2.

The cases run in-process through :func:`backend.cli.main.main` (the function the installed
script calls, so the exit status is the one a user sees) to keep the suite fast; a few of them
also run as real processes at the end, through the installed script. Only input that must be
refused before a command starts working is used, so no case can start a server.
"""

from __future__ import annotations

import gzip
import json
import logging
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from backend.cli.main import main
from backend.recording import write_recording
from tests.fuzz.valid_frames import simulated_payloads

from .runner import assert_one_line_error, run_adhesion


@dataclass(frozen=True)
class Case:
    args: tuple[str, ...]
    env: dict[str, str] = field(default_factory=dict)


# ------------------------------------------------------------------ the bad files


def _recording_bytes() -> bytes:
    return b"".join(simulated_payloads("CLI1", seconds=4.0, seed=3))


BAD_FILES: dict[str, Callable[[Path], None]] = {
    "empty": lambda p: p.write_bytes(b""),
    "garbage": lambda p: p.write_bytes(bytes(range(256)) * 8),
    "text": lambda p: p.write_text("this is not a recording\n"),
    "truncated": lambda p: p.write_bytes(_recording_bytes()[:-1000]),
    "not_gzip": lambda p: p.write_bytes(b"\x1f\x8b" + b"not really gzip" * 10),
    "truncated_gzip": lambda p: p.write_bytes(gzip.compress(_recording_bytes())[:-500]),
    "gzip_of_garbage": lambda p: p.write_bytes(gzip.compress(bytes(range(256)) * 8)),
    "only_bad_frames": lambda p: p.write_bytes(b"\x81\xa6schema\xa1x" * 5),  # maps, all rejected
    "not_a_map_stream": lambda p: p.write_bytes(b"\x93\x01\x02\x03" * 4),
    "huge_length": lambda p: p.write_bytes(b"\xdf\xff\xff\xff\xff" + b"\xa1k" * 10),
}

BAD_JSON: dict[str, str] = {
    "json_not_json": "{not json",
    "json_empty": "",
    "json_list": "[1, 2, 3]",
    "json_null": "null",
    "json_number": "1e999",
    "json_deep": "[" * 100_000 + "]" * 100_000,
    "json_binary": "\udcff",  # replaced below by invalid UTF-8
}

BAD_NETWORKS: dict[str, object] = {
    "net_not_collection": {"type": "Feature", "geometry": None},
    "net_no_features": {"type": "FeatureCollection", "features": []},
    "net_features_not_list": {"type": "FeatureCollection", "features": {"a": 1}},
    "net_point_geometry": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"line_id": "X1"}, "geometry": {"type": "Point", "coordinates": [0.0, 51.0]}}]},
    "net_one_vertex": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"line_id": "X1"}, "geometry": {"type": "LineString", "coordinates": [[0.0, 51.0]]}}]},
    "net_huge_coordinates": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"line_id": "X1"},
         "geometry": {"type": "LineString", "coordinates": [[1e308, 1e308], [-1e308, 1e308]]}}]},
    "net_string_coordinates": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"line_id": "X1"}, "geometry": {"type": "LineString", "coordinates": [["a", "b"], ["c", "d"]]}}]},
    "net_nested_coordinates": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"line_id": "X1"}, "geometry": {"type": "LineString", "coordinates": [[[0.0, 51.0]], [[0.1, 51.0]]]}}]},
    "net_no_properties": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0.0, 51.0], [0.01, 51.0]]}}]},
    "net_feature_not_object": {"type": "FeatureCollection", "features": [1, "x", None]},
    "net_bool_line_id": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"line_id": True}, "geometry": {"type": "LineString", "coordinates": [[0.0, 51.0], [0.01, 51.0]]}}]},
    "net_mileposts_bad": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"ELR": "X1", "mileage": "lots"}, "geometry": {"type": "Point", "coordinates": [0.0, 51.0]}}]},
}

BAD_MANIFESTS: dict[str, object] = {
    "manifest_no_runs": {"vehicle_class": "mbv1"},
    "manifest_unknown_class": {"vehicle_class": "tgv", "runs": [{"file": "run.msgpack", "mu": 0.3}]},
    "manifest_missing_run_file": {"vehicle_class": "mbv1", "runs": [{"file": "missing.msgpack", "mu": 0.3}]},
    "manifest_run_is_directory": {"vehicle_class": "mbv1", "runs": [{"file": "adir", "mu": 0.3}]},
    "manifest_bad_mu": {"vehicle_class": "mbv1", "runs": [{"file": "good.msgpack", "mu": "wet"}]},
    "manifest_garbage_run": {"vehicle_class": "mbv1", "runs": [{"file": "garbage", "mu": 0.3}]},
    "manifest_truncated_run": {"vehicle_class": "mbv1", "runs": [{"file": "truncated", "mu": 0.3}]},
    "manifest_not_gzip_run": {"vehicle_class": "mbv1", "runs": [{"file": "not_gzip", "mu": 0.3}]},
    "manifest_bad_frames_run": {"vehicle_class": "mbv1", "runs": [{"file": "only_bad_frames", "mu": 0.3}]},
    "manifest_wrong_class_run": {"vehicle_class": "mk3-bt10", "runs": [{"file": "good.msgpack", "mu": 0.3}]},
    "manifest_file_not_string": {"vehicle_class": "mbv1", "runs": [{"file": ["good.msgpack"], "mu": 0.3}]},
    "manifest_absolute_escape": {"vehicle_class": "mbv1", "runs": [{"file": "/dev/null", "mu": 0.3}]},
}

BAD_CALIBRATIONS: dict[str, object] = {
    "cal_empty_object": {},
    "cal_list": [1, 2],
    "cal_wrong_types": {"vehicle_class": 5, "calibration_id": None, "estimators": "all"},
    "cal_unknown_class": {"vehicle_class": "tgv", "calibration_id": "x", "estimators": {}},
}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("bad-inputs")
    (folder / "adir").mkdir()
    write_recording(folder / "good.msgpack", simulated_payloads("CLI1", seconds=4.0, seed=3))
    for name, make in BAD_FILES.items():
        make(folder / name)
    for name, text in BAD_JSON.items():
        (folder / name).write_text(text, encoding="utf-8") if name != "json_binary" else (folder / name).write_bytes(b"\xff\xfe{")
    for name, document in {**BAD_NETWORKS, **BAD_MANIFESTS, **BAD_CALIBRATIONS}.items():
        (folder / name).write_text(json.dumps(document), encoding="utf-8")
    (folder / "mu.csv").write_text("from_m,to_m,mu\nabc,def,ghi\n")
    (folder / "mu_huge.csv").write_text("from_m,to_m,mu\n0,1e308,5\n")
    return folder


# -------------------------------------------------------------------- the cases

RECORDING_INPUTS = ("missing.msgpack", "adir", *BAD_FILES)
JSON_INPUTS = ("missing.json", "adir", "empty", "garbage", *BAD_JSON)


def _cases() -> dict[str, Case]:
    cases: dict[str, Case] = {}
    for name in RECORDING_INPUTS:
        cases[f"replay-{name}"] = Case(("replay", name, "--out", "est.csv"))
    cases["replay-good-and-bad"] = Case(("replay", "good.msgpack", "garbage", "--out", "est.csv"))
    cases["replay-out-folder-missing"] = Case(("replay", "good.msgpack", "--out", "no/such/est.csv"))
    cases["replay-out-is-directory"] = Case(("replay", "good.msgpack", "--out", "adir"))
    for name in (*JSON_INPUTS, *BAD_CALIBRATIONS):
        cases[f"replay-calibration-{name}"] = Case(("replay", "good.msgpack", "--out", "est.csv", "--calibration", name))
    for name in (*JSON_INPUTS, *BAD_NETWORKS):
        cases[f"replay-network-{name}"] = Case(("replay", "good.msgpack", "--out", "est.csv", "--network", name))
    cases["replay-store-no-database"] = Case(("replay", "good.msgpack", "--out", "est.csv", "--store"))
    for name in (*JSON_INPUTS, *BAD_MANIFESTS, "good.msgpack"):
        cases[f"calibrate-{name}"] = Case(("calibrate", name, "--out", "cal.json"))
    cases["calibrate-out-folder-missing"] = Case(("calibrate", "manifest_missing_run_file", "--out", "no/such/cal.json"))
    for name in (*JSON_INPUTS, *BAD_NETWORKS, "good.msgpack"):
        cases[f"network-import-{name}"] = Case(("network", "import", name))
    for value in ("abc", "nan", "inf", "-5", "0", "1e9"):
        cases[f"network-import-segment-length-{value}"] = Case(("network", "import", "net_no_features", "--segment-length", value))
    simulate = ("simulate", "--vehicle-class", "mbv1", "--line", "NAJ2", "--from-m", "5000", "--to-m", "6000", "--out", "run.msgpack")
    cases["simulate-no-database"] = Case(simulate)
    cases["simulate-unknown-class"] = Case(("simulate", "--vehicle-class", "tgv", *simulate[3:]))
    cases["simulate-from-m-not-a-number"] = Case((*simulate[:6], "abc", *simulate[7:]))
    for option, value in (("--mu", "-1"), ("--mu", "nan"), ("--speed-kmh", "0"), ("--speed-kmh", "inf"), ("--start", "yesterday"),
                          ("--seed", "x"), ("--mu-profile", "mu.csv"), ("--mu-profile", "mu_huge.csv"), ("--mu-profile", "missing.csv"),
                          ("--mu-profile", "adir"), ("--mu-profile", "garbage"), ("--leaves-at-gel-sites", "-0.5"),
                          ("--slope-factor", "nan"), ("--slope-exponent", "nan"), ("--slope-exponent", "-1"), ("--slope-exponent", "inf"),
                          ("--vehicle-id", "a/b"), ("--fleet", "*"), ("--out", "no/such/run.msgpack")):
        cases[f"simulate-{option.strip('-')}-{value.replace('/', '_')}"] = Case((*simulate, option, value))
    for name in ("missing.json", "adir", "empty", "garbage", "json_list"):
        cases[f"serve-config-{name}"] = Case(("serve", "--config", name))
        cases[f"ingest-config-{name}"] = Case(("ingest", "--config", name))
        cases[f"router-config-{name}"] = Case(("router", "--config", name))
        cases[f"fleet-config-{name}"] = Case(("fleet", "--vehicles", "1", "--config", name))
    for name in ("missing.json", "adir", "garbage", *BAD_NETWORKS):
        cases[f"fleet-network-{name}"] = Case(("fleet", "--vehicles", "1", "--duration", "1", "--network", name))
    for args in (("--vehicles", "0"), ("--vehicles", "-3"), ("--vehicles", "x"), ("--vehicles", "1", "--duration", "-1"),
                 ("--vehicles", "1", "--duration", "nan"), ("--vehicles", "1", "--connect", "not an endpoint"),
                 ("--vehicles", "1", "--fleet", "a/b")):
        cases[f"fleet-{'_'.join(a.strip('-') for a in args)}"] = Case(("fleet", *args))
    for args in (("--port", "70000"), ("--port", "-1"), ("--port", "http"), ("--demo-fleet", "-2"), ("--ingest-workers", "0"),
                 ("--ingest-workers", "65"), ("--ingest-workers", "two")):
        cases[f"serve-{'_'.join(a.strip('-') for a in args)}"] = Case(("serve", *args))
    cases["ingest-bad-key-expr"] = Case(("ingest", "--key-expr", "adhesion/v1/**/**/imu/$*"))
    for args in (("create", "--name", "x", "--scope", "read"), ("create", "--name", "x", "--scope", "bogus"),
                 ("create", "--name", "x", "--scope", "read", "--expires-days", "soon"), ("list",), ("revoke", "nobody"),
                 ("revoke",), ()):
        cases[f"token-{'_'.join(a.strip('-') for a in args) or 'no-action'}"] = Case(("token", *args))
    cases["db-prune-no-database"] = Case(("db", "prune"))
    cases["db-prune-bad-retention"] = Case(("db", "prune", "--dry-run"), {"ADHESION_RAW_RETENTION_DAYS": "forever"})
    cases["db-unknown-action"] = Case(("db", "frobnicate"))
    cases["log-level-unknown"] = Case(("--log-level", "LOUD", "db", "upgrade"))
    zenoh = ("zenoh-config", "--fleet", "f", "--out", "zenoh-out")
    for name, args in (("vehicles-binary-file", ("--vehicles", "garbage")), ("vehicles-empty", ("--vehicles", "")),
                       ("vehicles-bad-id", ("--vehicles", "a b")), ("vehicles-twice", ("--vehicles", "v1,v1")),
                       ("vehicles-bad-range", ("--vehicles", "sim9-sim1")), ("bad-fleet", ("--vehicles", "v1", "--fleet", "a/b")),
                       ("listen-not-tls", ("--vehicles", "v1", "--listen", "nonsense")),
                       ("out-is-a-file", ("--vehicles", "v1", "--out", "good.msgpack")),
                       ("no-tls-files", ("--vehicles", "v1")), ("self-signed-no-host", ("--vehicles", "v1", "--self-signed-tls", ""))):
        cases[f"zenoh-config-{name}"] = Case((*zenoh, *args))
    cases["unknown-command"] = Case(("frobnicate",))
    cases["no-command"] = Case(())
    cases["network-missing-file-argument"] = Case(("network", "import"))
    for url in ("garbage", "mysql://x@y/z", "sqlite:///adir", "sqlite:///no/such/folder/a.db", "postgresql://nobody@127.0.0.1:1/x"):
        cases[f"db-upgrade-url-{url.split(':')[0]}-{len(url)}"] = Case(("db", "upgrade"), {"ADHESION_DATABASE_URL": url})
    for variable, value in (("ADHESION_SEGMENT_LENGTH_M", "abc"), ("ADHESION_TIMEZONE", "Mars/Olympus"),
                            ("ADHESION_LOW_ADHESION_THRESHOLD", "x"), ("ADHESION_CALIBRATION", "garbage"),
                            ("ADHESION_CALIBRATION", "adir"), ("ADHESION_CALIBRATION", "missing.json")):
        cases[f"env-{variable.lower()}-{value.lower().replace('/', '_')}"] = Case(("replay", "good.msgpack", "--out", "est.csv"),
                                                                               {variable: value})
    return cases


CASES = _cases()
#: A database that cannot be opened or reached is not bad input but a failed dependency: exit 1,
#: still one line (``adhesion: error: database: …``). Every other case is refused as bad input: exit 2.
DATABASE_UNREACHABLE = {name for name in CASES if name.startswith("db-upgrade-url-")
                        and CASES[name].env["ADHESION_DATABASE_URL"].split(":")[0] in ("sqlite", "postgresql")}


@pytest.fixture
def in_folder(files: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(files)
    for name in [n for n in os.environ if n.startswith("ADHESION_")]:
        monkeypatch.delenv(name)
    monkeypatch.setenv("ADHESION_DATABASE_URL", f"sqlite:///{files / 'no-database-here.db'}")
    for output in ("est.csv", "cal.json", "run.msgpack", "no-database-here.db"):
        (files / output).unlink(missing_ok=True)  # each case judged on its own
    shutil.rmtree(files / "zenoh-out", ignore_errors=True)
    return files


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_gives_one_line(name: str, in_folder: Path, monkeypatch: pytest.MonkeyPatch,
                                  capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture) -> None:
    case = CASES[name]
    for variable, value in case.env.items():
        monkeypatch.setenv(variable, value)
    caplog.set_level(logging.ERROR)
    status = main(list(case.args))
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    unreachable = name in DATABASE_UNREACHABLE
    assert status == (1 if unreachable else 2), (name, status, out)
    assert len(lines) == 1 and lines[0].startswith("adhesion: error: database: " if unreachable else "adhesion: error: "), (
        name, out.err)
    assert "Traceback" not in out.err + out.out
    assert not [r for r in caplog.records if r.exc_info], [r.getMessage() for r in caplog.records]
    assert not [p.name for p in (in_folder / "est.csv", in_folder / "cal.json", in_folder / "run.msgpack") if p.exists()]


@pytest.mark.parametrize("name", ["replay-truncated", "zenoh-config-vehicles-binary-file"])  # each process costs seconds of imports
def test_bad_input_as_a_real_process(name: str, files: Path) -> None:
    result = run_adhesion(*CASES[name].args, cwd=files, env={"ADHESION_DATABASE_URL": f"sqlite:///{files / 'none.db'}"})
    assert_one_line_error(result)
    assert result.returncode == 2, result
