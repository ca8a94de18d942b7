"""``adhesion fleet --vehicles N [--duration S] [--connect ENDPOINT]``."""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

from backend.cli.errors import CliError
from backend.core.config import Settings
from backend.fleet.backfill.command import check_backfill_args, run_backfill
from backend.fleet.prerecorded import ALL_CHANNELS_LABEL, channel_list, prerecord, replay_fleet
from backend.fleet.publisher import FleetPublisher, PublishLog, make_fleet
from backend.network.files import read_network_file
from backend.transport.zenoh_config import ZenohConfigError, open_fleet_transport
from backend.transport.zenoh_transport import TransportError


def register(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    fleet = commands.add_parser("fleet", help="run N simulated vehicles that publish frames over Zenoh")
    fleet.add_argument("--vehicles", type=int, required=True, metavar="N")
    fleet.add_argument("--duration", type=float, default=None, metavar="S",
                       help="seconds of publishing, counted once the first frames are simulated (default: until stopped)")
    fleet.add_argument("--connect", default=None, metavar="ENDPOINT", help="Zenoh router (default: ADHESION_ZENOH_CONNECT or tcp/127.0.0.1:7447)")
    fleet.add_argument("--network", default=None, metavar="FILE", help="lines to run on (default: the shipped demo network)")
    fleet.add_argument("--fleet", default="demo", help="fleet code in the key expressions")
    fleet.add_argument("--seed", type=int, default=1)
    fleet.add_argument("--prerecorded", action="store_true",
                       help="replay a few runs simulated once (cached) instead of simulating every vehicle live (load tests)")
    fleet.add_argument("--channels", default=None, metavar="LIST",
                       help="--prerecorded: send only these channels (comma-separated, or 'indicators': the 10 every "
                            f"indicator needs in either direction; default {ALL_CHANNELS_LABEL})")
    fleet.add_argument("--publish-log", default=None, metavar="FILE", help="write when each frame was put (.npz, load tests)")
    fleet.add_argument("--config", default=None, metavar="FILE_OR_DIR",
                       help="Zenoh client config, or the clients/ directory of 'adhesion zenoh-config' (one session per vehicle)")
    fleet.add_argument("--backfill", type=int, default=None, metavar="DAYS",
                       help="instead of publishing, write DAYS of history ending yesterday into the database (docs/backfill.md)")
    fleet.add_argument("--library-dir", default=None, metavar="DIR", help="--backfill: where the template library is cached (default ~/.cache/adhesion/backfill)")
    fleet.add_argument("--workers", type=int, default=None, metavar="N", help="--backfill: processes that generate days (default: one per core)")
    fleet.set_defaults(handler=run_fleet)


def run_fleet(args: argparse.Namespace, settings: Settings) -> int:
    if not 1 <= args.vehicles <= 5000:
        raise CliError("--vehicles must be between 1 and 5000")
    if args.duration is not None and args.duration <= 0:
        raise CliError("--duration must be positive")
    if args.channels is not None and not args.prerecorded:
        raise CliError("--channels needs --prerecorded")
    if args.backfill is not None:
        check_backfill_args(args)  # before reading the network: bad input fails at once
    network = args.network or str(resources.files("backend.data").joinpath("demo_network.geojson"))
    lines = read_network_file(network).lines
    try:
        if args.prerecorded:
            vehicles = replay_fleet(prerecord(lines, settings.zone), args.vehicles, fleet=args.fleet, seed=args.seed,
                                    channels=channel_list(args.channels))
        else:
            vehicles = make_fleet(lines, args.vehicles, settings.zone, fleet=args.fleet, seed=args.seed)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.backfill is not None:
        return run_backfill(args, settings, vehicles)
    explicit = [args.connect] if args.connect else (settings.zenoh_connect_endpoints if "zenoh_connect" in settings.model_fields_set else [])
    try:
        transport, endpoints = open_fleet_transport(
            args.config or settings.zenoh_config or None, [(v.fleet, v.vehicle_id) for v in vehicles],
            connect=explicit, default_connect=settings.zenoh_connect_endpoints or ["tcp/127.0.0.1:7447"],
        )
    except (TransportError, ZenohConfigError) as exc:
        raise CliError(str(exc)) from None
    log = PublishLog() if args.publish_log else None
    publisher = FleetPublisher(transport, vehicles, log=log)
    print(f"fleet {args.fleet}: {len(vehicles)} vehicles publishing to {', '.join(endpoints)}", flush=True)
    try:
        published = publisher.run(args.duration)
    except KeyboardInterrupt:
        published = publisher.published
    finally:
        transport.close()
        if log is not None:
            log.save(Path(args.publish_log), vehicles)
    print(f"published {published} frames", flush=True)
    return 0
