"""``adhesion token create|list|revoke``: API tokens (docs/security.md)."""

from __future__ import annotations

import argparse
import datetime as dt

from backend.cli.errors import CliError
from backend.cli.network_commands import require_migrated
from backend.core.config import Settings
from backend.storage import tokens_store
from backend.storage.db import make_engine, session_factory, transaction
from backend.storage.tokens_store import Scope, TokenError


def register(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    token = commands.add_parser("token", help="API tokens (read: maps and data; admin: also imports and deletions)")
    actions = token.add_subparsers(dest="token_command", metavar="ACTION", parser_class=type(token))
    actions.required = True
    create = actions.add_parser("create", help="create a token and print its secret (shown only this once)")
    create.add_argument("--name", required=True, help="who or what uses it, e.g. timetabling-tool")
    create.add_argument("--scope", required=True, choices=[s.value for s in Scope])
    create.add_argument("--expires-days", type=float, default=None, metavar="D", help="expire after D days (default: never)")
    create.set_defaults(handler=run_create)
    listing = actions.add_parser("list", help="tokens, their scopes and status (never their secrets)")
    listing.set_defaults(handler=run_list)
    revoke = actions.add_parser("revoke", help="revoke a token by name (it is refused from the next request)")
    revoke.add_argument("name")
    revoke.set_defaults(handler=run_revoke)


def run_create(args: argparse.Namespace, settings: Settings) -> int:
    now = dt.datetime.now(dt.UTC)
    info, secret = _in_transaction(settings, lambda s: tokens_store.create(s, args.name, Scope(args.scope), now, args.expires_days))
    expiry = f", expires {info.expires_at:%Y-%m-%d %H:%M} UTC" if info.expires_at else ""
    print(secret)
    print(f"token {info.name!r} created with scopes {' '.join(sorted(info.scopes))}{expiry}; "
          "the secret above is shown only now: send it as 'Authorization: Bearer <secret>'")
    return 0


def run_list(args: argparse.Namespace, settings: Settings) -> int:
    now = dt.datetime.now(dt.UTC)
    tokens = _in_transaction(settings, tokens_store.list_tokens)
    if not tokens:
        print("no tokens (create one with 'adhesion token create --name N --scope read|admin')")
        return 0
    print(f"{'name':<24} {'scopes':<12} {'status':<8} {'created':<16} {'last used':<16} expires")
    for t in tokens:
        print(f"{t.name:<24} {' '.join(sorted(t.scopes)):<12} {t.status(now).value:<8} {_when(t.created_at):<16} "
              f"{_when(t.last_used_at):<16} {_when(t.expires_at)}")
    return 0


def run_revoke(args: argparse.Namespace, settings: Settings) -> int:
    info = _in_transaction(settings, lambda s: tokens_store.revoke(s, args.name, dt.datetime.now(dt.UTC)))
    print(f"token {info.name!r} revoked at {_when(info.revoked_at)} UTC")
    return 0


def _in_transaction(settings: Settings, work):  # type: ignore[no-untyped-def]
    engine = make_engine(settings.database_url)
    try:
        require_migrated(engine)
        with transaction(session_factory(engine)) as session:
            return work(session)
    except TokenError as exc:
        raise CliError(str(exc)) from None
    finally:
        engine.dispose()


def _when(value: dt.datetime | None) -> str:
    if value is None:
        return "-"
    aware = value if value.tzinfo else value.replace(tzinfo=dt.UTC)
    return aware.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M")
