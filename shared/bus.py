"""Zenoh session setup and typed publish/subscribe helpers.

Defaults need nothing installed and keep everything on the machine: explicit loopback
endpoints, multicast scouting off. ``walkweigh up`` opens a router-mode session as the hub
(peers do not relay for each other, ``../shared/STACK-NOTES.md``); services are peers that
connect to it, or to an external ``zenohd`` router named in the configuration.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable

import zenoh
import zenoh.ext

from shared import messages as m
from shared.config import BusSettings

log = logging.getLogger(__name__)


def zenoh_config(bus: BusSettings) -> zenoh.Config:
    """Translate bus settings into a Zenoh configuration.

    Peers find each other through the hub and link directly (each listens on its own loopback
    endpoint); a router does not relay between peers, so a peer that listens nowhere gets
    nothing. Clients (``mode = "client"``) route everything through their router.

    Peers keep retrying their connect endpoints (a service started before its router waits for
    it instead of failing), with a short retry period so a restarted router is found again
    within about a second.
    """
    conf = zenoh.Config.from_file(bus.zenoh_config) if bus.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(bus.mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(bus.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast_scouting))
    if bus.mode != "router":
        timeout_ms = -1 if bus.connect_timeout_s < 0 else int(bus.connect_timeout_s * 1000)
        conf.insert_json5("connect/timeout_ms", json.dumps(timeout_ms))
        conf.insert_json5("connect/exit_on_failure", "false")
        conf.insert_json5(
            "connect/retry",
            json.dumps({"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}),
        )
    if bus.tls_root_ca or bus.tls_cert:
        tls: dict[str, object] = {}
        if bus.tls_root_ca:
            tls["root_ca_certificate"] = bus.tls_root_ca
        if bus.tls_cert:
            tls["listen_certificate"] = bus.tls_cert
            tls["listen_private_key"] = bus.tls_key
            tls["connect_certificate"] = bus.tls_cert
            tls["connect_private_key"] = bus.tls_key
            tls["enable_mtls"] = True
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


def open_session(bus: BusSettings) -> zenoh.Session:
    """Open a Zenoh session; use it as a context manager so its threads end with it."""
    return zenoh.open(zenoh_config(bus))


#: Messages each publisher keeps per key for subscribers that ask for history (the store after a
#: restart): at the default 5 sample batches a second, about 15 minutes of raw samples.
DEFAULT_CACHE = 5000
#: How often an advanced publisher announces its last sequence number, seconds: lets a
#: subscriber detect (and fetch from the cache) a last sample it missed.
HEARTBEAT_S = 0.5


class Publisher:
    """A typed publisher on one key that stamps consecutive sequence numbers.

    By default it is a Zenoh advanced publisher (``zenoh.ext``, marked unstable) that keeps
    its last ``cache`` messages and makes itself detectable, so a subscriber declared with
    ``recover=True`` (the store) receives what was published while it was down, once it is
    back. Ordinary subscribers see an ordinary publication.

    Parameters
    ----------
    session : zenoh.Session
        Open session.
    key : str
        Concrete key expression.
    cache : int
        Messages kept for late or restarted subscribers (>= 0); 0: a plain publisher.
    """

    def __init__(self, session: zenoh.Session, key: str, cache: int = DEFAULT_CACHE) -> None:
        if cache < 0:
            raise ValueError(f"cache must be >= 0 messages, got {cache!r}")
        self.key = key
        self.cache = cache
        # A plain publisher answers matching_status (the advanced one has none); it also
        # carries the puts when there is no cache.
        self._plain = session.declare_publisher(key)
        self._adv = None
        if cache:
            self._adv = zenoh.ext.declare_advanced_publisher(
                session, key, cache=zenoh.ext.CacheConfig(cache),
                sample_miss_detection=zenoh.ext.MissDetectionConfig(
                    heartbeat=HEARTBEAT_S, sporadic_heartbeat=None),
                publisher_detection=True)
        self._seq = 0
        self._lock = threading.Lock()

    def next_seq(self) -> int:
        """Reserve and return the next sequence number."""
        with self._lock:
            seq = self._seq
            self._seq += 1
            return seq

    def put(self, msg: m.Message) -> None:
        """Publish one message (its ``seq`` must come from :meth:`next_seq`)."""
        (self._adv or self._plain).put(m.encode(msg))

    def wait_matching(self, timeout_s: float) -> bool:
        """Wait until a subscriber matches this key; False when none did in time."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._plain.matching_status.matching:
                return True
            time.sleep(0.02)
        return False

    def undeclare(self) -> None:
        """Withdraw the publisher."""
        if self._adv is not None:
            self._adv.undeclare()
        self._plain.undeclare()


def declare_subscriber(session: zenoh.Session, key: str, callback: Callable[[zenoh.Sample], None],
                       recover: bool = False) -> object:
    """Declare a raw-sample subscriber; with ``recover`` also fetch what it missed.

    A recovering subscriber (``zenoh.ext`` advanced subscriber) asks every cached publisher
    (:class:`Publisher`) for its cache when it starts and whenever a new publisher appears,
    and fetches samples it detects it missed. Samples it already had before a restart come
    again: the caller de-duplicates (messages carry ``seq`` and ``t_ns``).
    """
    if not recover:
        return session.declare_subscriber(key, callback)
    return zenoh.ext.declare_advanced_subscriber(
        session, key, callback,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
        recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True))


def subscribe(
    session: zenoh.Session,
    key: str,
    kind: type[m.Message],
    handler: Callable[[str, m.Message], None],
    on_error: Callable[[str, Exception], None] | None = None,
    recover: bool = False,
) -> object:
    """Subscribe to a key and hand each decoded message to ``handler(key, msg)``.

    A payload that does not decode as ``kind`` is not passed on: ``on_error(key, exc)`` is
    called (or a warning logged), so one bad publisher cannot crash a service. With
    ``recover``, see :func:`declare_subscriber`.
    """

    def _on_sample(sample: zenoh.Sample) -> None:
        key_str = str(sample.key_expr)
        try:
            msg = m.decode(kind, sample.payload.to_bytes())
        except Exception as exc:  # noqa: BLE001 - any malformed payload is a counted rejection
            if on_error is not None:
                on_error(key_str, exc)
            else:
                log.warning("rejected a payload on %s: %s", key_str, exc)
            return
        try:
            handler(key_str, msg)
        except Exception:
            log.exception("handler for %s failed", key_str)

    return declare_subscriber(session, key, _on_sample, recover)


def query(session: zenoh.Session, key: str, kind: type[m.Message], timeout_s: float) -> m.Message | None:
    """Ask a queryable and return its first valid reply, or None on timeout or error reply."""
    try:
        replies = session.get(key, timeout=timeout_s)
        for reply in replies:
            if reply.ok is None:
                log.debug("error reply on %s: %s", key, reply.err.payload.to_bytes())
                continue
            try:
                return m.decode(kind, reply.ok.payload.to_bytes())
            except Exception as exc:  # noqa: BLE001
                log.warning("bad reply on %s: %s", key, exc)
    except zenoh.ZError as exc:
        log.warning("query %s failed: %s", key, exc)
    return None
