"""A secured router (TLS, per-vehicle credentials, access control) in front of the real ingest.

Real Zenoh sessions on loopback, a real SQLite database: an authenticated vehicle's frames are
stored; sessions without valid credentials, or without the CA, are refused at the handshake;
a vehicle with valid credentials that publishes under another vehicle's key is dropped at the
router, so its frames never reach the ingest nor the database. Every test prints what it
counted as refused (``pytest -s`` shows it; docs/zenoh_security.md quotes it).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.codec import Frame, alive_key, encode_frame, frame_key
from backend.ingest.service import IngestService
from backend.storage.models import FrameLedgerEntry, Vehicle
from backend.transport.zenoh_config import (
    WORKERS_PREFIX, client_config, load_config, parse_vehicles, read_credentials, session_spec, vehicle_username, worker_username,
    write_fleet_config, write_json5,
)
from backend.transport.zenoh_transport import TransportError, ZenohTransport

from ..ingest.conftest import sink_on
from ..ports import free_port
from .contract import wait_for

FLEET = "chiltern"
HONEST, OTHER = "168001", "168002"
#: Polling deadline for frames to be stored: the first batch of a process warms the estimators up
#: (seconds on this shared machine); polling returns as soon as the condition holds.
STORED_S = 15.0


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One fleet's generated config (test CA by openssl) for every test of this module."""
    if shutil.which("openssl") is None:
        reason = "openssl is not installed, so no test CA can be made (and the cryptography package is not in the venv)"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    out = tmp_path_factory.mktemp("zenoh")
    write_fleet_config(out, FLEET, [HONEST, OTHER], workers=["w1"], listen=["tls/127.0.0.1:7447"],
                       connect=["tls/localhost:7447"], self_signed_names=["localhost", "127.0.0.1"])
    return out


@dataclass
class Secured:
    """A secured router on a free port, with the real ingest behind it."""

    fleet_dir: Path
    endpoint: str
    service: IngestService
    sessions: sessionmaker[Session]

    def client(self, name: str) -> ZenohTransport:
        """A client opened with one of the generated client configs (``vehicle-chiltern-168001``, ...)."""
        return ZenohTransport("client", connect=[self.endpoint], config=load_config(self.fleet_dir / "clients" / f"{name}.json5"))

    def variant(self, tmp_path: Path, name: str, change: dict) -> ZenohTransport:
        """A client from a changed copy of a generated config (wrong password, no CA, ...)."""
        path = tmp_path / f"{name}.json5"
        config = json.loads((self.fleet_dir / "clients" / "vehicle-chiltern-168001.json5").read_text().split("\n", 1)[1])
        config["transport"]["link"]["tls"]["root_ca_certificate"] = str(self.fleet_dir / "clients" / "ca.pem")
        _merge(config, change)
        write_json5(path, config)
        return ZenohTransport("client", connect=[self.endpoint], config=load_config(path))

    def stored(self) -> dict[str, int]:
        """Frames accepted per vehicle id, from the database."""
        with self.sessions() as session:
            return {v.vehicle_id: v.frames_accepted for v in session.scalars(select(Vehicle))}

    def ledger(self) -> list[tuple[str, str]]:
        with self.sessions() as session:
            return sorted((e.boot_id, str(e.seq)) for e in session.scalars(select(FrameLedgerEntry)))


def _merge(target: dict, change: dict) -> None:
    for key, value in change.items():
        if isinstance(value, dict):
            _merge(target.setdefault(key, {}), value)
        elif value is None:
            target.pop(key, None)
        else:
            target[key] = value


@pytest.fixture(params=["worker", "embedded"])
def secured(request: pytest.FixtureRequest, fleet_dir: Path, sqlite_url: str) -> Iterator[Secured]:
    """``worker``: the ingest is a client of the router with worker credentials (``adhesion ingest``);
    ``embedded``: the ingest runs on the router's own session (``adhesion serve``)."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = ZenohTransport("router", listen=[endpoint], config=load_config(fleet_dir / "router.json5"))
    opened = [router]
    sinks = sink_on(sqlite_url)
    sink, sessions = next(sinks)
    try:
        if request.param == "worker":
            ingest_session = ZenohTransport("client", connect=[endpoint.replace("127.0.0.1", "localhost")],
                                            config=load_config(fleet_dir / "clients" / "ingest-w1.json5"))
            opened.append(ingest_session)
        else:
            ingest_session = router
        service = IngestService(ingest_session, sink, batch_interval_s=0.05)
        service.start()
        if ingest_session is not router:
            # Frames put before the router knows the worker's subscriber are not routed to it: wait
            # for a token the worker declares after subscribing (the same session keeps the order).
            opened.append(ingest_session.declare_token(f"{WORKERS_PREFIX}/test/w1"))  # type: ignore[arg-type]
            assert wait_for(lambda: router.alive(f"{WORKERS_PREFIX}/**") != [], 5.0)
        try:
            yield Secured(fleet_dir, endpoint.replace("127.0.0.1", "localhost"), service, sessions)
        finally:
            service.stop()
    finally:
        for session in reversed(opened):
            session.close()
        next(sinks, None)


def frame(seq: int, vehicle: str, boot_id: str = "boot-a") -> Frame:
    rng = np.random.default_rng(seq)
    channels = ("b1.ay", "b1.wz", "b2.wz", "w1.ay", "w1.wz")
    return Frame(
        fleet=FLEET, vehicle_id=vehicle, vehicle_class="mbv1", boot_id=boot_id, seq=seq,
        t0_ns=time.time_ns() - 60_000_000_000 + seq * 1_000_000_000, rate_hz=200.0, channels=channels,
        samples=rng.normal(0, 0.1, (len(channels), 200)).astype(np.float32), speed_mps=30.0, lat=51.6, lon=-0.55,
    )


def _refused(open_session) -> str | None:  # type: ignore[no-untyped-def]
    """The refusal message if the session was refused; closes it (and returns None) if it opened."""
    try:
        session = open_session()
    except TransportError as exc:
        return str(exc)
    session.close()
    return None


def test_authenticated_vehicle_frames_are_stored(secured: Secured) -> None:
    vehicle = secured.client(f"vehicle-{FLEET}-{HONEST}")
    try:
        token = vehicle.declare_token(alive_key(FLEET, HONEST))
        for seq in range(5):
            vehicle.publish(frame_key(FLEET, HONEST), encode_frame(frame(seq, HONEST)))
        assert wait_for(lambda: secured.service.metrics.frames_accepted == 5, STORED_S), secured.service.metrics.prometheus()
        assert wait_for(lambda: (FLEET, HONEST) in secured.service.liveliness.online(), 5.0)
        assert wait_for(lambda: secured.stored() == {HONEST: 5}, STORED_S), secured.stored()
        token.close()
        assert wait_for(lambda: (FLEET, HONEST) not in secured.service.liveliness.online(), 5.0)
    finally:
        vehicle.close()


def test_unauthenticated_clients_are_refused_and_store_nothing(secured: Secured, tmp_path: Path) -> None:
    password = read_credentials(secured.fleet_dir / "credentials.txt")[vehicle_username(FLEET, HONEST)]
    attempts = {
        "no credentials": lambda: secured.variant(tmp_path, "anonymous", {"transport": {"auth": None}}),
        "wrong password": lambda: secured.variant(tmp_path, "wrong", {"transport": {"auth": {"usrpwd": {"password": password + "x"}}}}),
        "unknown user": lambda: secured.variant(tmp_path, "unknown", {"transport": {"auth": {"usrpwd": {
            "user": vehicle_username(FLEET, "999999"), "password": password}}}}),
        "a vehicle's password for another user": lambda: secured.variant(tmp_path, "swapped", {"transport": {"auth": {"usrpwd": {
            "user": vehicle_username(FLEET, OTHER)}}}}),
    }
    refusals = {name: _refused(attempt) for name, attempt in attempts.items()}
    print(f"\nrefused sessions: {sum(r is not None for r in refusals.values())} of {len(attempts)}: {sorted(refusals)}")
    assert all(refusals.values()), {name: r for name, r in refusals.items() if r is None}
    assert all("cannot open a Zenoh client session" in r for r in refusals.values() if r)
    # The pipeline was listening all along: an honest vehicle's frames still arrive, the refused ones never did.
    honest = secured.client(f"vehicle-{FLEET}-{HONEST}")
    try:
        honest.publish(frame_key(FLEET, HONEST), encode_frame(frame(0, HONEST)))
        assert wait_for(lambda: secured.stored() == {HONEST: 1}, STORED_S), secured.stored()
    finally:
        honest.close()
    assert secured.service.metrics.frames_received == 1
    assert secured.ledger() == [("boot-a", "0")]


def test_vehicle_publishing_under_another_vehicles_key_is_refused(secured: Secured) -> None:
    honest = secured.client(f"vehicle-{FLEET}-{HONEST}")
    spoofer = secured.client(f"vehicle-{FLEET}-{OTHER}")
    snooper = secured.client(f"vehicle-{FLEET}-{OTHER}")  # a second session: its own puts would show up locally
    snooped: list[str] = []
    try:
        spy = snooper.subscribe("adhesion/v1/**", lambda sample: snooped.append(sample.key))
        # Tokens are held: a token that is dropped is undeclared.
        fake_token = spoofer.declare_token(alive_key(FLEET, HONEST))  # pretend the honest vehicle is online
        spoofed = 6
        for seq in range(spoofed):  # valid frames that would be stored if they got through (a boot of their own)
            spoofer.publish(frame_key(FLEET, HONEST), encode_frame(frame(seq, HONEST, boot_id="spoofed")))
        spoofer.publish(frame_key(FLEET, "168003"), encode_frame(frame(0, "168003")))  # a vehicle with no account
        # The spoofer's own frames and token are allowed and travel behind the spoofed ones on the same
        # session: once they are stored, the spoofed ones would have been stored before them.
        own_token = spoofer.declare_token(alive_key(FLEET, OTHER))
        for seq in range(3):
            spoofer.publish(frame_key(FLEET, OTHER), encode_frame(frame(seq, OTHER)))
        for seq in range(4):
            honest.publish(frame_key(FLEET, HONEST), encode_frame(frame(seq, HONEST)))
        assert wait_for(lambda: secured.stored() == {HONEST: 4, OTHER: 3}, STORED_S), secured.stored()
        assert wait_for(lambda: (FLEET, OTHER) in secured.service.liveliness.online(), STORED_S)
        time.sleep(0.2)  # a last look for anything in flight
        assert secured.stored() == {HONEST: 4, OTHER: 3}
        assert ("spoofed", "0") not in secured.ledger() and len(secured.ledger()) == 7
        assert secured.service.metrics.frames_received == 7
        assert (FLEET, HONEST) not in secured.service.liveliness.online()  # the spoofed token was dropped too
        assert snooped == []  # a vehicle may not subscribe: no vehicle's frames reached it
        refused = spoofed + 1
        print(f"\nrefused by access control: {refused} puts under other keys, 1 liveliness token, 1 subscription; "
              f"stored: {secured.stored()}")
        for handle in (spy, fake_token, own_token):
            handle.close()
    finally:
        for session in (snooper, spoofer, honest):
            session.close()


def test_client_without_the_ca_cannot_connect(secured: Secured, tmp_path: Path, fleet_dir: Path) -> None:
    other_ca = tmp_path / "other"
    write_fleet_config(other_ca, FLEET, [HONEST], workers=[], listen=["tls/127.0.0.1:7447"], connect=["tls/localhost:7447"],
                       self_signed_names=["localhost"])
    attempts = {
        "system roots only (no CA)": lambda: secured.variant(tmp_path, "no-ca", {"transport": {"link": {"tls": {"root_ca_certificate": None}}}}),
        "another CA": lambda: secured.variant(tmp_path, "other-ca", {"transport": {"link": {"tls": {
            "root_ca_certificate": str(other_ca / "tls" / "ca.pem")}}}}),
        "plain tcp to the TLS port": lambda: ZenohTransport("client", connect=[secured.endpoint.replace("tls/", "tcp/")]),
    }
    refusals = {name: _refused(attempt) for name, attempt in attempts.items()}
    print(f"\nrefused TLS connections: {sum(r is not None for r in refusals.values())} of {len(attempts)}: {sorted(refusals)}")
    assert all(refusals.values()), {name: r for name, r in refusals.items() if r is None}
    assert secured.stored() == {} and secured.service.metrics.frames_received == 0
    # The same credentials with the right CA do connect.
    assert _refused(lambda: secured.variant(tmp_path, "right-ca", {})) is None


def test_generated_router_config_is_what_zenoh_accepts(fleet_dir: Path) -> None:
    config = load_config(fleet_dir / "router.json5")
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"
    assert json.loads(config.get_json("transport/link/protocols")) == ["tls"]
    subjects = json.loads(config.get_json("access_control/subjects"))
    assert {u for s in subjects for u in s["usernames"]} == {
        vehicle_username(FLEET, HONEST), vehicle_username(FLEET, OTHER), worker_username("w1")}
    assert Path(json.loads(config.get_json("transport/auth/usrpwd/dictionary_file"))).is_absolute()
    client = client_config("u", "p", ["tls/localhost:1"])
    assert client["transport"]["link"]["tls"]["root_ca_certificate"] == "ca.pem"


def test_endpoints_explicit_then_file_then_default(tmp_path: Path) -> None:
    with_endpoints = tmp_path / "with.json5"
    with_endpoints.write_text('{ connect: { endpoints: ["tls/file:1"] }, listen: { endpoints: ["tls/0.0.0.0:2"] } }')
    without = tmp_path / "without.json5"
    without.write_text("{ mode: 'peer' }")
    assert session_spec("client", config_file=str(with_endpoints), connect=["tls/explicit:3"]).connect == ["tls/explicit:3"]
    assert session_spec("client", config_file=str(with_endpoints), default_connect=["tcp/d:4"]).connect == ["tls/file:1"]
    assert session_spec("router", config_file=str(with_endpoints), default_listen=["tcp/d:4"]).listen == ["tls/0.0.0.0:2"]
    # Zenoh's own default (a router on tcp/[::]:7447, every interface) is not taken for the file's.
    assert session_spec("router", config_file=str(without), default_listen=["tcp/127.0.0.1:5"]).listen == ["tcp/127.0.0.1:5"]
    assert session_spec("client", config_file=None, default_connect=["tcp/d:4"]).connect == ["tcp/d:4"]


def test_relative_paths_are_taken_from_the_files_directory(fleet_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # anywhere but the config's directory
    config = load_config(fleet_dir / "clients" / "vehicle-chiltern-168001.json5")
    assert json.loads(config.get_json("transport/link/tls/root_ca_certificate")) == str(fleet_dir.resolve() / "clients" / "ca.pem")


def test_workers_prefix_is_the_shard_groups() -> None:
    from backend.transport.sharded import WORKERS_PREFIX as SHARDED_PREFIX

    assert WORKERS_PREFIX == SHARDED_PREFIX


@pytest.mark.parametrize(("spec", "ids"), [
    ("sim0001-sim0003", ["sim0001", "sim0002", "sim0003"]),
    ("168009-168011", ["168009", "168010", "168011"]),
    ("a-b", ["a-b"]),  # not a range: an id with a dash
    ("x, y ,z", ["x", "y", "z"]),
])
def test_vehicle_lists(spec: str, ids: list[str]) -> None:
    assert parse_vehicles(spec) == ids
