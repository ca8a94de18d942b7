"""Zenoh config files: load an operator's file, and write a secured one for a fleet.

A secured router (docs/zenoh_security.md) listens on TLS only, admits a session only with a
user name and password from its credentials file, and applies access control with default
deny: vehicle ``V`` of fleet ``F`` may put on ``adhesion/v1/F/V/**`` and declare the liveliness
token ``adhesion/v1/F/V/alive``, nothing else; ingest workers may subscribe to (and receive)
``adhesion/v1/**`` and its liveliness tokens and declare their shard-group tokens under
``adhesion/v1/_workers/**``. Nobody else may publish.

Paths inside a file loaded here (certificates, the credentials file) are taken relative to the
file's own directory, so one file works from any working directory; zenohd takes them relative
to its working directory, which deploy/zenoh/README.md sets to the same directory.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from backend.codec import ID_PATTERN, is_valid_id, parse_alive_key, parse_frame_key
from backend.transport.base import LivelinessChange, Sample, Subscription, Token, Transport
from backend.transport.zenoh_transport import Mode, ZenohTransport

#: Config keys that hold file paths (resolved against the config file's directory).
PATH_KEYS = (
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
)

ROUTER_FILE = "router.json5"
CREDENTIALS_FILE = "credentials.txt"
TLS_DIR = "tls"
CLIENTS_DIR = "clients"
MAX_VEHICLES = 5000
#: Where ingest workers declare their shard-group tokens (backend/transport/sharded.py).
WORKERS_PREFIX = "adhesion/v1/_workers"
#: Fleet codes that would collide with the workers' key space.
RESERVED_FLEETS = frozenset({"_workers"})


class ZenohConfigError(ValueError):
    """A Zenoh config file or a fleet description is unusable (one readable line)."""


# -- loading --------------------------------------------------------------------------------


def load_config(path: str | Path) -> zenoh.Config:
    """Read a json5 config file, with its relative paths made absolute against its directory.

    Raises
    ------
    ZenohConfigError
        The file is missing, not json5, or has keys Zenoh does not know.
    """
    file = Path(path)
    if not file.is_file():
        raise ZenohConfigError(f"zenoh config {file}: no such file")
    try:
        config = zenoh.Config.from_file(str(file))
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"zenoh config {file}: {_first_line(exc)}") from None
    base = file.resolve().parent
    for key in PATH_KEYS:
        value = json.loads(config.get_json(key))
        if isinstance(value, str) and value and not Path(value).is_absolute():
            config.insert_json5(key, json.dumps(str(base / value)))
    return config


def file_endpoints(config: zenoh.Config, which: str, mode: Mode) -> list[str]:
    """The ``listen`` or ``connect`` endpoints the file sets for ``mode`` ([] when it sets none)."""
    value = json.loads(config.get_json(f"{which}/endpoints"))
    if value == json.loads(zenoh.Config().get_json(f"{which}/endpoints")):
        return []  # Zenoh's own default (e.g. tcp/[::]:7447 for a router), not the operator's
    return list(value) if isinstance(value, list) else list(value.get(mode, []))


def pick_endpoints(explicit: Sequence[str], config: zenoh.Config | None, which: str, mode: Mode,
                   default: Sequence[str] = ()) -> list[str]:
    """Endpoints given explicitly (option, environment) win, then the config file's, then ``default``."""
    if explicit:
        return list(explicit)
    from_file = file_endpoints(config, which, mode) if config is not None else []
    return from_file or list(default)


@dataclass(frozen=True)
class SessionSpec:
    """A session to open: the command's mode, its endpoints, and the operator's config file (if any)."""

    mode: Mode
    listen: list[str]
    connect: list[str]
    config_file: str | None = None

    def open(self) -> ZenohTransport:
        """Open it; :class:`ZenohConfigError` for a bad file, :class:`TransportError` for a refused session."""
        config = load_config(self.config_file) if self.config_file else None
        return ZenohTransport(self.mode, listen=self.listen, connect=self.connect, config=config)


def session_spec(mode: Mode, *, config_file: str | None, listen: Sequence[str] = (), connect: Sequence[str] = (),
                 default_listen: Sequence[str] = (), default_connect: Sequence[str] = ()) -> SessionSpec:
    """Merge explicit endpoints, the config file's and the defaults (explicit > file > default)."""
    config = load_config(config_file) if config_file else None
    return SessionSpec(mode, pick_endpoints(listen, config, "listen", mode, default_listen),
                       pick_endpoints(connect, config, "connect", mode, default_connect), config_file or None)


class PerVehicleTransport:
    """Publishes each vehicle's frames and token through its own session, with its own credentials.

    For ``adhesion fleet --config CLIENTS_DIR`` against a secured router, where one session may
    publish for one vehicle only. It only publishes: subscribing is the ingest's business.
    """

    def __init__(self, clients_dir: Path, fleet: str, vehicle_ids: Sequence[str], *, connect: Sequence[str] = ()) -> None:
        self._sessions: dict[tuple[str, str], ZenohTransport] = {}
        try:
            for vehicle_id in vehicle_ids:
                path = clients_dir / (vehicle_username(fleet, vehicle_id).replace("/", "-") + ".json5")
                spec = session_spec("client", config_file=str(path), connect=connect)
                self._sessions[(fleet, vehicle_id)] = spec.open()
        except BaseException:
            self.close()
            raise

    def _session(self, key: str, parse: Callable[[str], tuple[str, str] | None]) -> ZenohTransport:
        vehicle = parse(key)
        if vehicle is None or vehicle not in self._sessions:
            raise KeyError(f"no session of this fleet may publish on {key}")
        return self._sessions[vehicle]

    def publish(self, key: str, payload: bytes) -> None:
        self._session(key, parse_frame_key).publish(key, payload)

    def declare_token(self, key: str) -> Token:
        return self._session(key, parse_alive_key).declare_token(key)

    def subscribe(self, key_expr: str, handler: Callable[[Sample], None]) -> Subscription:
        raise NotImplementedError("a fleet's vehicle sessions only publish")

    def alive(self, key_expr: str) -> list[str]:
        raise NotImplementedError("a fleet's vehicle sessions only publish")

    def watch_liveliness(self, key_expr: str, handler: Callable[[LivelinessChange], None]) -> Subscription:
        raise NotImplementedError("a fleet's vehicle sessions only publish")

    def close(self) -> None:
        sessions, self._sessions = list(self._sessions.values()), {}
        for session in sessions:
            session.close()


def open_fleet_transport(config: str | None, vehicles: Sequence[tuple[str, str]], *, connect: Sequence[str] = (),
                         default_connect: Sequence[str] = ()) -> tuple[Transport, list[str]]:
    """The transport of ``adhesion fleet`` and the routers it talks to.

    ``config`` is a client config file (one session for every vehicle), a directory of
    per-vehicle client configs from :func:`write_fleet_config` (one session per vehicle), or None.
    """
    if config is not None and Path(config).is_dir():
        fleets = {fleet for fleet, _ in vehicles}
        if len(fleets) != 1:
            raise ZenohConfigError("per-vehicle sessions need the vehicles of one fleet")
        first = Path(config) / (vehicle_username(*vehicles[0]).replace("/", "-") + ".json5")
        endpoints = session_spec("client", config_file=str(first), connect=connect, default_connect=default_connect).connect
        return PerVehicleTransport(Path(config), fleets.pop(), [v for _, v in vehicles], connect=endpoints), endpoints
    spec = session_spec("client", config_file=config, connect=connect, default_connect=default_connect)
    return spec.open(), spec.connect


# -- a fleet's secured config ---------------------------------------------------------------


def vehicle_username(fleet: str, vehicle_id: str) -> str:
    """The user name of a vehicle's session ('/' appears in no fleet code or vehicle id)."""
    return f"vehicle/{fleet}/{vehicle_id}"


def worker_username(name: str) -> str:
    return f"ingest/{name}"


def parse_vehicles(spec: str) -> list[str]:
    """Vehicle ids from a file (one a line, ``#`` comments), a range or a comma-separated list.

    A range is ``PREFIXnnn-PREFIXmmm`` with the same prefix and number width, e.g.
    ``sim0001-sim0008`` (the simulated fleet's ids) or ``168001-168020``.
    """
    path = Path(spec)
    if path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise ZenohConfigError(f"--vehicles {spec}: not a UTF-8 text file of vehicle ids") from None
        items = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    elif "," in spec:
        items = [part.strip() for part in spec.split(",")]
    else:
        items = _expand_range(spec.strip())
    ids = [item for item in items if item]
    if not ids:
        raise ZenohConfigError(f"--vehicles {spec!r}: no vehicle ids")
    for vehicle_id in ids:
        if not is_valid_id(vehicle_id):
            raise ZenohConfigError(f"vehicle id {vehicle_id!r} does not match {ID_PATTERN}")
    duplicates = sorted(v for v in set(ids) if ids.count(v) > 1) if len(set(ids)) != len(ids) else []
    if duplicates:
        raise ZenohConfigError(f"vehicle ids listed twice: {', '.join(duplicates[:5])}")
    if len(ids) > MAX_VEHICLES:
        raise ZenohConfigError(f"{len(ids)} vehicles: at most {MAX_VEHICLES} per router config")
    return ids


def _expand_range(spec: str) -> list[str]:
    match = re.fullmatch(r"([A-Za-z_.]*)(\d+)-([A-Za-z_.]*)(\d+)", spec)
    if match is None:
        return [spec]
    prefix, low, prefix2, high = match.groups()
    if prefix != prefix2 or len(low) != len(high) or int(low) > int(high):
        raise ZenohConfigError(f"range {spec!r}: write PREFIXnnn-PREFIXmmm with one prefix, equal widths, low to high")
    if int(high) - int(low) >= MAX_VEHICLES:
        raise ZenohConfigError(f"range {spec!r}: at most {MAX_VEHICLES} vehicles per router config")
    return [f"{prefix}{n:0{len(low)}d}" for n in range(int(low), int(high) + 1)]


def access_control(fleet: str, vehicles: Sequence[str], workers: Sequence[str]) -> dict[str, Any]:
    """The ``access_control`` section: default deny, one put + token rule pair per vehicle.

    Flows are the router's: ``ingress`` is what a session sends to the router, ``egress`` what
    the router forwards to it. A vehicle's rules are keyed by its own key prefix, so a vehicle
    with valid credentials that puts under another vehicle's key is dropped at the router.
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for vehicle_id in vehicles:
        prefix = f"adhesion/v1/{fleet}/{vehicle_id}"
        name = f"{fleet}/{vehicle_id}"
        rules.append(_rule(f"frames {name}", ["ingress"], ["put"], [f"{prefix}/**"]))
        rules.append(_rule(f"alive {name}", ["ingress"], ["liveliness_token"], [f"{prefix}/alive"]))
        subjects.append({"id": f"vehicle {name}", "usernames": [vehicle_username(fleet, vehicle_id)]})
        policies.append({"id": f"vehicle {name}", "rules": [f"frames {name}", f"alive {name}", "vehicles see subscribers"],
                         "subjects": [f"vehicle {name}"]})
    # A client drops a put locally once the router has told it that nobody subscribes, so a
    # vehicle must be told of the workers' subscriptions (``adhesion/v1/**/imu``: a rule matches a
    # declaration only when it includes the declared key expression, hence ``adhesion/v1/**``).
    # It learns that someone subscribes, never any data.
    rules.append(_rule("vehicles see subscribers", ["egress"], ["declare_subscriber"], ["adhesion/v1/**"]))
    if workers:
        rules += [
            _rule("workers subscribe", ["ingress"], ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
                  ["adhesion/v1/**"]),
            _rule("workers receive", ["egress"], ["put", "liveliness_token", "reply"], ["adhesion/v1/**"]),
            _rule("workers shard tokens", ["ingress"], ["liveliness_token"], [f"{WORKERS_PREFIX}/**"]),
        ]
        subjects.append({"id": "ingest workers", "usernames": [worker_username(w) for w in workers]})
        policies.append({"id": "ingest workers", "rules": ["workers subscribe", "workers receive", "workers shard tokens"],
                         "subjects": ["ingest workers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _rule(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": key_exprs}


def router_config(fleet: str, vehicles: Sequence[str], workers: Sequence[str], listen: Sequence[str]) -> dict[str, Any]:
    """A router: TLS only, credentials from ``credentials.txt``, the fleet's access control, no shared memory."""
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {"listen_certificate": f"{TLS_DIR}/server.pem", "listen_private_key": f"{TLS_DIR}/server.key"},
            },
            "auth": {"usrpwd": {"dictionary_file": CREDENTIALS_FILE}},
            "shared_memory": {"enabled": False},  # it can lose messages unseen (zenoh_transport.zenoh_config)
        },
        "access_control": access_control(fleet, vehicles, workers),
    }


def client_config(username: str, password: str, connect: Sequence[str]) -> dict[str, Any]:
    """A client (vehicle or ingest worker) that trusts only ``ca.pem`` beside its config file."""
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": {"root_ca_certificate": "ca.pem", "verify_name_on_connect": True}},
            "auth": {"usrpwd": {"user": username, "password": password}},
            "shared_memory": {"enabled": False},
        },
    }


def read_credentials(path: Path) -> dict[str, str]:
    """``user:password`` lines of a credentials (dictionary) file."""
    if not path.is_file():
        return {}
    pairs = (line.split(":", 1) for line in path.read_text(encoding="utf-8").splitlines() if ":" in line)
    return {user: password for user, password in pairs}


@dataclass(frozen=True)
class TlsFiles:
    """A CA certificate and the router's certificate and key, all PEM."""

    ca: Path
    certificate: Path
    private_key: Path


def make_test_pki(directory: Path, names: Sequence[str], *, days: int = 825, ca_name: str = "adhesion zenoh CA") -> TlsFiles:
    """A self-signed CA and a router certificate for ``names`` (DNS names or IP addresses), by openssl.

    For tests and trials; production routers use the operator's own CA.
    """
    openssl = shutil.which("openssl")
    if openssl is None:
        raise ZenohConfigError("openssl is not installed: put ca.pem, server.pem and server.key in the tls directory yourself")
    if not names:
        raise ZenohConfigError("the router certificate needs at least one host name")
    directory.mkdir(parents=True, exist_ok=True)
    files = TlsFiles(directory / "ca.pem", directory / "server.pem", directory / "server.key")
    alt_names = ",".join(f"IP:{n}" if re.fullmatch(r"[\d.]+|[0-9a-fA-F:]+:[0-9a-fA-F:]*", n) else f"DNS:{n}" for n in names)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        (work / "server.ext").write_text(
            f"subjectAltName={alt_names}\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n"
        )
        _openssl(openssl, "req", "-x509", *ec, "-keyout", str(directory / "ca.key"), "-out", str(files.ca),
                 "-days", str(days), "-subj", f"/CN={ca_name}")
        _openssl(openssl, "req", *ec, "-keyout", str(files.private_key), "-out", str(work / "server.csr"), "-subj", f"/CN={names[0]}")
        _openssl(openssl, "x509", "-req", "-in", str(work / "server.csr"), "-CA", str(files.ca), "-CAkey", str(directory / "ca.key"),
                 "-CAcreateserial", "-CAserial", str(work / "ca.srl"), "-out", str(files.certificate), "-days", str(days),
                 "-extfile", str(work / "server.ext"))
    for secret in (directory / "ca.key", files.private_key):
        secret.chmod(0o600)
    return files


def _openssl(openssl: str, *args: str) -> None:
    done = subprocess.run([openssl, *args], capture_output=True, text=True, check=False, timeout=60)
    if done.returncode != 0:
        raise ZenohConfigError(f"openssl {args[0]} failed: {_first_line(done.stderr or done.stdout)}")


@dataclass(frozen=True)
class FleetConfig:
    """What :func:`write_fleet_config` wrote."""

    router: Path
    credentials: Path
    clients: dict[str, Path]  # user name -> client config file
    tls: TlsFiles
    new_credentials: int


def write_fleet_config(out: Path, fleet: str, vehicles: Sequence[str], *, workers: Sequence[str] = ("ingest",),
                       listen: Sequence[str] = ("tls/0.0.0.0:7447",), connect: Sequence[str] = ("tls/localhost:7447",),
                       self_signed_names: Sequence[str] | None = None) -> FleetConfig:
    """Write ``router.json5``, ``credentials.txt`` and ``clients/*.json5`` (+ ``clients/ca.pem``) under ``out``.

    Passwords already in ``credentials.txt`` are kept for the users still listed (deployed
    vehicles keep working); users no longer listed are dropped (revoked). The router's TLS files
    are ``out/tls/{ca.pem,server.pem,server.key}``: kept when present, else made by openssl when
    ``self_signed_names`` is given.
    """
    if not is_valid_id(fleet) or fleet in RESERVED_FLEETS:
        raise ZenohConfigError(f"fleet {fleet!r} must match {ID_PATTERN} and not be one of {sorted(RESERVED_FLEETS)}")
    for worker in workers:
        if not is_valid_id(worker):
            raise ZenohConfigError(f"worker name {worker!r} does not match {ID_PATTERN}")
    for endpoint in (*listen, *connect):
        if not endpoint.startswith("tls/"):
            raise ZenohConfigError(f"endpoint {endpoint!r}: the secured router speaks TLS only (tls/HOST:PORT)")
    out.mkdir(parents=True, exist_ok=True)
    tls_dir = out / TLS_DIR
    tls = TlsFiles(tls_dir / "ca.pem", tls_dir / "server.pem", tls_dir / "server.key")
    if not all(p.is_file() for p in (tls.ca, tls.certificate, tls.private_key)):
        if self_signed_names is None:
            raise ZenohConfigError(f"no TLS files in {tls_dir}: put ca.pem, server.pem and server.key there, "
                                   "or pass --self-signed-tls HOST,... for a test CA")
        tls = make_test_pki(tls_dir, self_signed_names)
    users = [vehicle_username(fleet, v) for v in vehicles] + [worker_username(w) for w in workers]
    known = read_credentials(out / CREDENTIALS_FILE)
    passwords = {user: known.get(user) or secrets.token_urlsafe(24) for user in users}
    credentials = out / CREDENTIALS_FILE
    _write_secret(credentials, "".join(f"{user}:{password}\n" for user, password in passwords.items()))
    router = out / ROUTER_FILE
    write_json5(router, router_config(fleet, vehicles, workers, listen), header=[
        f"Zenoh router for fleet {fleet!r}: TLS, per-vehicle credentials, access control (docs/zenoh_security.md).",
        f"Written by `adhesion zenoh-config --fleet {fleet}`; paths are relative to this file's directory.",
    ])
    clients_dir = out / CLIENTS_DIR
    clients_dir.mkdir(exist_ok=True)
    shutil.copyfile(tls.ca, clients_dir / "ca.pem")
    clients: dict[str, Path] = {}
    for user in users:
        path = clients_dir / (user.replace("/", "-") + ".json5")
        _write_secret(path, _json5_text(client_config(user, passwords[user], connect), header=[
            f"Zenoh client {user!r}: ship with ca.pem; it holds this client's password (keep it secret).",
        ]))
        clients[user] = path
    for stale in set(clients_dir.glob("*.json5")) - set(clients.values()):
        stale.unlink()  # a revoked vehicle's config must not linger
    return FleetConfig(router, credentials, clients, tls, sum(1 for user in users if user not in known))


def write_json5(path: Path, value: dict[str, Any], header: Iterable[str] = ()) -> None:
    path.write_text(_json5_text(value, header), encoding="utf-8")


def _json5_text(value: dict[str, Any], header: Iterable[str] = ()) -> str:
    return "".join(f"// {line}\n" for line in header) + _format(value, 0) + "\n"


def _format(value: Any, indent: int, width: int = 120) -> str:
    """JSON (valid json5) with every value that fits the line on one line: a rule per line."""
    inline = json.dumps(value, separators=(", ", ": "))
    if indent + len(inline) <= width - 30 or not isinstance(value, (dict, list)) or not value:
        return inline
    pad = " " * (indent + 2)
    if isinstance(value, list):
        items = [pad + _format(item, indent + 2, width) for item in value]
        return "[\n" + ",\n".join(items) + "\n" + " " * indent + "]"
    items = [f"{pad}{json.dumps(key)}: {_format(item, indent + 2, width)}" for key, item in value.items()]
    return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"


def _write_secret(path: Path, text: str) -> None:
    """Write a file only its owner can read (created 0600, never world-readable in between)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(text)
    path.chmod(0o600)


def _first_line(error: object) -> str:
    text = str(error).strip()
    first = text.splitlines()[0] if text else type(error).__name__
    return re.sub(r" at /\S+:\d+\.?$", "", first)  # Zenoh appends its Rust source location
