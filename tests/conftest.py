"""Shared test fixtures: free loopback ports, the Zenoh hub."""

from __future__ import annotations

import socket

import pytest


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def hub_endpoint() -> str:
    """A loopback endpoint for a router of the test's own."""
    return f"tcp/127.0.0.1:{free_port()}"
