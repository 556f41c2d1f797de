"""The store service shell: record every key to MCAP, every weight to the database, answer queries.

Nothing published while the store is down is lost: it subscribes with ``recover``
(:func:`shared.bus.declare_subscriber`), so on start it receives what every publisher still
holds in its cache (:class:`shared.bus.Publisher`), then fetches any sample it sees it missed.
What it had already recorded before a crash comes again; it is recognised by
``(key, seq, t_ns)`` against the newest recordings (read at start, complete chunks only: what
the killed writer had not flushed is recorded again, from the cache) and skipped. The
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
from collections.abc import Mapping
from pathlib import Path

import msgspec
import zenoh

from services.store.db import Database, Weighing
from services.store.reports import CowReport, cow_report, history_message, latest_message
from shared import bus
from shared import messages as m
from shared.config import Settings
from shared.keys import KEYS, farm_prefix, key_for_topic, scale_prefix
from shared.recording import ReadReport, RotatingRecorder, read_records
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


def seed_seen(folder: Path, seen: _Seen, files: int = SEED_FILES) -> int:
    """Remember every message of the newest ``files`` recordings in ``folder``; return how many."""
    paths = sorted(folder.glob("*.mcap"), key=lambda p: (p.stat().st_mtime, p.name))[-files:]
    n = 0
    for path in paths:
        report = ReadReport()
        try:
            for rec in read_records(path, report=report):
                head = _HEADER.decode(rec.data)
                seen.add((rec.topic, head.seq, head.t_ns))
                n += 1
        except (ValueError, OSError, msgspec.DecodeError) as exc:
            log.warning("could not read %s for de-duplication: %s", path, exc)
        if report.truncated:
            log.warning("%s was cut short (writer killed); messages it lost come again from the "
                        "publishers' caches", path.name)
    return n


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
    n_seed = seed_seen(folder, seen)
    if n_seed:
        log.info("%d messages already recorded will not be recorded again", n_seed)
    recorders: dict[str, RotatingRecorder] = {}

    def recorder_for(scale: str) -> RotatingRecorder:
        # One set of rotated files per scale, so a store serving many scales keeps them apart.
        rec = recorders.get(scale)
        if rec is None:
            rec = recorders[scale] = RotatingRecorder(
                folder, scale, rotate_s=st.rotate_s, rotate_bytes=int(st.rotate_mb * 2**20),
                flush_s=st.flush_s)
        return rec
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=100_000)

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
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

    prefix = farm_prefix(b.farm) if st.all_scales else scale_prefix(b.farm, b.scale)
    sub = bus.declare_subscriber(session, prefix, on_sample, recover=True)
    queryables = [
        session.declare_queryable(KEYS["reference"].expr(b.farm, tag="*"), on_reference),
        session.declare_queryable(KEYS["cow_history"].expr(b.farm, tag="*"), on_history),
        session.declare_queryable(KEYS["herd_latest"].expr(b.farm), on_latest),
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
        if not seen.add((topic, head.seq, head.t_ns)):
            health.count("duplicates_skipped")
            return
        recorder = recorder_for(topic.split("/")[2])
        if recorder.write(topic, key.message.SCHEMA, data, head.t_ns, head.t_ns, head.seq):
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
    try:
        while not stop.is_set():
            try:
                handle(*inbox.get(timeout=0.2))
            except queue.Empty:
                pass
            for recorder in recorders.values():
                recorder.tick()
            if db_failing:
                store_pending()
            health.tick()
        sub.undeclare()
        while True:
            try:
                handle(*inbox.get_nowait())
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
