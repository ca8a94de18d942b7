"""Whether the API asks for tokens: ``ADHESION_API_AUTH`` resolved against the address served on."""

from __future__ import annotations

import ipaddress
from enum import StrEnum

from backend.core.config import Settings

LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost"})


class AuthMode(StrEnum):
    OPEN = "open"  # every read is allowed; changes only with a loopback Host header
    REQUIRED = "required"  # every /api request carries a valid token with the needed scope


def is_loopback(host: str | None) -> bool:
    """True for 127.0.0.0/8, ::1 and the loopback names; False for any other address or name."""
    if not host:
        return False
    host = host.strip("[]")
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def resolve_auth_mode(settings: Settings, bind_host: str | None) -> AuthMode:
    """``auto`` is open only when the server binds to a loopback address; ``None`` means an
    in-process app (tests, an embedding program) that no socket exposes, which counts as loopback."""
    if settings.api_auth == "open":
        return AuthMode.OPEN
    if settings.api_auth == "required":
        return AuthMode.REQUIRED
    return AuthMode.OPEN if bind_host is None or is_loopback(bind_host) else AuthMode.REQUIRED
