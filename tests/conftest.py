"""Shared test fixtures: free loopback ports, the Zenoh hub."""

from __future__ import annotations

import socket
import time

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


def poll(cond, timeout_s: float = 5.0) -> bool:
    """Call ``cond`` every 50 ms until it is true (True) or ``timeout_s`` has passed (False)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def wait_for(cond, timeout_s: float, what: str) -> None:
    """Poll ``cond`` until true; fail naming ``what`` if it never is (a liveness bound only)."""
    if not poll(cond, timeout_s):
        pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def official_message_class(file_descriptor_set: bytes, name: str):
    """The message class the official protobuf library builds from a recording's own schema
    (a serialised ``FileDescriptorSet``), for checking our hand-written codec against it.
    """
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
