"""``adhesion zenoh-config``: a secured Zenoh router config for one fleet (docs/zenoh_security.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from backend.cli.errors import CliError
from backend.core.config import Settings
from backend.transport.zenoh_config import ZenohConfigError, parse_vehicles, write_fleet_config


def register(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    command = commands.add_parser(
        "zenoh-config", help="write a TLS + per-vehicle credentials + access-control router config and the clients' configs",
    )
    command.add_argument("--fleet", required=True, help="fleet code in the key expressions (adhesion/v1/FLEET/...)")
    command.add_argument("--vehicles", required=True, metavar="FILE_OR_RANGE",
                         help="vehicle ids: a file (one a line), a range like sim0001-sim0008, or a comma-separated list")
    command.add_argument("--out", required=True, type=Path, metavar="DIR", help="directory to write (existing passwords are kept)")
    command.add_argument("--workers", default="ingest", metavar="NAMES", help="ingest worker names, comma-separated (default: ingest)")
    command.add_argument("--listen", default="tls/0.0.0.0:7447", metavar="ENDPOINTS", help="router endpoints, comma-separated")
    command.add_argument("--connect", default="tls/localhost:7447", metavar="ENDPOINTS",
                         help="endpoints the clients connect to, comma-separated (the host must be in the router's certificate)")
    command.add_argument("--self-signed-tls", default=None, metavar="HOSTS",
                         help="make a test CA and a router certificate for these host names/addresses, comma-separated, "
                              "when DIR/tls has none (needs openssl)")
    command.set_defaults(handler=run_zenoh_config)


def _split(value: str) -> list[str]:
    return [part.strip() for part in value.split(",") if part.strip()]


def run_zenoh_config(args: argparse.Namespace, settings: Settings) -> int:
    try:
        vehicles = parse_vehicles(args.vehicles)
        written = write_fleet_config(
            args.out, args.fleet, vehicles, workers=_split(args.workers), listen=_split(args.listen), connect=_split(args.connect),
            self_signed_names=_split(args.self_signed_tls) if args.self_signed_tls is not None else None,
        )
    except ZenohConfigError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    print(f"router config: {written.router} (fleet {args.fleet}, {len(vehicles)} vehicles, workers {args.workers})")
    print(f"credentials: {written.credentials} ({len(written.clients)} users, {written.new_credentials} new; keep it secret)")
    print(f"client configs: {written.router.parent / 'clients'} ({len(written.clients)} files + ca.pem; each holds one password)")
    print(f"tls: {written.tls.certificate.parent} (ca.pem, server.pem, server.key)")
    return 0
