"""Entry point: parses the command line and turns every expected failure into one readable line."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from pydantic import ValidationError
from sqlalchemy.exc import SQLAlchemyError

from backend.cli import db_commands, estimate_commands, fleet_commands, network_commands, serve_commands, simulate_commands
from backend.cli import token_commands
from backend.cli import zenoh_commands
from backend.cli.errors import CliError
from backend.core.config import Settings
from backend.core.logging import configure_logging
from backend.network.files import NetworkFileError
from backend.storage.db import DatabaseUrlError

COMMAND_GROUPS = (db_commands, network_commands, serve_commands, simulate_commands, estimate_commands, fleet_commands)
COMMAND_GROUPS += (token_commands,)
COMMAND_GROUPS += (zenoh_commands,)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not argparse's usage block
        raise CliError(f"{message} (see '{self.prog} --help')")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="adhesion", description="Network adhesion overview: service and tools.")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True
    for group in COMMAND_GROUPS:
        group.register(commands)
    return parser


def load_settings() -> Settings:
    try:
        return Settings()
    except ValidationError as exc:
        first = exc.errors()[0]
        name = "ADHESION_" + "_".join(str(part) for part in first["loc"]).upper()
        raise CliError(f"bad setting {name}: {first['msg']}") from None


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        settings = load_settings()
        configure_logging(args.log_level, settings.log_format)
        return int(args.handler(args, settings) or 0)
    except (CliError, NetworkFileError, DatabaseUrlError) as exc:
        print(f"adhesion: error: {exc}", file=sys.stderr)
        return 2
    except SQLAlchemyError as exc:
        detail = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        print(f"adhesion: error: database: {detail}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # a bug: still one line, the traceback on request
        if os.environ.get("ADHESION_DEBUG"):
            raise
        print(f"adhesion: internal error: {type(exc).__name__}: {exc} (ADHESION_DEBUG=1 shows the traceback)", file=sys.stderr)
        return 1
