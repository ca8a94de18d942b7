"""The same contract over real Zenoh sessions on loopback: a router and a client."""

import json
from collections.abc import Iterator

import pytest
import zenoh

from backend.transport.zenoh_config import load_config
from backend.transport.zenoh_transport import TransportError, ZenohTransport, zenoh_config

from .contract import check_liveliness, check_publish_subscribe
from ..ports import free_port



@pytest.fixture
def pair() -> Iterator[tuple[ZenohTransport, ZenohTransport]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = ZenohTransport("router", listen=[endpoint])
    client = ZenohTransport("client", connect=[endpoint])
    try:
        yield router, client
    finally:
        client.close()
        router.close()


def test_zenoh_publish_subscribe(pair) -> None:
    check_publish_subscribe(*pair)


def test_zenoh_liveliness(pair) -> None:
    check_liveliness(*pair)


def test_port_in_use_is_a_clear_error() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = ZenohTransport("router", listen=[endpoint])
    try:
        with pytest.raises(TransportError, match="cannot open a Zenoh router session"):
            ZenohTransport("router", listen=[endpoint])
    finally:
        first.close()


def test_sessions_never_use_shared_memory(tmp_path) -> None:
    """Zenoh's shared-memory transport can drop a sample unseen; every session turns it off,
    even when an operator's file turns it on."""
    assert json.loads(zenoh.Config().get_json("transport/shared_memory/enabled")) is True  # Zenoh's own default
    file = tmp_path / "operator.json5"
    file.write_text('{"transport": {"shared_memory": {"enabled": true}}}')
    for base in (None, load_config(file)):
        for mode in ("router", "peer", "client"):
            config = zenoh_config(mode, listen=["tcp/127.0.0.1:0"] if mode == "router" else [], base=base)
            assert json.loads(config.get_json("transport/shared_memory/enabled")) is False, (mode, base)
