"""``adhesion simulate``: one simulated vehicle run over a line of the imported network."""

from __future__ import annotations

import argparse
import datetime as dt
import math
import re
from pathlib import Path

from backend.cli.errors import CliError
from backend.cli.network_commands import require_migrated
from backend.codec import is_valid_id
from backend.core.config import Settings
from backend.simulate.gel_sites import gel_site_patches
from backend.simulate.mu_profile import MU_MAX, MU_MIN, MuProfileError, merge_patches, read_mu_profile
from backend.simulate.recorder import SimulationRequest, simulate_to_files
from backend.simulate.route import RouteError
from backend.storage import network_store
from backend.storage.db import make_engine, session_factory
from estimator.contact.polach import SLOPE_EXPONENT_RANGE
from estimator.vehicles import VEHICLE_CLASSES


def register(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sim = commands.add_parser("simulate", help="simulate one vehicle run to a recording with its ground truth")
    sim.add_argument("--vehicle-class", required=True, help=f"one of: {', '.join(VEHICLE_CLASSES)}")
    sim.add_argument("--line", required=True, help="line_id (ELR) of the imported network")
    sim.add_argument("--from-m", type=float, required=True, help="start chainage (m)")
    sim.add_argument("--to-m", type=float, required=True, help="end chainage (m); below --from-m runs in decreasing chainage")
    sim.add_argument("--speed-kmh", type=float, default=None, help="fixed speed (default: the line speed)")
    sim.add_argument("--mu", type=float, default=0.4, help="μ where the profile says nothing (default 0.4)")
    sim.add_argument("--mu-profile", default=None, metavar="FILE", help="CSV from_m,to_m,mu (chainage ranges)")
    sim.add_argument("--leaves-at-gel-sites", type=float, default=None, metavar="MU",
                     help="also put μ=MU patches (±200 m) at the traction-gel sites of the line met in this direction")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--irregularity", choices=["low", "high"], default="high", help="track quality (German spectra)")
    sim.add_argument("--sensor-grade", choices=["mems", "fog"], default="mems")
    sim.add_argument("--slope-factor", type=float, default=None,
                     help="low-adhesion creep-slope assumption: a constant factor × wet rail below μ 0.30 (default: μ/0.30)")
    sim.add_argument("--slope-exponent", type=float, default=None, metavar="P",
                     help="low-adhesion creep-slope rule (μ/0.30)^P × wet rail, continuous at wet rail; "
                          "1 = the default, 0.5 = mild (exclusive with --slope-factor)")
    sim.add_argument("--fleet", default="sim")
    sim.add_argument("--vehicle-id", default=None, help="default: <class>-<seed>")
    sim.add_argument("--leading-end", choices=["A", "B"], default="A")
    sim.add_argument("--dtype", choices=["f4", "i2"], default="f4", help="sample encoding in the frames")
    sim.add_argument("--start", default=None, help="UTC start time, ISO 8601 (default: now)")
    sim.add_argument("--save-states", action="store_true", help="also write FILE.states.npz (creep forces, moments, positions)")
    sim.add_argument("--out", required=True, metavar="FILE.msgpack", help="recording to write (.msgpack or .msgpack.gz)")
    sim.set_defaults(handler=run_simulate)


def run_simulate(args: argparse.Namespace, settings: Settings) -> int:
    request = _request(args)
    out = Path(args.out)
    if not re.search(r"\.msgpack(\.gz)?$", out.name):
        raise CliError(f"--out must name a .msgpack or .msgpack.gz file (got {out.name})")
    if not out.parent.is_dir():
        raise CliError(f"--out: no such folder {out.parent}")
    engine = make_engine(settings.database_url)
    try:
        require_migrated(engine)
        with session_factory(engine)() as session:
            lines = {line.line_id: line for line in network_store.load_lines(session)}
    finally:
        engine.dispose()
    if args.line not in lines:
        raise CliError(f"line {args.line!r} is not in the network (import it with 'adhesion network import')")
    try:
        result = simulate_to_files(request, lines[args.line], out, save_states=args.save_states)
    except RouteError as exc:
        raise CliError(str(exc)) from None
    print(f"{result.recording}: {result.frames} frames ({result.duration_s:.0f} s); truth in {result.truth_csv.name}, {result.truth_json.name}")
    return 0


def _request(args: argparse.Namespace) -> SimulationRequest:
    if args.vehicle_class not in VEHICLE_CLASSES:
        raise CliError(f"unknown vehicle class {args.vehicle_class!r}; known: {', '.join(VEHICLE_CLASSES)}")
    if not (MU_MIN <= args.mu <= MU_MAX):
        raise CliError(f"--mu must be between {MU_MIN} and {MU_MAX}")
    if args.speed_kmh is not None and not (10.0 <= args.speed_kmh <= 250.0):
        raise CliError("--speed-kmh must be between 10 and 250")
    if args.slope_factor is not None and not (0.0 < args.slope_factor <= 1.0):
        raise CliError("--slope-factor must be in (0, 1]")
    if args.slope_exponent is not None:
        lo, hi = SLOPE_EXPONENT_RANGE
        if not (lo <= args.slope_exponent <= hi):  # (also refuses nan)
            raise CliError(f"--slope-exponent must be between {lo:g} and {hi:g}")
        if args.slope_factor is not None:
            raise CliError("--slope-factor and --slope-exponent are exclusive (a constant factor or a rule in μ, not both)")
    for name in ("from_m", "to_m"):
        if not math.isfinite(getattr(args, name)):
            raise CliError(f"--{name.replace('_', '-')} must be a finite number")
    vehicle_id = args.vehicle_id or f"{args.vehicle_class}-{args.seed}"
    if not (is_valid_id(args.fleet) and is_valid_id(vehicle_id)):
        raise CliError("--fleet and --vehicle-id must be 1-64 characters of A-Z a-z 0-9 _ . -")
    try:
        patches = read_mu_profile(args.mu_profile) if args.mu_profile else ()
    except MuProfileError as exc:
        raise CliError(str(exc)) from None
    if args.leaves_at_gel_sites is not None:
        if not (MU_MIN <= args.leaves_at_gel_sites <= MU_MAX):
            raise CliError(f"--leaves-at-gel-sites must be between {MU_MIN} and {MU_MAX}")
        direction = "increasing" if args.to_m > args.from_m else "decreasing"
        sites = gel_site_patches(args.line, direction, args.leaves_at_gel_sites)
        patches = merge_patches(patches, sites)
    return SimulationRequest(
        vehicle_class=args.vehicle_class, line_id=args.line, from_m=args.from_m, to_m=args.to_m,
        speed_kmh=args.speed_kmh, mu_default=args.mu, mu_patches=patches, seed=args.seed,
        irregularity=args.irregularity, sensor_grade=args.sensor_grade, slope_factor=args.slope_factor,
        slope_exponent=args.slope_exponent,
        fleet=args.fleet, vehicle_id=vehicle_id, leading_end=args.leading_end, dtype=args.dtype,
        start=_start(args.start),
    )


def _start(text: str | None) -> dt.datetime:
    if text is None:
        return dt.datetime.now(dt.UTC).replace(microsecond=0)
    try:
        when = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise CliError(f"--start must be an ISO 8601 time such as 2026-11-02T06:00:00Z (got {text!r})") from None
    return when if when.tzinfo else when.replace(tzinfo=dt.UTC)
