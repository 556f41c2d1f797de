"""The store service shell: record every key to MCAP, every weight to the database, answer queries.

Nothing published while the store is down is lost while the publishers still hold it. Two
paths bring it back, and what comes twice is skipped:

- it subscribes with ``recover`` (:func:`shared.bus.declare_subscriber`): the advanced
  subscriber asks every publisher's cache for its history and fetches samples it sees it
  missed. That history query is neither acknowledged nor repeated; made right after the
  session opens it can reach no cache, and the restart's loss would go unnoticed;
- so the store also asks each cached publisher itself (:func:`shared.bus.replay`): for what it
  holds from the newest ``t_ns`` the recordings have of its key, once it is seen (its
  liveliness token, or its first message), again until an answer comes complete. And it
  checks the raw samples for completeness: every :class:`~shared.messages.SampleBatch` carries
  acquire's running ``first_index``; a batch that starts past the end of what came before
  opens a hole (:class:`SampleLedger`), and the store asks the samples' publishers again until
  one answers. A hole still open then is gone for good (the cache no longer holds it, or
  acquire itself was down): logged and counted as ``samples_lost`` in the Health message.
  The samples after the last batch recorded have no later batch to show them missing: acquire
  tells where its samples end when its source has ended (the recorded-samples query), and
  what is short of that is a hole too.

What it had already recorded before a crash comes again; it is recognised by
``(key, seq, t_ns)`` against the newest recordings (read at start, complete chunks only: what
the killed writer had not flushed is recorded again, from the caches) and skipped. The
database stores a weighing once by its own key.

Queries (``shared/keys.py``): a cow's reference weight, her history (daily weights, trend,
alerts) and the herd's latest weights. An unknown tag gets an error reply, not an empty one.
"""

from __future__ import annotations

import argparse
import logging
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import zenoh

from services.store.db import Database, Weighing
from services.store.reports import CowReport, cow_report, history_message, latest_message
from shared import bus, samples_pb
from shared import messages as m
from shared.config import Settings
from shared.keys import KEYS, farm_prefix, key_for_topic, scale_prefix
from shared.recording import (
    MESSAGE_ENCODING_PROTOBUF,
    ReadReport,
    RotatingRecorder,
    read_records,
    transcode_for_recording,
)
from shared.service import (
    Health,
    add_common_args,
    run_service,
)

log = logging.getLogger("walkweigh.store")

#: Newest recordings read at start to recognise messages recorded before a restart.
SEED_FILES = 3
#: Message identities remembered for de-duplication: more than the publishers' caches can send
#: again (``shared.bus.DEFAULT_CACHE`` per key), about 15 MB.
SEEN_LIMIT = 100_000


def recordings_dir(settings: Settings) -> Path:
    """Folder of the MCAP recordings."""
    return Path(settings.store.data_dir) / "recordings"


class _Header(msgspec.Struct):
    seq: int = 0
    t_ns: int = 0
    crossing_index: int = -1  # weights only


def _identity(topic: str, head: _Header) -> tuple[str, int, int]:
    """What makes a recorded message the same as another: its publisher's sequence number and time,
    and for a weight the crossing it weighs (a restarted estimate weighs a crossing again, with a
    new sequence number: the same weight). A crossing is its section's end on its scale (its
    ``t_ns``): a restarted segment publishes again, with new sequence numbers, the crossings it
    segments again from acquire's caches, and sections of one scale follow each other. One found
    again from a cache that starts mid-session can end a sample off, and is recorded twice.
    """
    if head.crossing_index >= 0 and topic.endswith("/weights"):
        return topic, -1 - head.crossing_index, head.t_ns
    if topic.endswith("/crossings"):
        return topic, -1, head.t_ns
    return topic, head.seq, head.t_ns


_HEADER = msgspec.json.Decoder(_Header)


class _Seen:
    """Identities ``(topic, seq, t_ns)`` of recorded messages, the oldest forgotten first."""

    def __init__(self, limit: int = SEEN_LIMIT) -> None:
        self._set: set[tuple[str, int, int]] = set()
        self._order: deque[tuple[str, int, int]] = deque()
        self._limit = limit

    def add(self, ident: tuple[str, int, int]) -> bool:
        """Remember ``ident``; False if it was already known."""
        if ident in self._set:
            return False
        ident = (sys.intern(ident[0]), ident[1], ident[2])  # one topic string, not one per message
        self._set.add(ident)
        self._order.append(ident)
        if len(self._order) > self._limit:
            self._set.discard(self._order.popleft())
        return True

    def __len__(self) -> int:
        return len(self._set)


class _Extent(msgspec.Struct):
    t_ns: int = 0
    first_index: int = 0
    sample_t_ns: list[int] = []
    n_samples: int = -1  # from a protobuf batch, whose times are not decoded into a list

    @property
    def samples(self) -> int:
        return len(self.sample_t_ns) if self.n_samples < 0 else self.n_samples


_EXTENT = msgspec.json.Decoder(_Extent)


@dataclass
class Recorded:
    """What the newest recordings hold, read back at start.

    Attributes
    ----------
    messages : int
        Messages read (all remembered for de-duplication).
    last_t_ns : dict[str, int]
        Per key, the newest ``t_ns`` recorded: what its publishers are asked for from.
    sample_end : dict[str, tuple[int, int]]
        Per raw-samples key, the end (exclusive) of the sample indices recorded and the
        ``t_ns`` of the batch that ends them.
    """

    messages: int = 0
    last_t_ns: dict[str, int] = field(default_factory=dict)
    sample_end: dict[str, tuple[int, int]] = field(default_factory=dict)


def read_back(folder: Path, seen: _Seen, files: int = SEED_FILES) -> Recorded:
    """Remember every message of the newest ``files`` recordings in ``folder``; say what they hold.

    A recording whose writer was killed is read up to its last complete chunk
    (:func:`shared.recording.read_records`): what it had not flushed is not there, and is asked
    for again.
    """
    paths = sorted(folder.glob("*.mcap"), key=lambda p: (p.stat().st_mtime, p.name))[-files:]
    out = Recorded()
    for path in paths:
        report = ReadReport()
        try:
            for rec in read_records(path, report=report):
                if rec.message_encoding == MESSAGE_ENCODING_PROTOBUF and rec.schema == m.SampleBatch.SCHEMA:
                    f = samples_pb.decode_fields(rec.data)
                    head = _Header(seq=f.seq, t_ns=f.t_ns)
                    ext = _Extent(t_ns=f.t_ns, first_index=f.first_index, n_samples=f.sample_t_ns.size)
                else:
                    head = _HEADER.decode(rec.data)
                    ext = _EXTENT.decode(rec.data) if rec.schema == m.SampleBatch.SCHEMA else None
                seen.add(_identity(rec.topic, head))
                out.messages += 1
                out.last_t_ns[rec.topic] = max(head.t_ns, out.last_t_ns.get(rec.topic, head.t_ns))
                if ext is not None:
                    end = (ext.first_index + ext.samples, ext.t_ns)
                    out.sample_end[rec.topic] = max(end, out.sample_end.get(rec.topic, end))
        except (ValueError, OSError, msgspec.DecodeError) as exc:
            log.warning("could not read %s for de-duplication: %s", path, exc)
        if report.truncated:
            log.warning("%s was cut short (writer killed); messages it lost come again from the "
                        "publishers' caches", path.name)
    return out


@dataclass
class _Hole:
    start: int
    end: int
    #: The replay request that can settle it (asked after it opened); 0: none asked yet.
    ticket: int = 0


class SampleLedger:
    """The sample indices of one raw-samples key the store has received, and where it has holes.

    Indices are acquire's running ``first_index`` (:class:`~shared.messages.SampleBatch`),
    intervals half-open ``[start, end)``. A batch that starts past the end of what came before
    opens a hole; batches that come later (replays, history) fill it. A hole is settled by the
    answer to a replay asked after it opened (its ``ticket``): every publisher that answered
    sent all it held from before the hole, so what is still missing is gone.

    Parameters
    ----------
    end : int or None
        End of the indices already recorded (from the recordings), None: nothing yet.
    end_t_ns : int or None
        ``t_ns`` of the batch that ends them.
    """

    def __init__(self, end: int | None = None, end_t_ns: int | None = None) -> None:
        self.end = end
        #: ``t_ns`` of the batch that reached ``end``: a replay from there covers a new hole.
        self.end_t_ns = end_t_ns
        self.holes: list[_Hole] = []

    def add(self, first: int, n: int, t_ns: int | None = None) -> bool:
        """Account for the batch ``[first, first + n)`` of time ``t_ns``; True if it opened a hole."""
        stop = first + n
        if self.holes and first < (self.end or 0):
            kept: list[_Hole] = []
            for h in self.holes:
                if stop <= h.start or first >= h.end:
                    kept.append(h)
                    continue
                if h.start < first:
                    kept.append(_Hole(h.start, first, h.ticket))
                if stop < h.end:
                    kept.append(_Hole(stop, h.end, h.ticket))
            self.holes = kept
        if self.end is None:
            self.end, self.end_t_ns = stop, t_ns
            return False
        opened = first > self.end
        if opened:
            self.holes.append(_Hole(self.end, first))
        if stop > self.end:
            self.end, self.end_t_ns = stop, t_ns
        return opened

    def stamp(self, ticket: int) -> None:
        """The replay ``ticket`` was asked after the holes not yet stamped opened."""
        for h in self.holes:
            if h.ticket == 0:
                h.ticket = ticket

    def settle(self, ticket: int) -> list[tuple[int, int]]:
        """A replay asked as ``ticket`` was answered: remove and return the holes it proves gone."""
        gone = [(h.start, h.end) for h in self.holes if 0 < h.ticket <= ticket]
        self.holes = [h for h in self.holes if not 0 < h.ticket <= ticket]
        return gone

    @property
    def missing(self) -> int:
        """Samples in the open holes."""
        return sum(h.end - h.start for h in self.holes)


#: How long one replay request waits for its answers, seconds.
REPLAY_TIMEOUT_S = 5.0
#: Retry delay of an unanswered replay request: doubles from the first to the last, seconds.
REPLAY_RETRY_S = (0.25, 5.0)


@dataclass(frozen=True)
class _Answered:
    """Inbox item: the replay asked as ``ticket`` on ``key`` has been answered (after its messages)."""

    key: str
    ticket: int
    ends: tuple[bus.ReplayEnd, ...]
    attempts: int


@dataclass(frozen=True)
class _Published:
    """Inbox item: acquire says it published the samples of ``topic`` up to ``end`` (exclusive)."""

    topic: str
    end: int


@dataclass
class _Ask:
    since_ns: int | None
    ticket: int
    due: float
    attempts: int = 0


class _CatchUp:
    """Asks cached publishers for replays (:func:`shared.bus.replay`), again until they answer.

    One thread sends the requests; the messages and then an :class:`_Answered` go to
    ``deliver`` in that order, so whoever handles them in order knows, at the answer, that
    everything it carried has been handled.
    """

    def __init__(self, session, deliver: Callable[[object], None], stop: threading.Event) -> None:
        self._session = session
        self._deliver = deliver
        self._stop = stop
        self._cond = threading.Condition()
        self._asks: dict[str, _Ask] = {}
        self._ticket = 0
        self._thread = threading.Thread(target=self._run, name="store-replay", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout_s: float) -> None:
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def want(self, key: str, since_ns: int | None) -> int:
        """Ask ``key`` (a replay key) for what it holds from ``since_ns`` on; return the ticket."""
        with self._cond:
            self._ticket += 1
            old = self._asks.get(key)
            if old is not None and (old.since_ns is None
                                    or (since_ns is not None and old.since_ns < since_ns)):
                since_ns = old.since_ns
            self._asks[key] = _Ask(since_ns, self._ticket, time.monotonic())
            self._cond.notify_all()
            return self._ticket

    def source(self, key: str, alive: bool, since_ns: int | None) -> None:
        """A publisher's replay source came (ask it) or went (stop asking it)."""
        if alive:
            self.want(key, since_ns)
            return
        with self._cond:
            self._asks.pop(key, None)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                now = time.monotonic()
                due = [(a.due, k) for k, a in self._asks.items() if a.due <= now]
                if not due:
                    nxt = min((a.due for a in self._asks.values()), default=now + 1.0)
                    self._cond.wait(min(max(nxt - now, 0.01), 1.0))
                    continue
                _, key = min(due)
                ask = self._asks[key]
            ends = bus.replay(self._session, key, ask.since_ns,
                              lambda topic, data: self._deliver((topic, data)), REPLAY_TIMEOUT_S)
            with self._cond:
                current = self._asks.get(key)
                if ends:
                    if current is ask:
                        del self._asks[key]
                elif current is ask:
                    ask.attempts += 1
                    lo, hi = REPLAY_RETRY_S
                    ask.due = time.monotonic() + min(hi, lo * 2 ** (ask.attempts - 1))
                    if ask.attempts == 4:
                        log.warning("no answer yet to a replay of %s; asking again every %g s at most",
                                    key, hi)
            if ends:
                self._deliver(_Answered(key, ask.ticket, tuple(ends), ask.attempts + 1))


class _Reports:
    """Cows' reports computed on demand, kept until a new weighing of the cow arrives."""

    def __init__(self, db: Database, lock: threading.Lock) -> None:
        self._db = db
        self._lock = lock
        self._cache: dict[str, CowReport] = {}

    def invalidate(self, tag: str | None) -> None:
        if tag is not None:
            self._cache.pop(tag, None)

    def cow(self, tag: str) -> CowReport:
        with self._lock:
            r = self._cache.get(tag)
            if r is None:
                r = self._cache[tag] = cow_report(self._db, tag)
            return r

    def herd(self) -> list[CowReport]:
        with self._lock:
            tags = self._db.tags()
        return [self.cow(t) for t in tags]


#: Weights kept in memory while the database cannot be written.
MAX_PENDING_WEIGHTS = 100_000


def main(session, settings: Settings, stop: threading.Event) -> int:
    """Record and store until ``stop`` is set; then finish the recording."""
    b, st = settings.bus, settings.store
    health = Health(session, settings, "store")
    db = Database(st.database_path())
    db_lock = threading.Lock()
    reports = _Reports(db, db_lock)
    folder = recordings_dir(settings)
    folder.mkdir(parents=True, exist_ok=True)
    seen = _Seen()
    recorded = read_back(folder, seen)
    if recorded.messages:
        log.info("%d messages already recorded will not be recorded again", recorded.messages)
    ledgers = {topic: SampleLedger(*end) for topic, end in recorded.sample_end.items()}
    recorders: dict[str, RotatingRecorder] = {}

    def recorder_for(scale: str) -> RotatingRecorder:
        # One set of rotated files per scale, so a store serving many scales keeps them apart.
        rec = recorders.get(scale)
        if rec is None:
            rec = recorders[scale] = RotatingRecorder(
                folder, scale, rotate_s=st.rotate_s, rotate_bytes=int(st.rotate_mb * 2**20),
                flush_s=st.flush_s)
        return rec
    inbox: queue.Queue[tuple[str, bytes] | _Answered | _Published] = queue.Queue(maxsize=100_000)

    def deliver(item: tuple[str, bytes] | _Answered) -> None:
        # Replayed messages wait for room: dropping one would only open a hole to ask again.
        while not stop.is_set():
            try:
                inbox.put(item, timeout=0.5)
                return
            except queue.Full:
                continue

    catchup = _CatchUp(session, deliver, stop)
    live_topics: set[str] = set()

    def on_sample(sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr)
        if topic not in live_topics:
            # Live messages reach the store now: a replay asked now covers all that was
            # published before them (its liveliness token, watched below, may have been
            # answered before this route existed, or may come later).
            live_topics.add(topic)
            catchup.want(bus.replay_key(topic), recorded.last_t_ns.get(topic))
        try:
            inbox.put_nowait((topic, sample.payload.to_bytes()))
        except queue.Full:
            health.count("dropped_inbox_full")

    def _tag_of(q: zenoh.Query) -> str:
        return str(q.key_expr).rsplit("/", 1)[-1]

    def on_reference(q: zenoh.Query) -> None:
        tag = _tag_of(q)
        with db_lock:
            kg, source = db.reference_weight(tag)
        reply = m.ReferenceWeight(seq=0, t_ns=time.time_ns(), tag=tag, weight_kg=kg, source=source)
        health.count("reference_replies")
        q.reply(q.key_expr, m.encode(reply))

    def on_history(q: zenoh.Query) -> None:
        tag = _tag_of(q)
        try:
            r = reports.cow(tag)
        except Exception as exc:  # noqa: BLE001 - a query must get an answer, never kill the store
            log.exception("history of %s failed", tag)
            q.reply_err(f"history of {tag} failed: {exc}".encode())
            return
        if not r.passes and r.reference_kg is None:
            health.count("history_unknown_tag")
            q.reply_err(f"unknown tag {tag}: no weighing and no herd entry".encode())
            return
        health.count("history_replies")
        q.reply(q.key_expr, m.encode(history_message(r, time.time_ns())))

    def on_latest(q: zenoh.Query) -> None:
        try:
            herd = reports.herd()
        except Exception as exc:  # noqa: BLE001
            log.exception("herd query failed")
            q.reply_err(f"herd query failed: {exc}".encode())
            return
        health.count("herd_replies")
        q.reply(q.key_expr, m.encode(m.HerdLatest(
            seq=0, t_ns=time.time_ns(), cows=[latest_message(r) for r in herd])))

    def on_recorded(q: zenoh.Query) -> None:
        # acquire asks before it ends its session: has every sample it published been recorded?
        scale = str(q.key_expr).split("/")[2]
        topic = KEYS["samples"].expr(b.farm, scale)
        end = q.parameters.get(m.PUBLISHED_END)
        if end is not None:
            try:
                inbox.put_nowait(_Published(topic, int(end)))
            except ValueError:
                log.warning("recorded-samples query with a bad %s: %r", m.PUBLISHED_END, end)
            except queue.Full:
                health.count("dropped_inbox_full")
        ledger = ledgers.get(topic)
        reply = m.Recorded(seq=0, t_ns=time.time_ns(), scale=scale,
                           samples_end=ledger.end if ledger else None,
                           samples_missing=ledger.missing if ledger else 0)
        q.reply(q.key_expr, m.encode(reply))

    prefix = farm_prefix(b.farm) if st.all_scales else scale_prefix(b.farm, b.scale)
    sub = bus.declare_subscriber(session, prefix, on_sample, recover=True)
    sources = bus.watch_replay_sources(
        session, prefix,
        lambda key, alive: catchup.source(key, alive, recorded.last_t_ns.get(bus.replay_topic(key))))
    catchup.start()
    queryables = [
        session.declare_queryable(KEYS["reference"].expr(b.farm, tag="*"), on_reference),
        session.declare_queryable(KEYS["cow_history"].expr(b.farm, tag="*"), on_history),
        session.declare_queryable(KEYS["herd_latest"].expr(b.farm), on_latest),
        session.declare_queryable(KEYS["recorded"].expr(b.farm, "*" if st.all_scales else b.scale),
                                  on_recorded),
    ]

    def handle(topic: str, data: bytes) -> None:
        key = key_for_topic(topic)
        if key is None:
            health.count("rejected_unknown_key")
            log.warning("not recording %s: not a key of the topology", topic)
            return
        try:
            head = _HEADER.decode(data)
        except msgspec.DecodeError as exc:
            health.count("rejected_payload")
            log.warning("not recording a payload on %s: %s", topic, exc)
            return
        if not seen.add(_identity(topic, head)):
            health.count("duplicates_skipped")
            return
        if key.name == "samples":
            account_samples(topic, data)
        recorder = recorder_for(topic.split("/")[2])
        # Raw batches are recorded as protobuf (``process`` reads them into arrays), the rest as it came.
        encoding, payload = transcode_for_recording(key.message.SCHEMA, data)
        if recorder.write(topic, key.message.SCHEMA, payload, head.t_ns, head.t_ns, head.seq, encoding):
            health.count("recorded")
        else:
            health.count("not_recorded")
            health.set("degraded", f"recording failed: {recorder.error}")
        if key.name == "weights":
            try:
                w = m.decode(m.Weight, data)
            except msgspec.ValidationError as exc:
                health.count("rejected_payload")
                log.warning("bad weight on %s: %s", topic, exc)
                return
            assert isinstance(w, m.Weight)
            pending.append(Weighing(
                tag=w.tag, t_ns=w.t_ns, scale=w.scale, crossing_index=w.crossing_index,
                weight_kg=w.weight_kg, uncertainty_kg=w.uncertainty_kg, method=w.method,
                status=w.status, crowded=w.crowded,
                recording=recorder.current.name if recorder.current else ""))
            store_pending()

    def count_missing() -> None:
        health.counters["samples_missing"] = sum(lg.missing for lg in ledgers.values())

    def account_samples(topic: str, data: bytes) -> None:
        try:
            ext = _EXTENT.decode(data)
        except msgspec.DecodeError:
            return  # recorded as it came; the index is no use
        ledger = ledgers.get(topic)
        if ledger is None:
            ledger = ledgers[topic] = SampleLedger()
        since = ledger.end_t_ns
        if ledger.add(ext.first_index, ext.samples, ext.t_ns):
            hole = ledger.holes[-1]
            log.info("samples %d to %d of %s missing: asking its publishers", hole.start,
                     hole.end - 1, topic)
            ledger.stamp(catchup.want(bus.replay_key(topic), since))
        count_missing()

    claims: dict[str, tuple[int, int]] = {}  # topic -> (published end, recorded end) last seen

    def published(p: _Published) -> None:
        # Samples after the last batch recorded open no hole by themselves: only a later batch
        # shows them missing, and none comes when acquire restarted just before its source
        # ended. Its end, told once the source ended, does. Two queries a period apart that
        # find the recording short of it and not moving: what is left is no longer in flight.
        ledger = ledgers.get(p.topic)
        if ledger is None or ledger.end is None or p.end <= ledger.end:
            claims.pop(p.topic, None)
            return
        if claims.get(p.topic) != (p.end, ledger.end):
            claims[p.topic] = (p.end, ledger.end)
            return
        del claims[p.topic]
        since = ledger.end_t_ns
        ledger.add(p.end, 0, since)
        hole = ledger.holes[-1]
        log.info("samples %d to %d of %s missing (acquire published up to %d): asking its "
                 "publishers", hole.start, hole.end - 1, p.topic, p.end)
        ledger.stamp(catchup.want(bus.replay_key(p.topic), since))
        count_missing()

    def answered(a: _Answered) -> None:
        topic = bus.replay_topic(a.key)
        health.count("replays_answered")
        sent = sum(e.sent for e in a.ends)
        log.info("%s answered a replay (attempt %d): %d messages held, %d sent", a.key, a.attempts,
                 sum(e.held for e in a.ends), sent)
        ledger = ledgers.get(topic)
        if ledger is None or not a.key.endswith(f"/{bus.REPLAY}/*"):
            return  # only an answer of every publisher of the key settles its holes
        for start, end in ledger.settle(a.ticket):
            oldest = min((e.first_t_ns for e in a.ends if e.held), default=-1)
            health.count("samples_lost", end - start)
            log.error("samples %d to %d of %s are lost: no publisher holds them (the oldest one held "
                      "is from t_ns %d); acquire was down then, or they left its cache", start,
                      end - 1, topic, oldest)
            health.set("degraded", f"{end - start} samples of {topic} lost")
        count_missing()

    pending: list[Weighing] = []
    db_failing = False

    def store_pending() -> None:
        # A database that cannot write (disk full, PostgreSQL down) must not kill the store:
        # the weights wait here, bounded, and are written when it works again.
        nonlocal db_failing
        if not pending:
            return
        try:
            with db_lock:
                new = db.add_weighings(pending)
                for w in pending:
                    reports.invalidate(w.tag)
        except Exception as exc:  # noqa: BLE001 - sqlite3/psycopg errors alike
            if not db_failing:
                log.error("cannot write weights to %s: %s; keeping up to %d until it works again",
                          db.describe(), exc, MAX_PENDING_WEIGHTS)
                health.set("degraded", f"database: {exc}")
            db_failing = True
            if len(pending) > MAX_PENDING_WEIGHTS:
                health.count("weights_not_stored", len(pending) - MAX_PENDING_WEIGHTS)
                del pending[: len(pending) - MAX_PENDING_WEIGHTS]
            return
        health.count("weights_stored", new)
        health.count("weights_duplicate", len(pending) - new)
        pending.clear()
        if db_failing:
            log.info("database writes work again")
            health.set("ok", "database writes work again")
        db_failing = False

    health.set("ok", f"recording {prefix} to {folder}")
    def take(item: tuple[str, bytes] | _Answered | _Published) -> None:
        if isinstance(item, _Answered):
            answered(item)
        elif isinstance(item, _Published):
            published(item)
        else:
            handle(*item)

    try:
        while not stop.is_set():
            try:
                take(inbox.get(timeout=0.2))
            except queue.Empty:
                pass
            for recorder in recorders.values():
                recorder.tick()
            if db_failing:
                store_pending()
            health.tick()
        sub.undeclare()
        sources.undeclare()
        catchup.join(REPLAY_TIMEOUT_S)
        while True:
            try:
                take(inbox.get_nowait())
            except queue.Empty:
                break
        store_pending()
    finally:
        for qbl in queryables:
            qbl.undeclare()
        for recorder in recorders.values():
            recorder.close()
        db.close()
    return 0


def add_args(parser: argparse.ArgumentParser) -> None:
    """Flags of ``walkweigh store``."""
    add_common_args(parser)


def run(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    """``walkweigh store``."""
    return run_service("store", main, args, environ)
