"""Read an indicator or RFID reader over a pyserial URL, with fault detection and recovery.

``SerialSource(url, parser).events(stop)`` is a generator of ``Stamped`` items (one per parsed
reading or tag read, host-timestamped) and ``Health`` events (one per state change). It opens the
port with ``serial.serial_for_url`` (a device path, ``socket://host:port``, ``rfc2217://...``) and
splits frames itself: pyserial's ``readline`` returns partial lines on a timeout, so the bytes go
to a streaming parser (``frames.make_parser`` or ``rfid.RfidParser``) that buffers across reads.

States and what moves between them:

``ok``
    Valid frames are arriving.
``silent``
    No byte for ``silent_after_s``. The port stays open (a scale may just be idle at a quiet
    indicator); after ``reopen_silent_s`` of silence it is closed and reopened, because a dead
    TCP link to a serial server otherwise stays silent for ever.
``garbage``
    ``garbage_after_bytes`` bytes arrived without one valid frame: usually a wrong baud rate,
    parity or protocol. Reopening cannot fix this, so the source keeps reading and returns to
    ``ok`` as soon as frames parse again.
``disconnected``
    The port could not be opened or failed while reading (USB unplugged, server gone). The
    source retries with exponential backoff from ``backoff_initial_s`` to ``backoff_max_s``.

Each transition writes exactly one log line and yields one ``Health`` event; nothing is logged
while a state persists, so a scale unplugged for a night leaves one line, not thousands.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import serial
from serial.urlhandler.protocol_socket import Serial as _SocketSerial

from services.acquire.clock import HostClock, RateEstimator

__all__ = ["STATES", "Health", "SerialSource", "Stamped"]

log = logging.getLogger(__name__)

STATES: tuple[str, ...] = ("ok", "silent", "garbage", "disconnected")


class _Parser(Protocol):
    frames_ok: int
    discarded_bytes: int

    @property
    def n_rejected(self) -> int: ...

    def feed(self, chunk: bytes) -> list[Any]: ...


@dataclass(frozen=True)
class Stamped:
    """One parsed item with its host timestamps.

    Attributes
    ----------
    t_ns : int
        Published time, ns since the epoch: the smoothed sample time when the source has a
        ``RateEstimator``, else the arrival time. Strictly increasing for a rate-estimated source.
    arrival_ns : int
        Host time at which the bytes completing the item were read, ns since the epoch.
    seq : int
        Sequence number of the item from this source, from 0, across reconnects.
    value : Reading or TagRead
        What the parser produced.
    """

    t_ns: int
    arrival_ns: int
    seq: int
    value: Any


@dataclass(frozen=True)
class Health:
    """Health of a serial source, reported when its state changes.

    Attributes
    ----------
    state : str
        One of ``STATES``.
    t_ns : int
        When the state was entered, ns since the epoch.
    url : str
        The port.
    detail : str
        Human-readable cause (exception text, byte counts).
    bytes_in : int
        Bytes read since the source started.
    frames_ok : int
        Frames parsed into items.
    frames_rejected : int
        Frames rejected by the parser, all reasons.
    discarded_bytes : int
        Bytes the parser dropped outside any frame.
    reconnects : int
        Times the port was reopened after the first open.
    gaps : int
        Sample-stream gaps detected by the rate estimator.
    """

    state: str
    t_ns: int
    url: str
    detail: str
    bytes_in: int
    frames_ok: int
    frames_rejected: int
    discarded_bytes: int
    reconnects: int
    gaps: int


class SerialSource:
    """Timestamped items from a serial URL, surviving unplugs, silence and garbage.

    Parameters
    ----------
    url : str
        pyserial URL: device path (``/dev/ttyUSB0``), ``socket://host:port``, ``rfc2217://...``.
    parser : object
        Streaming parser with ``feed(bytes) -> list``, ``frames_ok``, ``n_rejected`` and
        ``discarded_bytes`` (``frames.make_parser(...)``, ``rfid.RfidParser()``). Its buffer is
        kept across reconnects: a frame cut by an unplug is rejected, not misread.
    baudrate : int
        Line speed, baud (> 0). Ignored by ``socket://``.
    bytesize, parity, stopbits
        Character format, as pyserial takes them (8, ``"N"``, 1).
    exclusive : bool
        Lock a device path (POSIX ``flock``) so that a second reader of the same port fails to
        open it instead of silently stealing half of the bytes. Ignored by network URLs.
    clock : HostClock, optional
        Host clock; a new one by default.
    rate : RateEstimator, optional
        Smooths sample timestamps (scale sources). None publishes arrival times (tag sources).
    read_timeout_s : float
        Longest blocking read, s (> 0): bounds how fast ``stop`` is noticed.
    silent_after_s : float
        Silence before the ``silent`` state, s (> read_timeout_s).
    reopen_silent_s : float or None
        Silence before the port is reopened, s (>= silent_after_s); None never reopens.
    garbage_after_bytes : int
        Bytes without a valid frame before the ``garbage`` state (> 0).
    backoff_initial_s, backoff_max_s : float
        Reopen delays, s: doubling from the first to the second (0 < initial <= max).

    Attributes
    ----------
    state : str or None
        Current state (None before the first event).
    opens : int
        Successful opens of the port so far (a test waits for the first before writing,
        because ``open()`` discards input already waiting).
    reconnects : int
        ``opens - 1`` once opened: reopens after a fault or a long silence.
    bytes_in : int
        Bytes read so far.

    Examples
    --------
    >>> src = SerialSource("socket://127.0.0.1:4001", make_parser("ad"),
    ...                    rate=RateEstimator(100.0))               # doctest: +SKIP
    >>> for item in src.events(stop):                             # doctest: +SKIP
    ...     if isinstance(item, Stamped):
    ...         publish(item.t_ns, item.value.weight_kg)
    """

    def __init__(
        self,
        url: str,
        parser: _Parser,
        *,
        baudrate: int = 9600,
        bytesize: int = 8,
        parity: str = "N",
        stopbits: float = 1,
        exclusive: bool = True,
        clock: HostClock | None = None,
        rate: RateEstimator | None = None,
        read_timeout_s: float = 0.05,
        silent_after_s: float = 2.0,
        reopen_silent_s: float | None = 30.0,
        garbage_after_bytes: int = 256,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 5.0,
    ) -> None:
        if not url:
            raise ValueError("url must not be empty")
        if baudrate <= 0:
            raise ValueError(f"baudrate must be > 0, got {baudrate}")
        if not read_timeout_s > 0:
            raise ValueError(f"read_timeout_s must be > 0, got {read_timeout_s}")
        if not silent_after_s > read_timeout_s:
            raise ValueError(
                f"silent_after_s must exceed read_timeout_s={read_timeout_s}, got {silent_after_s}"
            )
        if reopen_silent_s is not None and not reopen_silent_s >= silent_after_s:
            raise ValueError(
                f"reopen_silent_s must be >= silent_after_s={silent_after_s} or None, "
                f"got {reopen_silent_s}"
            )
        if garbage_after_bytes <= 0:
            raise ValueError(f"garbage_after_bytes must be > 0, got {garbage_after_bytes}")
        if not 0 < backoff_initial_s <= backoff_max_s:
            raise ValueError(
                f"need 0 < backoff_initial_s <= backoff_max_s, got {backoff_initial_s}, "
                f"{backoff_max_s}"
            )
        self.url = url
        self.parser = parser
        self._port_kwargs = {
            "baudrate": baudrate,
            "bytesize": bytesize,
            "parity": parity,
            "stopbits": stopbits,
            "timeout": read_timeout_s,
            "exclusive": exclusive,
        }
        self.clock = clock if clock is not None else HostClock()
        self.rate = rate
        self._read_timeout_s = read_timeout_s
        self._silent_ns = round(silent_after_s * 1e9)
        self._reopen_ns = None if reopen_silent_s is None else round(reopen_silent_s * 1e9)
        self._garbage_bytes = garbage_after_bytes
        self._backoff = (backoff_initial_s, backoff_max_s)
        self.state: str | None = None
        self.bytes_in = 0
        self.reconnects = 0
        self.opens = 0
        self._seq = 0

    def health(self, detail: str = "") -> Health:
        """Current counters as a ``Health`` value (state ``disconnected`` before the first open)."""
        p = self.parser
        return Health(
            state=self.state or "disconnected",
            t_ns=self.clock.now_ns(),
            url=self.url,
            detail=detail,
            bytes_in=self.bytes_in,
            frames_ok=p.frames_ok,
            frames_rejected=p.n_rejected,
            discarded_bytes=p.discarded_bytes,
            reconnects=self.reconnects,
            gaps=0 if self.rate is None else len(self.rate.gaps),
        )

    def _enter(self, state: str, detail: str) -> Health | None:
        if state == self.state:
            return None
        self.state = state
        h = self.health(detail)
        level = logging.INFO if state == "ok" else logging.WARNING
        log.log(level, "%s: %s (%s)", self.url, state, detail)
        return h

    def _open(self) -> serial.SerialBase:
        port = serial.serial_for_url(self.url, **self._port_kwargs)
        self.opens += 1
        if self.opens > 1:
            self.reconnects += 1
        return port

    def _read_some(self, port: serial.SerialBase) -> bytes:
        first = port.read(1)  # blocks up to the read timeout
        if not first:
            return b""
        if isinstance(port, _SocketSerial):
            # socket:// reports in_waiting as 0 or 1 only; a non-blocking read drains the socket.
            port.timeout = 0
            try:
                return first + port.read(65536)
            finally:
                port.timeout = self._read_timeout_s
        n = port.in_waiting
        return first + port.read(n) if n else first

    def events(self, stop: threading.Event) -> Iterator[Stamped | Health]:
        """Read until ``stop`` is set, yielding items and health changes.

        Parameters
        ----------
        stop : threading.Event
            Set it (from another thread) to end the generator within about one read timeout
            or backoff wait.

        Yields
        ------
        Stamped or Health
            Items in stream order; a ``Health`` whenever the state changes.
        """
        backoff = self._backoff[0]
        while not stop.is_set():
            try:
                port = self._open()
            except (serial.SerialException, OSError, ValueError) as exc:
                h = self._enter("disconnected", f"cannot open: {exc}; retrying")
                if h:
                    yield h
                stop.wait(backoff)
                backoff = min(2 * backoff, self._backoff[1])
                continue
            try:
                last_byte_ns = self.clock.now_ns()
                since_good = 0
                while not stop.is_set():
                    data = self._read_some(port)
                    now = self.clock.now_ns()
                    if not data:
                        quiet = now - last_byte_ns
                        if quiet >= self._silent_ns:
                            h = self._enter("silent", f"no data for {quiet / 1e9:.1f} s")
                            if h:
                                yield h
                            if self._reopen_ns is not None and quiet >= self._reopen_ns:
                                break
                        continue
                    last_byte_ns = now
                    self.bytes_in += len(data)
                    items = self.parser.feed(data)
                    if not items:
                        since_good += len(data)
                        if since_good >= self._garbage_bytes:
                            h = self._enter(
                                "garbage",
                                f"{since_good} bytes without a valid frame "
                                f"(rejected {self.parser.n_rejected}, discarded "
                                f"{self.parser.discarded_bytes} bytes); wrong baud rate "
                                f"({self._port_kwargs['baudrate']}) or protocol?",
                            )
                            if h:
                                yield h
                        continue
                    since_good = 0
                    backoff = self._backoff[0]
                    h = self._enter("ok", f"receiving frames ({self.parser.frames_ok} parsed so far)")
                    if h:
                        yield h
                    for value in items:
                        t = now if self.rate is None else self.rate.update(now)
                        yield Stamped(t, now, self._seq, value)
                        self._seq += 1
            except (serial.SerialException, OSError) as exc:
                h = self._enter("disconnected", f"{type(exc).__name__}: {exc}; reconnecting")
                if h:
                    yield h
            finally:
                port.close()
            if not stop.is_set():
                stop.wait(backoff)
                backoff = min(2 * backoff, self._backoff[1])

    def run(self, stop: threading.Event, sink: Any) -> None:
        """Call ``sink(item)`` for every item and health event until ``stop`` is set.

        Convenience for running the source in its own thread:
        ``threading.Thread(target=src.run, args=(stop, queue.put))``.
        """
        for item in self.events(stop):
            sink(item)
