"""Zenoh session setup and typed publish/subscribe helpers.

Defaults need nothing installed and keep everything on the machine: explicit loopback
endpoints, multicast scouting off. ``walkweigh up`` opens a router-mode session as the hub
(peers do not relay for each other, ``../shared/STACK-NOTES.md``); services are peers that
connect to it, or to an external ``zenohd`` router named in the configuration.
"""

from __future__ import annotations

import json
import logging
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass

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
#: The chunk of a cached publisher's replay queryable and liveliness token,
#: ``<key>/@replay/<instance>`` (:class:`Publisher`, :func:`replay`). A chunk starting with
#: ``@`` is matched by no wildcard, so a subscription to ``<prefix>/**`` never meets it.
REPLAY = "@replay"
#: Attachment of the last reply of a replay answer (its payload: a :class:`ReplayEnd`).
_REPLAY_END = b"walkweigh-replay-end"


def replay_key(key: str, instance: str = "*") -> str:
    """The replay key of a publisher key (or key expression) and instance (default: every one)."""
    return f"{key}/{REPLAY}/{instance}"


def replay_topic(key: str) -> str:
    """The publisher key a replay key belongs to (``replay_key`` undone)."""
    head, sep, _ = key.rpartition(f"/{REPLAY}/")
    if not sep:
        raise ValueError(f"{key!r} is not a replay key (<key>/{REPLAY}/<instance>)")
    return head


@dataclass(frozen=True)
class ReplayEnd:
    """The last reply of one publisher to a :func:`replay`: what it holds and what it sent.

    Attributes
    ----------
    source : str
        The answering publisher's replay key (``<key>/@replay/<instance>``).
    held : int
        Messages it holds (its last ``cache``).
    sent : int
        How many of them the answer carried (those at or after ``since_ns``).
    first_t_ns : int
        ``t_ns`` of the oldest message it holds; -1 when it holds none. What was published
        before it is gone from this publisher.
    first_seq : int
        ``seq`` of that message (-1 when none); 0: it holds everything it ever published.
    """

    source: str
    held: int
    sent: int
    first_t_ns: int
    first_seq: int


class Publisher:
    """A typed publisher on one key that stamps consecutive sequence numbers.

    By default it is a Zenoh advanced publisher (``zenoh.ext``, marked unstable) that keeps
    its last ``cache`` messages and makes itself detectable, so a subscriber declared with
    ``recover=True`` (the store) receives what was published while it was down, once it is
    back. Ordinary subscribers see an ordinary publication.

    It also answers :func:`replay` itself, on ``<key>/@replay/<instance>`` (a queryable and a
    liveliness token of that name, :func:`watch_replay_sources`): the same last ``cache``
    messages, those from a given ``t_ns`` on, then a :class:`ReplayEnd` that says the answer
    is complete and what it holds. Unlike the advanced subscriber's history, whose answer is
    neither acknowledged nor repeated, an asker learns whether it was answered and can ask
    again (the store after a restart, ``services/store/service.py``).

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
        self._recent: deque[tuple[int, int, bytes]] = deque(maxlen=max(cache, 1))
        self._replay_key = replay_key(key, secrets.token_hex(8))
        self._replay = self._token = None
        if cache:
            self._replay = session.declare_queryable(self._replay_key, self._serve_replay)
            self._token = session.liveliness().declare_token(self._replay_key)

    def next_seq(self) -> int:
        """Reserve and return the next sequence number."""
        with self._lock:
            seq = self._seq
            self._seq += 1
            return seq

    def put(self, msg: m.Message) -> None:
        """Publish one message (its ``seq`` must come from :meth:`next_seq`)."""
        data = m.encode(msg)
        if self._replay is not None:
            # Held before it is sent: a replay asked after a subscriber saw it includes it.
            with self._lock:
                self._recent.append((msg.t_ns, msg.seq, data))
        (self._adv or self._plain).put(data)

    def _serve_replay(self, query: zenoh.Query) -> None:
        try:
            since = None
            if query.payload is not None:
                since = json.loads(query.payload.to_bytes() or b"{}").get("since_ns")
            with self._lock:
                held = list(self._recent)
            chosen = held if since is None else [r for r in held if r[0] >= int(since)]
            for _, _, data in chosen:
                query.reply(self._replay_key, data)
            first_t, first_seq = (held[0][0], held[0][1]) if held else (-1, -1)
            end = {"held": len(held), "sent": len(chosen), "first_t_ns": first_t, "first_seq": first_seq}
            query.reply(self._replay_key, json.dumps(end).encode(), attachment=_REPLAY_END)
        except Exception:  # noqa: BLE001 - a bad query must not break the publisher
            log.exception("replay on %s failed", self._replay_key)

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
        if self._token is not None:
            self._token.undeclare()
            self._replay.undeclare()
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


def query(session: zenoh.Session, key: str, kind: type[m.Message], timeout_s: float,
          parameters: Mapping[str, object] | None = None) -> m.Message | None:
    """Ask a queryable and return its first valid reply, or None on timeout or error reply.

    ``parameters`` go into the selector (``key?name=value;...``); the queryable reads them from
    ``query.parameters``.
    """
    selector = key
    if parameters:
        selector += "?" + ";".join(f"{name}={value}" for name, value in parameters.items())
    try:
        replies = session.get(selector, timeout=timeout_s)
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


def replay(session: zenoh.Session, key: str, since_ns: int | None,
           on_message: Callable[[str, bytes], None], timeout_s: float = 10.0) -> list[ReplayEnd]:
    """Ask cached publishers (:class:`Publisher`) for the messages they hold; return who answered.

    Parameters
    ----------
    session : zenoh.Session
        Open session.
    key : str
        A replay key (:func:`replay_key`): one publisher instance, or ``<key>/@replay/*`` for
        every publisher of ``key`` (wildcards in ``key`` too).
    since_ns : int or None
        Only messages whose ``t_ns`` is at or after this; None: all they hold.
    on_message : callable
        ``on_message(key, payload)`` for each message, in each publisher's order; ``key`` is
        the publisher's own key.
    timeout_s : float
        How long to wait for the answers, seconds.

    Returns
    -------
    list[ReplayEnd]
        One per publisher whose answer came complete; empty when none answered in time (no
        publisher reachable yet, or none holds the key): ask again.
    """
    payload = json.dumps({"since_ns": since_ns}).encode()
    ends: list[ReplayEnd] = []
    try:
        replies = session.get(key, target=zenoh.QueryTarget.ALL,
                              consolidation=zenoh.ConsolidationMode.NONE, payload=payload,
                              timeout=timeout_s)
        for reply in replies:
            if reply.ok is None:
                log.debug("error reply to a replay on %s: %s", key, reply.err.payload.to_bytes())
                continue
            sample = reply.ok
            source = str(sample.key_expr)
            if sample.attachment is not None and sample.attachment.to_bytes() == _REPLAY_END:
                end = json.loads(sample.payload.to_bytes())
                ends.append(ReplayEnd(source=source, held=int(end["held"]), sent=int(end["sent"]),
                                      first_t_ns=int(end["first_t_ns"]), first_seq=int(end["first_seq"])))
            else:
                on_message(replay_topic(source), sample.payload.to_bytes())
    except (zenoh.ZError, ValueError, KeyError) as exc:
        log.warning("replay on %s failed: %s", key, exc)
    return ends


def watch_replay_sources(session: zenoh.Session, prefix: str,
                         on_change: Callable[[str, bool], None]) -> object:
    """Call ``on_change(replay_key, alive)`` as cached publishers under ``prefix`` come and go.

    ``prefix`` is a key expression such as ``walkweigh/<farm>/<scale>/**``; the ones present
    already are reported too. Undeclare the returned subscriber to stop.
    """

    def _on_token(sample: zenoh.Sample) -> None:
        try:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        except Exception:
            log.exception("replay source handler for %s failed", sample.key_expr)

    return session.liveliness().declare_subscriber(replay_key(prefix), _on_token, history=True)


#: How long one cache fetch waits for the publishers' answers, seconds.
FETCH_TIMEOUT_S = 5.0
#: Fetches while a publisher is alive but no cache answered (routes still being set up), and the
#: pause between them, seconds.
FETCH_ATTEMPTS, FETCH_RETRY_S = 8, 0.25


def fetch_cached(session, key: str, kind: type[m.Message], stop: threading.Event,
                 on_error: Callable[[str, Exception], None] | None = None) -> list[m.Message]:
    """Everything the cached publishers of ``key`` hold now (:func:`replay`), decoded.

    Each publisher's answer ends with a mark that it is complete, so a publisher that is alive
    (its replay liveliness token) but did not answer — just after a session opens, the route to
    it may not be known yet — is asked again, up to ``FETCH_ATTEMPTS`` times.

    Returns
    -------
    list of Message
        The messages of type ``kind``, each publisher's in its order; empty when no publisher
        of ``key`` is alive, or the alive ones hold nothing.
    """
    got: list[m.Message] = []

    def take(topic: str, data: bytes) -> None:
        try:
            got.append(m.decode(kind, data))
        except Exception as exc:  # noqa: BLE001 - a bad payload is a counted rejection
            if on_error is not None:
                on_error(topic, exc)

    sources = replay_key(key)
    for _ in range(FETCH_ATTEMPTS):
        got.clear()
        if replay(session, sources, None, take, FETCH_TIMEOUT_S):
            return got
        try:
            alive = any(r.ok is not None for r in session.liveliness().get(sources, timeout=FETCH_TIMEOUT_S))
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError; asked again below
            log.warning("looking for the publishers of %s failed: %s", key, exc)
            alive = True
        if not alive or stop.wait(FETCH_RETRY_S):
            return []
    log.warning("no publisher of %s answered after %d attempts: nothing fetched", key, FETCH_ATTEMPTS)
    return []
