"""A weighing-indicator and RFID-reader emulator on a pseudo-terminal or a loopback socket.

``play`` writes a force signal, sample by sample, in any scale protocol of ``frames`` to one port,
and tag reads in a reader's line format (``rfid.format_tag``) to another, in real time or
``speed`` times faster (``math.inf``: as fast as the reader takes them). Ports:

* ``PtyPort()``: a pseudo-terminal pair; readers open ``port.url`` (the slave device path) like a
  real serial port. The pty applies flow control: when the reader falls behind, ``write`` waits.
* ``serve_socket(host, port)``: a TCP server on 127.0.0.1; readers open
  ``socket://127.0.0.1:PORT``. Bytes are sent to every connected client; with no client they are
  dropped, as a device on an unplugged cable loses them.
* a pyserial URL string (a real port on the bench), opened with ``serial.serial_for_url``.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import serial

from services.acquire.frames import FORMATS, Reading, format_frame
from services.acquire.rfid import TAG_STYLES, format_tag

__all__ = ["PlayStats", "PtyPort", "SocketPort", "open_port", "play", "serve_socket"]


class PtyPort:
    """Pseudo-terminal pair: the emulator writes to the master, readers open ``url``.

    The slave end is put in raw mode at once, so that CR and LF written before a reader opens it
    are not translated by the terminal line discipline.
    """

    def __init__(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.url = os.ttyname(self._slave)
        self._closed = False

    def write(self, data: bytes, stop: threading.Event | None = None) -> int:
        """Write all of ``data`` (waiting while the reader is behind) unless ``stop`` is set.

        Returns
        -------
        int
            Bytes written.
        """
        view = memoryview(data)
        done = 0
        while done < len(view):
            if stop is not None and stop.is_set():
                break
            _, writable, _ = select.select([], [self._master], [], 0.1)
            if writable:
                done += os.write(self._master, view[done : done + 4096])
        return done

    def close(self) -> None:
        """Close both ends: a reader sees the device vanish."""
        if not self._closed:
            self._closed = True
            os.close(self._master)
            os.close(self._slave)

    def __enter__(self) -> PtyPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SocketPort:
    """TCP server that sends what is written to every connected client.

    Use ``serve_socket`` to create one.
    """

    def __init__(self, host: str, port: int, send_timeout_s: float = 5.0) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        # Reuse the port at once: a test closes and reopens the server to simulate an unplug.
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((host, port))
        self._listener.listen(4)
        self.host, self.port = self._listener.getsockname()[:2]
        self.url = f"socket://{self.host}:{self.port}"
        self._send_timeout_s = send_timeout_s
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._connected = threading.Condition(self._lock)
        self._closed = False
        self.dropped_bytes = 0
        self._thread = threading.Thread(target=self._accept, name=f"emulator {self.url}")
        self._thread.daemon = True
        self._thread.start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return  # listener closed
            conn.settimeout(self._send_timeout_s)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._connected:
                if self._closed:
                    conn.close()
                    return
                self._clients.append(conn)
                self._connected.notify_all()

    @property
    def n_clients(self) -> int:
        """Clients connected now."""
        with self._lock:
            return len(self._clients)

    def wait_for_client(self, timeout_s: float, n: int = 1) -> bool:
        """Wait until at least ``n`` clients are connected; False on timeout."""
        with self._connected:
            return self._connected.wait_for(lambda: len(self._clients) >= n, timeout_s)

    def write(self, data: bytes, stop: threading.Event | None = None) -> int:
        """Send ``data`` to every client; clients that fail are dropped.

        Returns
        -------
        int
            ``len(data)`` if at least one client got it, else 0 (the bytes are counted in
            ``dropped_bytes``).
        """
        with self._lock:
            clients = list(self._clients)
        sent = False
        for c in clients:
            try:
                c.sendall(data)
                sent = True
            except OSError:
                with self._lock:
                    if c in self._clients:
                        self._clients.remove(c)
                c.close()
        if not sent:
            self.dropped_bytes += len(data)
            return 0
        return len(data)

    def close(self) -> None:
        """Stop listening and disconnect every client."""
        with self._lock:
            self._closed = True
            clients, self._clients = self._clients, []
        # shutdown() wakes the thread blocked in accept() on Linux; close() alone may not.
        with contextlib.suppress(OSError):
            self._listener.shutdown(socket.SHUT_RDWR)
        self._listener.close()
        for c in clients:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            c.close()
        self._thread.join(timeout=2.0)

    def __enter__(self) -> SocketPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve_socket(host: str = "127.0.0.1", port: int = 0, send_timeout_s: float = 5.0) -> SocketPort:
    """Start a loopback TCP server that readers open as ``socket://host:port``.

    Parameters
    ----------
    host : str
        Address to bind; keep 127.0.0.1 unless the bench needs the LAN.
    port : int
        TCP port, 0 for a free one (read it back from ``.port``).
    send_timeout_s : float
        A client that does not read for this long is dropped, s.

    Returns
    -------
    SocketPort
        Running server; ``close()`` it (or use ``with``).
    """
    return SocketPort(host, port, send_timeout_s)


def open_port(spec: str) -> PtyPort | SocketPort | str:
    """Make an emulator port from a command-line style spec.

    Parameters
    ----------
    spec : str
        ``pty`` (a new pseudo-terminal; print its ``.url`` for the reader), ``tcp:PORT`` (a
        loopback server, ``tcp:0`` for a free port), or any other string: a pyserial URL of a
        real port that ``play`` opens itself.

    Returns
    -------
    PtyPort, SocketPort or str
        What ``play`` takes as ``scale_port`` / ``rfid_port``.

    Raises
    ------
    ValueError
        ``tcp:`` followed by something other than a port number in [0, 65535].
    """
    if spec == "pty":
        return PtyPort()
    if spec.startswith("tcp:"):
        text = spec[4:]
        if not text.isdigit() or int(text) > 65535:
            raise ValueError(f"expected tcp:PORT with PORT in [0, 65535], got {spec!r}")
        return serve_socket("127.0.0.1", int(text))
    return spec


class _SerialWriter:
    def __init__(self, url: str, baudrate: int) -> None:
        self._port = serial.serial_for_url(url, baudrate=baudrate, write_timeout=5.0)

    def write(self, data: bytes, stop: threading.Event | None = None) -> int:
        return self._port.write(data) or 0

    def close(self) -> None:
        self._port.close()


@dataclass(frozen=True)
class PlayStats:
    """What ``play`` wrote.

    Attributes
    ----------
    n_samples : int
        Scale frames written.
    n_tags : int
        Tag lines written.
    scale_bytes : int
        Bytes written to the scale port.
    rfid_bytes : int
        Bytes written to the RFID port.
    elapsed_s : float
        Wall time taken, s.
    stopped : bool
        True when ``stop_event`` ended the play early.
    """

    n_samples: int
    n_tags: int
    scale_bytes: int
    rfid_bytes: int
    elapsed_s: float
    stopped: bool


def _writer(port: Any, baudrate: int) -> tuple[Any, bool]:
    if port is None:
        return None, False
    if isinstance(port, str):
        return _SerialWriter(port, baudrate), True
    if not hasattr(port, "write"):
        raise ValueError(f"port must be a URL string or have write(bytes), got {port!r}")
    return port, False


def _write(port: Any, data: bytes, stop: threading.Event) -> int:
    if isinstance(port, PtyPort | SocketPort | _SerialWriter):
        return port.write(data, stop)
    n = port.write(data)
    return len(data) if n is None else n


def play(
    force_kg: np.ndarray,
    rate_hz: float,
    tag_t_s: np.ndarray | Sequence[float],
    tag_ids: Sequence[str],
    scale_port: Any,
    rfid_port: Any,
    fmt: str,
    speed: float = 1.0,
    stop_event: threading.Event | None = None,
    *,
    tag_style: str = "iso",
    motion_kg: float = 5.0,
    capacity_kg: float = 3000.0,
    baudrate: int = 9600,
    block_s: float = 0.01,
) -> PlayStats:
    """Play a force signal and tag reads to emulated ports.

    Parameters
    ----------
    force_kg : numpy.ndarray, shape (n,)
        Force in kg; sample ``i`` is at ``i / rate_hz`` s. Values are written at the protocol's
        resolution (``frames.RESOLUTION_KG``).
    rate_hz : float
        Sample rate, Hz (> 0).
    tag_t_s : array_like, shape (m,)
        Time of each tag read from sample 0, s (sorted).
    tag_ids : sequence of str, length m
        15-digit tags.
    scale_port, rfid_port : PtyPort, SocketPort, pyserial URL, object with write(bytes), or None
        Where to write scale frames and tag lines (None: do not write that stream).
    fmt : str
        Scale protocol, one of ``frames.FORMATS``.
    speed : float
        Playback speed (> 0): 1 real time, 10 ten times faster, ``math.inf`` unpaced.
    stop_event : threading.Event, optional
        Set to stop early.
    tag_style : str
        Reader line layout, one of ``rfid.TAG_STYLES``.
    motion_kg : float
        A sample whose force differs from the one 0.1 s before by more than this is flagged
        in motion (where the protocol has the flag), kg (> 0).
    capacity_kg : float
        Forces beyond +-capacity are written as overload frames, kg (> 0).
    baudrate : int
        Baud rate when a port is given as a URL.
    block_s : float
        Pacing granularity, s (> 0): samples are written in blocks at least this far apart, so
        a sample leaves up to ``block_s`` late (a USB-serial adapter's latency timer does the
        same). Unpaced play writes blocks of 1 s of signal.

    Returns
    -------
    PlayStats

    Raises
    ------
    ValueError
        Invalid parameters or mismatched array lengths.
    """
    force = np.asarray(force_kg, dtype=float)
    tag_t = np.asarray(tag_t_s, dtype=float)
    if force.ndim != 1:
        raise ValueError(f"force_kg must be 1-D, got shape {force.shape}")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    if tag_t.ndim != 1 or tag_t.size != len(tag_ids):
        raise ValueError(f"tag_t_s ({tag_t.size}) and tag_ids ({len(tag_ids)}) differ in length")
    if tag_t.size and np.any(np.diff(tag_t) < 0):
        raise ValueError("tag_t_s must be sorted")
    if fmt not in FORMATS:
        raise ValueError(f"unknown scale format {fmt!r}; expected one of {FORMATS}")
    if tag_style not in TAG_STYLES:
        raise ValueError(f"unknown tag style {tag_style!r}; expected one of {TAG_STYLES}")
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    if not (motion_kg > 0 and capacity_kg > 0 and block_s > 0):
        raise ValueError("motion_kg, capacity_kg and block_s must be > 0")
    stop = stop_event if stop_event is not None else threading.Event()
    scale, own_scale = _writer(scale_port, baudrate)
    rfid, own_rfid = _writer(rfid_port, baudrate)
    lines = [format_tag(str(t), tag_style) for t in tag_ids]  # validate every tag up front
    lag = max(1, round(0.1 * rate_hz))
    moving = np.zeros(force.size, dtype=bool)
    moving[lag:] = np.abs(force[lag:] - force[:-lag]) > motion_kg
    sample_t = np.arange(force.size) / rate_hz
    # Unpaced play still goes in blocks so that a stop is seen and the two ports interleave.
    step = max(block_s, 1.0)
    start = time.monotonic()
    i = k = 0
    n_scale_bytes = n_rfid_bytes = 0
    horizon = 0.0
    try:
        while (i < force.size or k < tag_t.size) and not stop.is_set():
            if math.isfinite(speed):
                next_t = min(
                    sample_t[i] if i < force.size else math.inf,
                    tag_t[k] if k < tag_t.size else math.inf,
                )
                # Group samples into blocks of at least block_s, as USB-serial adapters do.
                next_t = max(next_t, horizon + block_s * speed)
                wait = start + next_t / speed - time.monotonic()
                if wait > 0 and stop.wait(wait):
                    break
                horizon = (time.monotonic() - start) * speed
            else:
                horizon += step
            j = int(np.searchsorted(sample_t, horizon, side="right"))
            if j > i and scale is not None:
                frames = []
                for f, m in zip(force[i:j], moving[i:j], strict=True):
                    over = abs(f) > capacity_kg
                    frames.append(
                        format_frame(fmt, Reading(math.nan if over else f, not m, over, False))
                        if not (over and fmt == "line")
                        else b"overload\r\n"
                    )
                n_scale_bytes += _write(scale, b"".join(frames), stop)
            i = max(i, j)
            kk = int(np.searchsorted(tag_t, horizon, side="right"))
            if kk > k and rfid is not None:
                n_rfid_bytes += _write(rfid, b"".join(lines[k:kk]), stop)
            k = max(k, kk)
    finally:
        if own_scale:
            scale.close()
        if own_rfid:
            rfid.close()
    return PlayStats(
        n_samples=i,
        n_tags=k,
        scale_bytes=n_scale_bytes,
        rfid_bytes=n_rfid_bytes,
        elapsed_s=time.monotonic() - start,
        stopped=stop.is_set(),
    )
