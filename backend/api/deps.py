"""FastAPI dependencies, all in one place (FastAPI full-stack template style)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from sqlalchemy.orm import Session

from backend.api.security.policy import Principal
from backend.core.config import Settings
from backend.storage.tokens_store import Scope


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    with request.app.state.session_factory() as session:
        yield session


def get_principal(request: Request) -> Principal:
    """The caller the access middleware identified (a token, or anyone in open mode)."""
    principal = getattr(request.state, "principal", None)
    if principal is None:  # only reachable if a route outside /api/ asks for a caller
        raise HTTPException(401, "an API token is required")
    return principal


def require_admin(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
    """A second check on admin routes, beside the middleware's path rule."""
    if not principal.has(Scope.ADMIN):
        raise HTTPException(403, "this request needs a token with the admin scope")
    return principal


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
PrincipalDep = Annotated[Principal, Depends(get_principal)]
AdminDep = Depends(require_admin)
