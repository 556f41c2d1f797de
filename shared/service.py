"""What every service shell shares: common flags, settings, logging, stop handling, health.

Argument parsing lives only in the CLI functions; a service's ``main(session, settings, stop)``
is a plain function a test can call with its own session and stop event.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from typing import Any

from shared import messages as m
from shared.bus import Publisher
from shared.config import Settings, load_settings, parse_overrides
from shared.keys import KEYS


def add_common_args(parser: argparse.ArgumentParser) -> None:
    """Flags every service and ``walkweigh up`` accept."""
    g = parser.add_argument_group("common")
    g.add_argument("--config", help="TOML configuration file (default: $WALKWEIGH_CONFIG)")
    g.add_argument("--cfg", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one setting, e.g. --cfg bus.farm=hof (repeatable)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable)")
    g.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh session mode")
    g.add_argument("--farm", help="farm name in every key")
    g.add_argument("--scale-name", dest="scale_name", help="scale name in every key")
    g.add_argument("--data-dir", help="where recordings and the database go")
    g.add_argument("--log-level", choices=["debug", "info", "warning", "error"])
    g.add_argument("--log-json", action="store_true", help="one JSON object per log line")


def settings_from_args(args: argparse.Namespace, environ: Mapping[str, str],
                       extra: Mapping[str, Mapping[str, Any]] | None = None) -> Settings:
    """Layer file, environment, ``--cfg`` and the dedicated flags into settings."""
    overrides: dict[str, dict[str, Any]] = {}
    for section, values in parse_overrides(args.cfg).items():
        overrides.setdefault(section, {}).update(values)
    bus = overrides.setdefault("bus", {})
    if args.connect:
        bus["connect"] = tuple(args.connect)
    if args.listen:
        bus["listen"] = tuple(args.listen)
    if args.mode:
        bus["mode"] = args.mode
    if args.farm:
        bus["farm"] = args.farm
    if args.scale_name:
        bus["scale"] = args.scale_name
    if args.data_dir:
        overrides.setdefault("store", {})["data_dir"] = args.data_dir
    for section, values in (extra or {}).items():
        overrides.setdefault(section, {}).update({k: v for k, v in values.items() if v is not None})
    settings = load_settings(args.config, environ, {k: v for k, v in overrides.items() if v})
    if args.log_level:
        settings = _replace_log_level(settings, args.log_level)
    return settings


def _replace_log_level(settings: Settings, level: str) -> Settings:
    import dataclasses

    return dataclasses.replace(settings, log_level=level)


class _JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        out = {
            "ts": round(record.created, 3),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out)


def setup_logging(level: str, service: str, as_json: bool = False) -> None:
    """Structured logs on stderr: ``time level service logger: message`` or JSON lines."""
    handler = logging.StreamHandler(sys.stderr)
    if as_json:
        handler.setFormatter(_JsonFormatter())
    else:
        handler.setFormatter(logging.Formatter(
            f"%(asctime)s %(levelname)s {service} %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


def stop_on_signals() -> threading.Event:
    """An event set by SIGTERM or SIGINT (background processes ignore SIGINT: use SIGTERM)."""
    stop = threading.Event()

    def _handler(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)
    return stop


class Health:
    """Counters of one service and their periodic publication.

    Parameters
    ----------
    session : zenoh.Session
        Open session.
    settings : Settings
        For the farm and scale of the key.
    service : str
        Service name.
    period_s : float
        Publish at most this often.
    """

    def __init__(self, session: Any, settings: Settings, service: str, period_s: float = 2.0) -> None:
        self.service = service
        self.scale = settings.bus.scale
        self.counters: Counter[str] = Counter()
        self.state = "ok"
        self.detail = "started"
        self._period_s = period_s
        self._last = 0.0
        self._lock = threading.Lock()
        key = KEYS["health"].expr(settings.bus.farm, settings.bus.scale, service=service)
        self._pub = Publisher(session, key)

    def count(self, name: str, n: int = 1) -> None:
        """Add to a counter."""
        with self._lock:
            self.counters[name] += n

    def set(self, state: str, detail: str) -> None:
        """Change state; a change is published at once."""
        changed = (state, detail) != (self.state, self.detail)
        self.state, self.detail = state, detail
        if changed:
            self.publish()

    def tick(self) -> None:
        """Publish if the last report is older than the period."""
        if time.monotonic() - self._last >= self._period_s:
            self.publish()

    def publish(self) -> None:
        """Publish the current state and counters."""
        with self._lock:
            counters = dict(self.counters)
        self._last = time.monotonic()
        self._pub.put(m.Health(seq=self._pub.next_seq(), t_ns=time.time_ns(), scale=self.scale,
                               service=self.service, state=self.state, detail=self.detail,
                               counters=counters))


def work_inbox(inbox: queue.Queue, handle: Callable[[Any], None], stop: threading.Event,
               tick: Callable[[], None], poll_s: float = 0.2) -> None:
    """A service's worker loop: hand each queued item to ``handle`` until ``stop``, then drain.

    ``tick`` runs at least every ``poll_s`` (periodic health, flushes). What was queued before
    the stop is still handled, so a stopped service passes on everything it received.
    """
    while not stop.is_set():
        try:
            handle(inbox.get(timeout=poll_s))
        except queue.Empty:
            pass
        tick()
    while True:
        try:
            handle(inbox.get_nowait())
        except queue.Empty:
            return


def run_service(name: str, main: Callable[..., int], args: argparse.Namespace,
                environ: Mapping[str, str], extra: Mapping[str, Mapping[str, Any]] | None = None,
                **main_kwargs: Any) -> int:
    """What every ``walkweigh <service>`` does: settings, logging, stop on signals, a session.

    ``main(session, settings, stop, **main_kwargs)`` runs inside the session, which is closed
    afterwards (a Zenoh session left open keeps the process alive).
    """
    from shared.bus import open_session

    settings = settings_from_args(args, environ, extra)
    setup_logging(settings.log_level, name, args.log_json)
    stop = stop_on_signals()
    with open_session(settings.bus) as session:
        return main(session, settings, stop, **main_kwargs)


def environ() -> Mapping[str, str]:
    """The process environment (read here, by the CLI, never at import)."""
    return os.environ
