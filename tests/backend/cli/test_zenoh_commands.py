"""``adhesion zenoh-config`` and ``--config`` on router / ingest / fleet, run as an operator would."""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
from pathlib import Path

import pytest
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from backend.cli.main import main
from backend.storage import migrate
from backend.storage.models import Vehicle
from backend.transport.zenoh_config import load_config, read_credentials

from ..ports import free_port
from .runner import ADHESION, assert_one_line_error, run_adhesion

ROOT = Path(__file__).resolve().parents[3]
DEPLOY = ROOT / "deploy" / "zenoh"
#: The command deploy/zenoh/README.md documents for the checked-in router config.
DEPLOY_ARGS = ("--fleet", "demo", "--vehicles", "sim0001-sim0050", "--workers", "ingest", "--listen", "tls/0.0.0.0:7447",
               "--connect", "tls/zenohd:7447", "--self-signed-tls", "localhost,zenohd,127.0.0.1")


@pytest.fixture(scope="module")
def openssl() -> None:
    if shutil.which("openssl") is None:
        reason = "openssl is not installed, so no test CA can be made (and the cryptography package is not in the venv)"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)


def _generate(out: Path, *args: str) -> None:
    """In this process (the command is pure file work): a subprocess per call costs seconds here."""
    assert main(["zenoh-config", "--out", str(out), *args]) == 0


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], *fragments: str) -> None:
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("adhesion: error: "), lines
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_writes_router_credentials_and_clients_and_keeps_passwords(openssl: None, tmp_path: Path) -> None:
    out = tmp_path / "zenoh"
    _generate(out, "--fleet", "chiltern", "--vehicles", "168001-168003", "--self-signed-tls", "localhost")
    users = read_credentials(out / "credentials.txt")
    assert sorted(users) == ["ingest/ingest", "vehicle/chiltern/168001", "vehicle/chiltern/168002", "vehicle/chiltern/168003"]
    assert len(set(users.values())) == 4 and all(len(p) >= 32 for p in users.values())
    clients = sorted(p.name for p in (out / "clients").iterdir())
    assert clients == ["ca.pem", "ingest-ingest.json5", "vehicle-chiltern-168001.json5", "vehicle-chiltern-168002.json5",
                       "vehicle-chiltern-168003.json5"]
    for secret in (out / "credentials.txt", out / "tls" / "server.key", out / "tls" / "ca.key", out / "clients" / clients[1]):
        assert stat.S_IMODE(secret.stat().st_mode) == 0o600, secret
    client = load_config(out / "clients" / "vehicle-chiltern-168002.json5")
    assert users["vehicle/chiltern/168002"] in client.get_json("transport/auth/usrpwd/password")
    # A vehicle added, one removed: the others keep their passwords, the removed one is revoked.
    vehicles = tmp_path / "vehicles.txt"
    vehicles.write_text("# Chiltern 168s\n168001\n168003\n168004  # new\n")
    _generate(out, "--fleet", "chiltern", "--vehicles", str(vehicles))
    again = read_credentials(out / "credentials.txt")
    assert again["vehicle/chiltern/168001"] == users["vehicle/chiltern/168001"]
    assert "vehicle/chiltern/168002" not in again and "vehicle/chiltern/168004" in again
    assert not (out / "clients" / "vehicle-chiltern-168002.json5").exists()
    assert "168002" not in (out / "router.json5").read_text()


@pytest.mark.parametrize(("args", "fragment"), [
    (("--fleet", "chiltern", "--vehicles", "168003-168001"), "low to high"),
    (("--fleet", "chiltern", "--vehicles", "a b"), "does not match"),
    (("--fleet", "_workers", "--vehicles", "1-2"), "must match"),
    (("--fleet", "chiltern", "--vehicles", "1-2", "--listen", "tcp/0.0.0.0:7447"), "TLS only"),
    (("--fleet", "chiltern", "--vehicles", "1-2"), "no TLS files"),
    (("--fleet", "chiltern", "--vehicles", "v1,v2,v1"), "listed twice"),
])
def test_bad_input_is_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path, args: tuple[str, ...], fragment: str) -> None:
    _one_line_error(capsys, ["zenoh-config", "--out", str(tmp_path / "z"), *args], fragment)


def test_checked_in_router_config_is_the_generators_output(openssl: None, tmp_path: Path) -> None:
    out = tmp_path / "zenoh"
    _generate(out, *DEPLOY_ARGS)
    assert (DEPLOY / "router.json5").read_text() == (out / "router.json5").read_text()
    config = load_config(DEPLOY / "router.json5")  # Zenoh accepts every key
    assert json.loads(config.get_json("transport/shared_memory/enabled")) is False  # zenohd too (zenoh_transport.zenoh_config)
    for client in (out / "clients").glob("*.json5"):
        assert json.loads(load_config(client).get_json("transport/shared_memory/enabled")) is False, client.name


def test_bad_config_file_is_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'router', no_such_key: 1 }")
    _one_line_error(capsys, ["router", "--config", str(bad)], "zenoh config", "no_such_key")
    _one_line_error(capsys, ["ingest", "--config", str(tmp_path / "missing.json5")], "no such file")
    _one_line_error(capsys, ["fleet", "--vehicles", "1", "--config", str(tmp_path / "missing.json5")], "no such file")


@pytest.mark.slow  # four processes, each a few seconds to start on a loaded machine
def test_router_ingest_and_fleet_with_credentials(openssl: None, tmp_path: Path) -> None:
    """The secured topology from the command line: frames of authenticated vehicles are stored,
    a fleet without credentials is refused with one line."""
    out = tmp_path / "zenoh"
    _generate(out, "--fleet", "demo", "--vehicles", "sim0001-sim0002", "--self-signed-tls", "localhost")
    port = free_port()
    database = f"sqlite:///{tmp_path / 'adhesion.db'}"
    migrate.upgrade(database)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADHESION_")}
    env.update(ADHESION_DATABASE_URL=database, ADHESION_ZENOH_LISTEN=f"tls/127.0.0.1:{port}",
               ADHESION_ZENOH_CONNECT=f"tls/localhost:{port}")
    router = subprocess.Popen([str(ADHESION), "router", "--config", str(out / "router.json5")], cwd=tmp_path, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ingest = None
    try:
        assert router.stdout is not None and f"tls/127.0.0.1:{port}" in router.stdout.readline()
        ingest = subprocess.Popen([str(ADHESION), "ingest", "--config", str(out / "clients" / "ingest-ingest.json5")],
                                  cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert ingest.stdout is not None and "ingesting" in ingest.stdout.readline()
        fleet = run_adhesion("fleet", "--vehicles", "2", "--duration", "4", "--config", str(out / "clients"), cwd=tmp_path,
                             env={k: env[k] for k in ("ADHESION_DATABASE_URL", "ADHESION_ZENOH_CONNECT")})
        assert fleet.returncode == 0, fleet
        published = int(fleet.stdout.rsplit("published ", 1)[1].split()[0])
        refused = run_adhesion("fleet", "--vehicles", "1", "--duration", "1", cwd=tmp_path,
                               env={"ADHESION_ZENOH_CONNECT": f"tls/localhost:{port}"})
        assert_one_line_error(refused, "cannot open a Zenoh client session")
        ingest.send_signal(signal.SIGTERM)  # stores what is queued before it exits
        assert ingest.wait(timeout=60) == 0
    finally:
        for process in (ingest, router):
            if process is not None:
                if process.poll() is None:
                    process.terminate()
                process.communicate(timeout=30)  # also closes its pipe
    engine = create_engine(database)
    try:
        with Session(engine) as session:
            stored = {v.vehicle_id: v.frames_accepted for v in session.scalars(select(Vehicle))}
    finally:
        engine.dispose()
    print(f"\nstored through the secured router: {stored} of {published} published; refused: 1 fleet without credentials")
    assert published >= 2 and set(stored) == {"sim0001", "sim0002"} and sum(stored.values()) == published, (stored, published)
