"""acquire's hardware source: a weighing indicator and an RFID reader on serial ports.

Each port is read by its own thread (:class:`SerialSource` retries, reconnects and reports its
health by itself); readings are batched into :class:`Samples`, tag reads deduplicated into
:class:`TagEvent`, and both handed to the service in arrival order.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from services.acquire.calibration import Calibration, load_calibration
from services.acquire.clock import RateEstimator
from services.acquire.frames import Reading, make_parser
from services.acquire.rfid import RfidParser, TagDeduplicator, TagRead
from services.acquire.serialio import Health as PortHealth
from services.acquire.serialio import SerialSource, Stamped
from services.acquire.sources import Event_, Samples, TagEvent
from shared import messages as m
from shared.config import Settings

log = logging.getLogger("walkweigh.acquire.hardware")

#: A batch is published when it holds ``batch_samples`` or its first sample is this old.
MAX_BATCH_AGE_S = 0.2
CALIBRATION_SECTION = "calibration"


def reading_flags(r: Reading) -> int:
    """Indicator status as ``shared.messages`` flags."""
    return ((0 if r.stable else m.FLAG_MOTION) | (m.FLAG_OVERLOAD if r.overload else 0)
            | (m.FLAG_NET if r.net else 0))


def scale_calibration(config_path: str | None) -> Calibration | None:
    """The ``[calibration]`` table of the configuration file, if there is one."""
    if not config_path or not Path(config_path).is_file():
        return None
    try:
        return load_calibration(config_path, CALIBRATION_SECTION)
    except KeyError:
        return None


class _Batcher:
    def __init__(self, size: int, rate_hz: Callable[[], float]) -> None:
        self.size = size
        self._rate = rate_hz
        self.t: list[int] = []
        self.kg: list[float] = []
        self.flags: list[int] = []
        self.started = 0.0

    def add(self, s: Stamped) -> Samples | None:
        r: Reading = s.value
        if not self.t:
            self.started = time.monotonic()
        self.t.append(s.t_ns)
        self.kg.append(r.weight_kg if math.isfinite(r.weight_kg) else math.nan)
        self.flags.append(reading_flags(r))
        return self.take() if len(self.t) >= self.size else None

    def due(self) -> bool:
        return bool(self.t) and time.monotonic() - self.started >= MAX_BATCH_AGE_S

    def take(self) -> Samples | None:
        if not self.t:
            return None
        out = Samples(np.asarray(self.t, dtype=np.int64), np.asarray(self.kg, dtype=np.float64),
                      self._rate(), np.asarray(self.flags, dtype=np.int64))
        self.t, self.kg, self.flags = [], [], []
        return out


def hardware_events(settings: Settings, stop: threading.Event,
                    on_health: Callable[[str, PortHealth], None],
                    config_path: str | None = None) -> Iterator[Event_]:
    """Samples and tag reads from the configured serial ports until ``stop`` is set.

    Parameters
    ----------
    settings : Settings
        ``acquire.scale_url``, ``scale_format``, ``scale_baud``, ``rfid_url``, ``rfid_baud``,
        ``tag_window_s``, ``batch_samples``, ``sim_rate_hz`` (the nominal sample rate).
    stop : threading.Event
        Ends the readers and the iterator.
    on_health : callable
        ``(port_name, health)`` on every state change of a port ("scale" or "rfid").
    config_path : str, optional
        Configuration file holding the ``[calibration]`` of a raw-counts input.

    Raises
    ------
    ValueError
        No scale URL, or an unknown frame format.
    """
    a = settings.acquire
    if not a.scale_url:
        raise ValueError("acquire.source = serial needs acquire.scale_url (--scale URL)")
    cal = scale_calibration(config_path) if a.scale_format == "line" else None
    rate = RateEstimator(a.sim_rate_hz)
    scale = SerialSource(a.scale_url, make_parser(a.scale_format, calibration=cal),
                         baudrate=a.scale_baud, rate=rate)
    ports: list[tuple[str, SerialSource]] = [("scale", scale)]
    if a.rfid_url:
        ports.append(("rfid", SerialSource(a.rfid_url, RfidParser(), baudrate=a.rfid_baud)))
    inbox: queue.Queue[tuple[str, Stamped | PortHealth]] = queue.Queue(maxsize=100_000)

    def read(name: str, src: SerialSource) -> None:
        for item in src.events(stop):
            inbox.put((name, item))

    threads = [threading.Thread(target=read, args=(n, s), name=f"serial-{n}", daemon=True)
               for n, s in ports]
    for t in threads:
        t.start()
    dedup = TagDeduplicator(a.tag_window_s)
    batch = _Batcher(a.batch_samples, lambda: rate.rate_hz or a.sim_rate_hz)
    try:
        while not stop.is_set():
            try:
                name, item = inbox.get(timeout=0.05)
            except queue.Empty:
                if batch.due():
                    out = batch.take()
                    if out is not None:
                        yield out
                continue
            if isinstance(item, PortHealth):
                on_health(name, item)
            elif name == "scale":
                out = batch.add(item)
                if out is not None:
                    yield out
            else:
                tag: TagRead = item.value
                if dedup.accept(tag.tag, item.t_ns):
                    yield TagEvent(item.t_ns, tag.tag, tag.raw)
        out = batch.take()
        if out is not None:
            yield out
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2.0)
