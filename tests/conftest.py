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


def shared_dir():
    """The project's read-only ``shared/`` folder beside the repository (CI lays a copy there)."""
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    for candidate in (root.parent / "shared", pathlib.Path("/work/shared")):
        if (candidate / "data" / "kfino").is_dir():
            return candidate
    raise FileNotFoundError(f"no shared/ folder beside {root} (the kfino passes live in shared/data/kfino)")


KFINO = shared_dir() / "data" / "kfino"
