"""Who may call: bearer tokens and scopes, the rate limit, and one access-log record per API request.

One middleware does the three because they share the caller's identity: a valid token is
limited by its id (wherever it calls from), anything else by client IP, so guessing tokens
is rate limited too.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from urllib.parse import parse_qsl, urlencode

from sqlalchemy.exc import SQLAlchemyError
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from backend.api.security.mode import AuthMode, is_loopback
from backend.api.security.policy import OPEN_PRINCIPAL, SAFE_METHODS, Principal, required_scope
from backend.api.security.rate_limit import RateLimiter, retry_after_header
from backend.api.security.refusals import ApiMetrics, Refusal
from backend.api.security.responses import send_json_error
from backend.storage import tokens_store
from backend.storage.tokens_store import Scope as TokenScope
from backend.storage.tokens_store import TokenStatus

access_log = logging.getLogger("backend.api.access")
REALM = 'Bearer realm="adhesion"'
_STATUS_REFUSAL = {
    TokenStatus.UNKNOWN: Refusal.INVALID_TOKEN,
    TokenStatus.REVOKED: Refusal.REVOKED_TOKEN,
    TokenStatus.EXPIRED: Refusal.EXPIRED_TOKEN,
}


class AccessMiddleware:
    def __init__(self, app: ASGIApp, *, mode: AuthMode, ops_public: bool, token_in_query: bool,
                 limiter: RateLimiter, metrics: ApiMetrics) -> None:
        self.app = app
        self.mode = mode
        self.ops_public = ops_public
        self.token_in_query = token_in_query
        self.limiter = limiter
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        method, path = scope["method"], scope["path"]
        needed = required_scope(method, path, ops_public=self.ops_public or self.mode is AuthMode.OPEN)
        client = _client_host(scope)
        status_holder = {"status": 0}
        principal: Principal | None = None

        async def recording_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                status_holder["status"] = message["status"]
            await send(message)

        try:
            if needed is None and not path.startswith("/api/"):
                scope.setdefault("state", {})["principal"] = OPEN_PRINCIPAL if self.mode is AuthMode.OPEN else None
                await self.app(scope, receive, recording_send)  # the map's files, liveness, public ops: not limited
                return
            try:
                principal, refusal, detail = await self._identify(scope, needed)
            except DatabaseUnavailable:
                self.metrics.database_error()
                await send_json_error(recording_send, 503, "database unavailable: the token could not be checked")
                return
            if await self._rate_limited(principal, client, recording_send):
                return
            if refusal is not None:
                await self._refuse(recording_send, refusal, detail)
                return
            scope.setdefault("state", {})["principal"] = principal
            await self.app(scope, receive, recording_send)
        finally:
            if path.startswith("/api/") or path in ("/readyz", "/metrics"):
                status = status_holder["status"] or 500
                self.metrics.response(status)
                access_log.info("%s %s %d", method, path, status, extra={
                    "method": method, "path": path, "query": _redacted_query(scope), "status": status,
                    "duration_ms": round((time.perf_counter() - started) * 1000, 1), "client": client,
                    "token": principal.name if principal is not None else None,
                })

    async def _identify(self, scope: Scope, needed: TokenScope | None) -> tuple[Principal | None, Refusal | None, str]:
        """The caller, and why it is refused (None: allowed)."""
        if self.mode is AuthMode.OPEN:
            if needed is TokenScope.ADMIN and not _loopback_request(scope):
                return OPEN_PRINCIPAL, Refusal.REMOTE_CHANGE_IN_OPEN_MODE, (
                    "this server runs without tokens (open mode) and takes changes only from localhost; "
                    "set ADHESION_API_AUTH=required and use an admin token")
            return OPEN_PRINCIPAL, None, ""
        secret = _presented_secret(scope, self.token_in_query)
        if secret is None:
            if needed is None:
                return None, None, ""
            return None, Refusal.MISSING_TOKEN, "an API token is required: send 'Authorization: Bearer <token>'"
        verdict = await run_in_threadpool(_verify, scope, secret)
        if verdict.status is not TokenStatus.VALID or verdict.token is None:
            return None, _STATUS_REFUSAL[verdict.status], f"token {verdict.status.value}"
        token = verdict.token
        principal = Principal(token.name, token.scopes, token.id)
        if needed is not None and not principal.has(needed):
            return principal, Refusal.INSUFFICIENT_SCOPE, f"this request needs a token with the {needed.value} scope"
        return principal, None, ""

    async def _rate_limited(self, principal: Principal | None, client: str | None, send: Send) -> bool:
        if principal is not None and principal.token_id is not None:
            key = f"token:{principal.token_id}"
        elif self.mode is AuthMode.OPEN and (client is None or is_loopback(client)):
            return False  # the local demo and local tools are never limited
        else:
            key = f"ip:{client}"
        wait_s = self.limiter.acquire(key)
        if wait_s <= 0:
            return False
        self.metrics.refuse(Refusal.RATE_LIMITED)
        await send_json_error(send, 429, "too many requests: slow down", {"Retry-After": retry_after_header(wait_s)},
                              retry_after_s=round(wait_s, 3))
        return True

    async def _refuse(self, send: Send, refusal: Refusal, detail: str) -> None:
        self.metrics.refuse(refusal)
        if refusal in (Refusal.INSUFFICIENT_SCOPE, Refusal.REMOTE_CHANGE_IN_OPEN_MODE):
            headers = {"WWW-Authenticate": f'{REALM}, error="insufficient_scope"'} if refusal is Refusal.INSUFFICIENT_SCOPE else {}
            await send_json_error(send, 403, detail, headers, reason=refusal.value)
            return
        challenge = REALM if refusal is Refusal.MISSING_TOKEN else f'{REALM}, error="invalid_token"'
        await send_json_error(send, 401, detail, {"WWW-Authenticate": challenge}, reason=refusal.value)


def _verify(scope: Scope, secret: str) -> tokens_store.Verdict:
    state = scope["app"].state
    try:
        with state.session_factory() as session:
            return tokens_store.verify(session, secret, dt.datetime.now(dt.UTC))
    except SQLAlchemyError:
        raise DatabaseUnavailable from None


class DatabaseUnavailable(Exception):
    """The token store could not be read (answered 503 by the app's handler)."""


def _presented_secret(scope: Scope, token_in_query: bool) -> str | None:
    headers = Headers(scope=scope)
    authorization = headers.get("authorization", "")
    scheme, _, credentials = authorization.partition(" ")
    if scheme.lower() == "bearer" and credentials.strip():
        return credentials.strip()
    # EventSource cannot set headers: the token may ride in the URL of an event stream only.
    if token_in_query and scope["method"] == "GET" and "text/event-stream" in headers.get("accept", ""):
        for name, value in parse_qsl(scope.get("query_string", b"").decode("latin-1")):
            if name == "access_token" and value:
                return value
    return None


def _client_host(scope: Scope) -> str | None:
    client = scope.get("client")
    return client[0] if client else None


def _loopback_request(scope: Scope) -> bool:
    """The caller is on this machine and addressed it by a loopback name (no DNS rebinding)."""
    client = _client_host(scope)
    return (client is None or is_loopback(client)) and is_loopback(_host_name(Headers(scope=scope).get("host", "")))


def _host_name(host_header: str) -> str:
    """``[::1]:8000`` → ``::1``; ``localhost:8000`` → ``localhost``."""
    if host_header.startswith("["):
        return host_header[1:].split("]", 1)[0]
    return host_header.rsplit(":", 1)[0] if host_header.count(":") == 1 else host_header


def _redacted_query(scope: Scope) -> str:
    pairs = parse_qsl(scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True)
    return urlencode([(k, "REDACTED" if k == "access_token" else v) for k, v in pairs])
