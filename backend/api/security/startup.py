"""What ``adhesion serve`` says about access at startup: never silently open to a network."""

from __future__ import annotations

import datetime as dt
import sys

from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError

from backend.api.security.mode import AuthMode, is_loopback
from backend.storage import tokens_store
from backend.storage.db import session_factory


def access_notice(mode: AuthMode, bind_host: str, engine: Engine) -> str:
    """One line for stderr: the mode in force and, when it matters, what to do about it."""
    if mode is AuthMode.OPEN:
        if is_loopback(bind_host):
            return f"adhesion: API open on {bind_host} (loopback only, no tokens; ADHESION_API_AUTH=required asks for them)"
        return (f"adhesion: warning: API OPEN on {bind_host} without tokens because ADHESION_API_AUTH=open: "
                "anyone who can reach it can read every map (changes only from localhost)")
    try:
        with session_factory(engine)() as session:
            active = tokens_store.active_count(session, dt.datetime.now(dt.UTC))
    except SQLAlchemyError:
        active = 0
    if active == 0:
        return (f"adhesion: warning: API on {bind_host} requires tokens and none is active: every API request will be "
                "refused until 'adhesion token create --name N --scope read|admin'")
    return f"adhesion: API on {bind_host} requires tokens ({active} active)"


def announce(mode: AuthMode, bind_host: str, engine: Engine) -> None:
    print(access_notice(mode, bind_host, engine), file=sys.stderr, flush=True)
