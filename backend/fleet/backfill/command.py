"""``adhesion fleet --vehicles N --backfill DAYS``: history for the simulated fleet, straight into the database."""

from __future__ import annotations

import argparse
import datetime as dt
import time
from pathlib import Path

from backend.cli.errors import CliError
from backend.cli.network_commands import require_migrated
from backend.core.config import Settings
from backend.fleet.backfill.aggregate import DayBatch
from backend.fleet.backfill.library import LibrarySpec, default_cache_dir, load_or_build
from backend.fleet.backfill.runner import BackfillError, BackfillSummary, backfill, check_network, day_range
from backend.fleet.vehicles import SimulatedVehicle
from backend.storage.db import make_engine, session_factory
from backend.pipeline.calibrations import CalibrationFileError

MAX_DAYS = 400  # passes and hour rollups are kept 400 days (docs/storage.md)


def check_backfill_args(args: argparse.Namespace) -> None:
    if not 1 <= args.backfill <= MAX_DAYS:
        raise CliError(f"--backfill DAYS must be between 1 and {MAX_DAYS} (got {args.backfill})")
    if args.duration is not None or args.prerecorded or args.publish_log:
        raise CliError("--backfill writes history to the database: it does not combine with --duration, --prerecorded or --publish-log")
    if args.workers is not None and not 1 <= args.workers <= 64:
        raise CliError("--workers must be between 1 and 64")


def run_backfill(args: argparse.Namespace, settings: Settings, vehicles: list[SimulatedVehicle]) -> int:
    """Build (or load) the template library, then backfill ``args.backfill`` days ending yesterday."""
    check_backfill_args(args)
    engine = make_engine(settings.database_url)
    try:
        require_migrated(engine)
        try:
            with session_factory(engine)() as session:
                check_network(session, vehicles)  # before the library: a first build takes minutes
        except BackfillError as exc:
            raise CliError(str(exc)) from None
        spec = LibrarySpec()
        cache_dir = Path(args.library_dir) if args.library_dir else default_cache_dir()
        started = time.perf_counter()
        try:
            library, cached = load_or_build(
                spec, cache_dir, tuple(str(p) for p in settings.calibration_paths), workers=args.workers,
                progress=lambda done, total: print(f"templates: {done}/{total} runs simulated and estimated ({time.perf_counter() - started:.0f} s)", flush=True)
                if done == 1 or done % 12 == 0 or done == total else None,
            )
        except CalibrationFileError as exc:
            raise CliError(str(exc)) from None
        except OSError as exc:
            raise CliError(f"template library in {cache_dir}: {exc.strerror or exc}") from None
        print(f"templates: {'cached' if cached else 'built'} in {cache_dir} ({time.perf_counter() - started:.1f} s)", flush=True)
        first, last = day_range(args.backfill, settings.zone)
        total = args.backfill
        try:
            summary = backfill(
                session_factory(engine), vehicles, library, fleet=args.fleet, first_day=first, last_day=last, timezone=settings.timezone,
                low_threshold=settings.low_adhesion_threshold, raw_retention_days=settings.raw_retention_days, seed=args.seed,
                workers=args.workers, progress=lambda day, batch, s: _progress(day, batch, s, total),
            )
        except BackfillError as exc:
            raise CliError(str(exc)) from None
    finally:
        engine.dispose()
    print(summary_line(summary, time.perf_counter() - started), flush=True)
    return 0


def _progress(day: dt.date, batch: DayBatch | None, summary: BackfillSummary, total: int) -> None:
    done = summary.days_written + summary.days_skipped
    if batch is None:
        print(f"{day}: already has data, skipped ({done}/{total})", flush=True)
        return
    raw = batch.estimates["mu"].size if batch.estimates is not None else 0
    print(f"{day}: {batch.passes['n_obs'].size} passes, {raw} per-second estimates ({done}/{total}, {summary.seconds:.0f} s)", flush=True)


def summary_line(s: BackfillSummary, seconds: float) -> str:
    return (
        f"backfilled {s.days_written} days ({s.first_day}…{s.last_day}) for {s.vehicles} vehicles: {s.passes} passes, "
        f"{s.estimates} per-second estimates, {s.hour_rollups} hours in {s.day_rollups} day rollups "
        f"({s.running_sum_rows} running-sum rows rebuilt); "
        f"{s.days_skipped} days skipped (already had data); {seconds:.1f} s"
    )
