"""Admin routes for tokens: list them (never a secret or digest) and revoke one. Creating a token
stays a command-line act (``adhesion token create``), so no secret ever crosses the API."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path

from backend.api.deps import AdminDep, SessionDep
from backend.api.params import utc_iso
from backend.storage import tokens_store
from backend.storage.tokens_store import TokenError, TokenInfo

router = APIRouter(prefix="/api/v1/tokens", tags=["admin"], dependencies=[AdminDep])


@router.get("", summary="API tokens with their scopes and status (admin)")
def list_tokens(session: SessionDep) -> dict[str, Any]:
    now = dt.datetime.now(dt.UTC)
    return {"tokens": [_public(t, now) for t in tokens_store.list_tokens(session)]}


@router.delete("/{name}", summary="Revoke a token (admin); it is refused from the next request")
def revoke(session: SessionDep, name: Annotated[str, Path(max_length=64)]) -> dict[str, Any]:
    try:
        info = tokens_store.revoke(session, name, dt.datetime.now(dt.UTC))
    except TokenError as exc:
        raise HTTPException(404, str(exc)) from None
    session.commit()
    return _public(info, dt.datetime.now(dt.UTC))


def _public(t: TokenInfo, now: dt.datetime) -> dict[str, Any]:
    return {
        "name": t.name, "scopes": sorted(t.scopes), "status": t.status(now).value, "created_at": utc_iso(t.created_at),
        "last_used_at": utc_iso(t.last_used_at) if t.last_used_at else None,
        "revoked_at": utc_iso(t.revoked_at) if t.revoked_at else None,
        "expires_at": utc_iso(t.expires_at) if t.expires_at else None,
    }
