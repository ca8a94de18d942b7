"""Who may call what: the scope each request needs, decided from its path and method alone.

Deciding by path prefix rather than per route keeps the API closed by default: a router added
under ``/api/`` later is protected without anyone remembering to protect it.
"""

from __future__ import annotations

from dataclasses import dataclass

from backend.storage.tokens_store import Scope

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
API_PREFIX = "/api/"
ADMIN_PREFIXES = ("/api/v1/admin/", "/api/v1/tokens")
OPS_PATHS = frozenset({"/readyz", "/metrics"})
UPLOAD_PATHS = frozenset({"/api/v1/network/import"})


@dataclass(frozen=True, slots=True)
class Principal:
    """Who is calling: a token (by name) or, in open mode, anyone."""

    name: str
    scopes: frozenset[Scope]
    token_id: int | None = None

    def has(self, scope: Scope) -> bool:
        return scope in self.scopes


OPEN_PRINCIPAL = Principal("open", frozenset(Scope))


def required_scope(method: str, path: str, *, ops_public: bool) -> Scope | None:
    """The scope a request needs; None: no token at all (liveness, the map's files, the docs)."""
    if path in OPS_PATHS:
        return None if ops_public else Scope.READ
    if not path.startswith(API_PREFIX):
        return None
    if path.startswith(ADMIN_PREFIXES) or method.upper() not in SAFE_METHODS:
        return Scope.ADMIN
    return Scope.READ


def body_limit(path: str, *, max_body_bytes: int, max_upload_bytes: int) -> int:
    """Largest body accepted on ``path`` (bytes)."""
    return max_upload_bytes if path in UPLOAD_PATHS else max_body_bytes
