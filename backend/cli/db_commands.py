"""``adhesion db upgrade`` and ``adhesion db prune [--dry-run]``."""

from __future__ import annotations

import argparse

from backend.core.config import Settings
from backend.cli.errors import CliError
from backend.storage import migrate
from backend.storage.db import make_engine, session_factory
from backend.storage.retention import prune


def register(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    db = commands.add_parser("db", help="database schema")
    actions = db.add_subparsers(dest="db_command", metavar="ACTION", parser_class=type(db))
    actions.required = True
    upgrade = actions.add_parser("upgrade", help="apply the migrations to the configured database")
    upgrade.add_argument("--revision", default="head", help="target revision (default: head)")
    upgrade.set_defaults(handler=run_upgrade)
    prune = actions.add_parser("prune", help="delete raw estimates and compact the frame ledger past ADHESION_RAW_RETENTION_DAYS")
    prune.add_argument("--dry-run", action="store_true", help="only count what would go")
    prune.set_defaults(handler=run_prune)


def run_upgrade(args: argparse.Namespace, settings: Settings) -> int:
    migrate.upgrade(settings.database_url, args.revision)
    print(f"database at revision {args.revision if args.revision != 'head' else migrate.head_revision()}")
    return 0


def run_prune(args: argparse.Namespace, settings: Settings) -> int:
    engine = make_engine(settings.database_url)
    try:
        if migrate.current_revision(engine) != migrate.head_revision():
            raise CliError("database schema is not at the head: run 'adhesion db upgrade' first")
        report = prune(session_factory(engine), raw_retention_days=settings.raw_retention_days, dry_run=args.dry_run)
    finally:
        engine.dispose()
    verb = ("would delete", "would fold") if report.dry_run else ("deleted", "folded")
    print(f"older than {report.cutoff.isoformat(timespec='seconds')} ({settings.raw_retention_days} days): "
          f"{verb[0]} {report.estimates_deleted} estimates"
          + (f" and {report.partitions_dropped} day partitions" if report.partitions_dropped else "")
          + f", {verb[1]} {report.ledger_entries_folded} frame ledger entries into ranges"
          + (f"; {report.partitions_created} day partitions made ready" if report.partitions_created else ""))
    return 0
