"""API tokens: created with a random secret shown once, stored as the secret's SHA-256 only.

A plain (unsalted, fast) hash is enough here: the secret is 256 random bits, so there is nothing
to guess offline that a slow or salted hash would protect; the digest only keeps a copy of the
database from being a list of working tokens. Lookup is by digest, so no secret is ever compared.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import re
import secrets
from dataclasses import dataclass
from enum import StrEnum

from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.storage.models import ApiToken

SECRET_PREFIX = "adh_"
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}$")
# last_used_at is written at most this often per token, not on every request.
LAST_USED_RESOLUTION = dt.timedelta(minutes=1)


class Scope(StrEnum):
    """``read``: every GET of the API. ``admin``: also imports and deletions (implies read)."""

    READ = "read"
    ADMIN = "admin"


def granted(scope: Scope) -> frozenset[Scope]:
    """The scopes a token created with ``scope`` holds (admin implies read)."""
    return frozenset({Scope.READ, Scope.ADMIN}) if scope is Scope.ADMIN else frozenset({Scope.READ})


class TokenError(ValueError):
    """A token that cannot be created or revoked as asked (one line)."""


class TokenStatus(StrEnum):
    VALID = "valid"
    UNKNOWN = "unknown"
    REVOKED = "revoked"
    EXPIRED = "expired"


@dataclass(frozen=True, slots=True)
class TokenInfo:
    """A token as listed: never its secret or its digest."""

    id: int
    name: str
    scopes: frozenset[Scope]
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    revoked_at: dt.datetime | None
    expires_at: dt.datetime | None

    def status(self, now: dt.datetime) -> TokenStatus:
        if self.revoked_at is not None:
            return TokenStatus.REVOKED
        if self.expires_at is not None and _aware(self.expires_at) <= now:
            return TokenStatus.EXPIRED
        return TokenStatus.VALID


@dataclass(frozen=True, slots=True)
class Verdict:
    """What a presented secret is worth: a status, and the token when it is known."""

    status: TokenStatus
    token: TokenInfo | None = None


def digest(secret: str) -> str:
    """Hex SHA-256 of a secret, the only form in which it is stored."""
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def new_secret() -> str:
    return SECRET_PREFIX + secrets.token_urlsafe(32)


def create(session: Session, name: str, scope: Scope, now: dt.datetime, expires_days: float | None = None) -> tuple[TokenInfo, str]:
    """Create a token; returns it and its secret (the only time the secret exists outside a client)."""
    if not NAME_PATTERN.match(name):
        raise TokenError(f"token name must be 1-64 letters, digits or _.@- (starting with a letter or digit), got {name!r}")
    if expires_days is not None and not 0 < expires_days <= 3650:
        raise TokenError(f"expiry must be more than 0 and at most 3650 days, got {expires_days:g}")
    if session.scalar(select(ApiToken.id).where(ApiToken.name == name)) is not None:
        raise TokenError(f"a token named {name!r} exists already (names are never reused, even after revocation)")
    secret = new_secret()
    row = ApiToken(
        name=name, scopes=" ".join(sorted(granted(scope))), secret_sha256=digest(secret), created_at=now,
        expires_at=now + dt.timedelta(days=expires_days) if expires_days is not None else None,
    )
    session.add(row)
    try:
        session.flush()
    except IntegrityError:
        raise TokenError(f"a token named {name!r} exists already") from None
    return _info(row), secret


def list_tokens(session: Session) -> list[TokenInfo]:
    return [_info(row) for row in session.scalars(select(ApiToken).order_by(ApiToken.created_at, ApiToken.id))]


def revoke(session: Session, name: str, now: dt.datetime) -> TokenInfo:
    """Revoke the token called ``name`` (revoking twice is harmless; the first time is kept)."""
    row = session.scalar(select(ApiToken).where(ApiToken.name == name))
    if row is None:
        raise TokenError(f"no token named {name!r}")
    if row.revoked_at is None:
        row.revoked_at = now
        session.flush()
    return _info(row)


def active_count(session: Session, now: dt.datetime) -> int:
    """Tokens that would be accepted now."""
    return sum(t.status(now) is TokenStatus.VALID for t in list_tokens(session))


def verify(session: Session, secret: str, now: dt.datetime) -> Verdict:
    """Look a presented secret up by its digest; note its use (at most once a minute)."""
    if not secret.startswith(SECRET_PREFIX) or len(secret) > 128:
        return Verdict(TokenStatus.UNKNOWN)
    row = session.scalar(select(ApiToken).where(ApiToken.secret_sha256 == digest(secret)))
    if row is None:
        return Verdict(TokenStatus.UNKNOWN)
    info = _info(row)
    status = info.status(now)
    if status is TokenStatus.VALID and (row.last_used_at is None or now - _aware(row.last_used_at) >= LAST_USED_RESOLUTION):
        session.execute(update(ApiToken).where(ApiToken.id == row.id).values(last_used_at=now))
        session.commit()
    return Verdict(status, info)


def _info(row: ApiToken) -> TokenInfo:
    scopes = frozenset(Scope(s) for s in row.scopes.split() if s in Scope._value2member_map_)
    return TokenInfo(row.id, row.name, scopes, _aware(row.created_at), _maybe_aware(row.last_used_at),
                     _maybe_aware(row.revoked_at), _maybe_aware(row.expires_at))


def _maybe_aware(when: dt.datetime | None) -> dt.datetime | None:
    return None if when is None else _aware(when)


def _aware(when: dt.datetime) -> dt.datetime:
    """SQLite hands back naive datetimes; they were stored as UTC."""
    return when if when.tzinfo is not None else when.replace(tzinfo=dt.UTC)
