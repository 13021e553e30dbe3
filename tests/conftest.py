"""Shared fixtures: free loopback ports and real Zenoh sessions on loopback."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
import zenoh

from dmpd.bus.session import client_config, daemon_config
from dmpd.config import ZenohConfig


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (bind to 0, read, close)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def zenoh_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def zenoh_pair(zenoh_endpoint: str) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A listening peer session (as the daemon has) and a client session connected to it."""
    peer = zenoh.open(daemon_config(ZenohConfig(listen=(zenoh_endpoint,))))
    client = zenoh.open(client_config((zenoh_endpoint,)))
    try:
        yield peer, client
    finally:
        client.close()
        peer.close()
