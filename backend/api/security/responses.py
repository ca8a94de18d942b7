"""Refusals as JSON ``{"error": ...}`` straight from ASGI middleware (no route is reached)."""

from __future__ import annotations

import json
from collections.abc import Mapping

from starlette.types import Send


async def send_json_error(send: Send, status: int, message: str, headers: Mapping[str, str] | None = None, **fields: object) -> None:
    body = json.dumps({"error": message, **fields}).encode()
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    raw += [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})
