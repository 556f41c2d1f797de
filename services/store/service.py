"""The store service shell: record every key to MCAP, every weight to the database, answer queries."""

from __future__ import annotations

import argparse
import logging
import queue
import threading
from collections.abc import Mapping
from pathlib import Path

import msgspec
import zenoh

from services.store.db import Database, Weighing
from shared import bus
from shared import messages as m
from shared.config import Settings
from shared.keys import KEYS, key_for_topic, scale_prefix
from shared.recording import RotatingRecorder
from shared.service import (
    Health,
    add_common_args,
    settings_from_args,
    setup_logging,
    stop_on_signals,
)

log = logging.getLogger("walkweigh.store")


def recordings_dir(settings: Settings) -> Path:
    """Folder of the MCAP recordings."""
    return Path(settings.store.data_dir) / "recordings"


class _Header(msgspec.Struct):
    seq: int = 0
    t_ns: int = 0


_HEADER = msgspec.json.Decoder(_Header)


def main(session, settings: Settings, stop: threading.Event) -> int:
    """Record and store until ``stop`` is set; then finish the recording."""
    b, st = settings.bus, settings.store
    health = Health(session, settings, "store")
    db = Database(st.database_path())
    db_lock = threading.Lock()
    recorder = RotatingRecorder(recordings_dir(settings), b.scale, rotate_s=st.rotate_s,
                                rotate_bytes=int(st.rotate_mb * 2**20), flush_s=st.flush_s)
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=100_000)

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            health.count("dropped_inbox_full")

    def on_reference(q: zenoh.Query) -> None:
        tag = str(q.key_expr).rsplit("/", 1)[-1]
        with db_lock:
            kg, source = db.reference_weight(tag)
        reply = m.ReferenceWeight(seq=0, t_ns=0, tag=tag, weight_kg=kg, source=source)
        health.count("reference_replies")
        q.reply(q.key_expr, m.encode(reply))

    sub = session.declare_subscriber(scale_prefix(b.farm, b.scale), on_sample)
    qbl = session.declare_queryable(KEYS["reference"].expr(b.farm, tag="*"), on_reference)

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
        recorder.write(topic, key.message.SCHEMA, data, head.t_ns, head.t_ns, head.seq)
        health.count("recorded")
        if key.name == "weights":
            try:
                w = m.decode(m.Weight, data)
            except msgspec.ValidationError as exc:
                health.count("rejected_payload")
                log.warning("bad weight on %s: %s", topic, exc)
                return
            assert isinstance(w, m.Weight)
            with db_lock:
                new = db.add_weighings([Weighing(
                    tag=w.tag, t_ns=w.t_ns, scale=w.scale, crossing_index=w.crossing_index,
                    weight_kg=w.weight_kg, uncertainty_kg=w.uncertainty_kg, method=w.method,
                    status=w.status, crowded=w.crowded,
                    recording=recorder.current.name if recorder.current else "")])
            health.count("weights_stored" if new else "weights_duplicate")

    health.set("ok", f"recording to {recordings_dir(settings)}")
    try:
        while not stop.is_set():
            try:
                handle(*inbox.get(timeout=0.2))
            except queue.Empty:
                pass
            recorder.tick()
            health.tick()
        sub.undeclare()
        while True:
            try:
                handle(*inbox.get_nowait())
            except queue.Empty:
                break
    finally:
        qbl.undeclare()
        recorder.close()
        db.close()
    return 0


def add_args(parser: argparse.ArgumentParser) -> None:
    """Flags of ``walkweigh store``."""
    add_common_args(parser)


def run(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    """``walkweigh store``."""
    settings = settings_from_args(args, environ)
    setup_logging(settings.log_level, "store", args.log_json)
    stop = stop_on_signals()
    with bus.open_session(settings.bus) as session:
        return main(session, settings, stop)
