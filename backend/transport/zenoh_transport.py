"""The Zenoh implementation of :class:`backend.transport.base.Transport`."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from typing import Literal

import zenoh

from backend.transport.base import LivelinessChange, Sample

Mode = Literal["router", "peer", "client"]


class TransportError(RuntimeError):
    """The Zenoh session could not be opened (bad endpoint, port in use, …)."""


def zenoh_config(
    mode: Mode, *, listen: Sequence[str] = (), connect: Sequence[str] = (), base: zenoh.Config | None = None
) -> zenoh.Config:
    """A session config with explicit endpoints, multicast scouting off and shared memory off.

    Scouting is off so that a process only ever talks to the endpoints it was given: tests on
    loopback cannot find each other by accident, and a vehicle never joins a stray router.
    Shared memory is off because Zenoh (1.x) can drop a message it carried that way without a
    trace: when the receiving process is descheduled for more than the watchdog's ~100 ms, the
    chunk is invalidated before it is read, and the sample never reaches the subscriber, even
    with reliable, blocking congestion control (eclipse-zenoh/zenoh#2628; a five-minute load
    test here lost 5 frames in one instant, which fits it, docs/load_test.md). Only sessions on
    one host would use it, and frames of ~12 KiB gain nothing from it over loopback TCP. ``base`` (an operator's file,
    backend/transport/zenoh_config.py: TLS, credentials, access control) is updated in place:
    the mode is the command's, and endpoints given here replace the file's, which are kept when
    none are given; shared memory is off whatever the file says.
    """
    config = base if base is not None else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    if base is None or listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if base is None or connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/shared_memory/enabled", "false")
    return config


def _endpoints(config: zenoh.Config, which: str, mode: Mode) -> list[str]:
    value = json.loads(config.get_json(f"{which}/endpoints"))  # a list, or one list per mode
    return list(value) if isinstance(value, list) else list(value.get(mode, []))


class _Undeclaring:
    """Gives a Zenoh entity (subscriber, token) the interface's ``close``."""

    def __init__(self, entity: zenoh.Subscriber | zenoh.LivelinessToken) -> None:
        self._entity: zenoh.Subscriber | zenoh.LivelinessToken | None = entity

    def close(self) -> None:
        if self._entity is not None:
            self._entity.undeclare()
            self._entity = None


class ZenohTransport:
    """A Zenoh session: frames put reliably with blocking congestion control (wire-format.md)."""

    def __init__(
        self, mode: Mode, *, listen: Sequence[str] = (), connect: Sequence[str] = (), config: zenoh.Config | None = None
    ) -> None:
        try:
            session_config = zenoh_config(mode, listen=listen, connect=connect, base=config)
        except zenoh.ZError as exc:
            raise TransportError(f"bad Zenoh endpoint (listen={list(listen)}, connect={list(connect)}): {exc}") from None
        try:
            self._session = zenoh.open(session_config)
        except zenoh.ZError as exc:
            used = {which: _endpoints(session_config, which, mode) for which in ("listen", "connect")}
            raise TransportError(f"cannot open a Zenoh {mode} session (listen={used['listen']}, connect={used['connect']}): {exc}") from None
        self.mode = mode
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self._closed = False

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            publisher = self._publishers.get(key)
            if publisher is None:
                publisher = self._session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
                )
                self._publishers[key] = publisher
        publisher.put(payload)

    def subscribe(self, key_expr: str, handler: Callable[[Sample], None]) -> _Undeclaring:
        def deliver(sample: zenoh.Sample) -> None:
            handler(Sample(str(sample.key_expr), sample.payload.to_bytes()))

        return _Undeclaring(self._session.declare_subscriber(key_expr, deliver))

    def declare_token(self, key: str) -> _Undeclaring:
        return _Undeclaring(self._session.liveliness().declare_token(key))

    def alive(self, key_expr: str, timeout_s: float = 2.0) -> list[str]:
        replies = self._session.liveliness().get(key_expr, timeout=timeout_s)
        return sorted({str(reply.ok.key_expr) for reply in replies if reply.ok is not None})

    def watch_liveliness(self, key_expr: str, handler: Callable[[LivelinessChange], None]) -> _Undeclaring:
        def deliver(sample: zenoh.Sample) -> None:
            handler(LivelinessChange(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        return _Undeclaring(self._session.liveliness().declare_subscriber(key_expr, deliver, history=True))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            publishers, self._publishers = list(self._publishers.values()), {}
        for publisher in publishers:
            publisher.undeclare()
        self._session.close()
