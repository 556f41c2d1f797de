"""The segment service shell: samples and tag reads in, crossings and detector traces out.

Bus callbacks only enqueue; one worker thread feeds the :class:`Segmenter` core, so the core
sees one ordered stream and reference-weight queries never run inside a Zenoh callback.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
from collections.abc import Callable, Mapping

import numpy as np

from services.segment.crossings import Crossing
from services.segment.stream import SegmentStream
from shared import bus
from shared import messages as m
from shared.config import Settings
from shared.keys import KEYS
from shared.service import (
    Health,
    add_common_args,
    run_service,
    work_inbox,
)

log = logging.getLogger("walkweigh.segment")


def crossing_message(c: Crossing, scale: str, seq: int) -> m.Crossing:
    """The bus message of one crossing found by the core."""
    return m.Crossing(
        seq=seq, t_ns=int(c.t_off_ns), scale=scale, index=int(c.index), tag=c.tag,
        tag_source=c.tag_source, t_on_ns=int(c.t_on_ns), t_off_ns=int(c.t_off_ns),
        t_start_ns=int(c.t_start_ns), t_end_ns=int(c.t_end_ns), stages=list(c.stages),
        crowded=bool(c.crowded), status=c.status, reason=c.reason, rate_hz=float(c.rate_hz),
        samples_kg=[float(x) for x in np.asarray(c.samples_kg, dtype=np.float64)])


class _ReferenceCache:
    """Reference weights asked of store, remembered for the session."""

    def __init__(self, ask: Callable[[str], float | None]) -> None:
        self._ask = ask
        self._known: dict[str, float | None] = {}

    def __call__(self, tag: str) -> float | None:
        if tag not in self._known:
            self._known[tag] = self._ask(tag)
        return self._known[tag]


def main(session, settings: Settings, stop: threading.Event) -> int:
    """Segment until ``stop`` is set, then close what is open and publish it."""
    b = settings.bus
    health = Health(session, settings, "segment")
    crossings_pub = bus.Publisher(session, KEYS["crossings"].expr(b.farm, b.scale))
    trace_pub = bus.Publisher(session, KEYS["trace"].expr(b.farm, b.scale))
    inbox: queue.Queue[m.Message] = queue.Queue(maxsize=10_000)

    def ask(tag: str) -> float | None:
        reply = bus.query(session, KEYS["reference"].expr(b.farm, tag=tag), m.ReferenceWeight,
                          settings.segment.reference_timeout_s)
        health.count("reference_queries")
        return reply.weight_kg if isinstance(reply, m.ReferenceWeight) else None

    stream = SegmentStream(settings.segment.min_alone_s, settings.segment.long_crossing_s,
                           _ReferenceCache(ask))
    expected_index: int | None = None

    def on_error(key: str, exc: Exception) -> None:
        health.count("rejected_payload")
        log.warning("rejected a payload on %s: %s", key, exc)

    def enqueue(key: str, msg: m.Message) -> None:
        inbox.put(msg)

    subs = [
        bus.subscribe(session, KEYS["samples"].expr(b.farm, b.scale), m.SampleBatch, enqueue, on_error),
        bus.subscribe(session, KEYS["tags"].expr(b.farm, b.scale), m.TagRead, enqueue, on_error),
    ]

    def emit(found: list[Crossing]) -> None:
        for c in found:
            crossings_pub.put(crossing_message(c, b.scale, crossings_pub.next_seq()))
            health.count("crossings_out")
            health.count(f"crossings_{c.status}")
        seg = stream.segmenter
        if seg is None:
            return
        t, filt, det = seg.drain_trace()
        tr = seg.drain_transients()
        if len(t):
            trace_pub.put(m.DetectorTrace(
                seq=trace_pub.next_seq(), t_ns=int(t[0]), scale=b.scale,
                sample_t_ns=[int(x) for x in t], filtered_kg=[float(x) for x in filt],
                detector=[float(x) for x in det], transients_t_ns=[int(x) for x in tr]))

    reported = {"samples_not_finite": 0, "gaps": 0, "stray_tags": 0, "late_tags": 0}

    def count_rejections() -> None:
        # The core counts what it rejects (NaN/inf samples, time gaps or steps backwards, tags
        # with no cow); the health counters carry the increments.
        seg = stream.segmenter
        if seg is None:
            return
        now = {"samples_not_finite": seg.n_nonfinite, "gaps": seg.n_gaps,
               "stray_tags": seg.n_stray_tags, "late_tags": seg.n_late_tags}
        for name, n in now.items():
            if n > reported[name]:
                health.count(name, n - reported[name])
                reported[name] = n

    def handle(msg: m.Message) -> None:
        nonlocal expected_index
        if isinstance(msg, m.SampleBatch):
            if expected_index is not None and msg.first_index != expected_index:
                health.count("sample_gaps")
                log.warning("sample gap: expected index %d, got %d", expected_index, msg.first_index)
            expected_index = msg.first_index + len(msg.force_kg)
            health.count("samples_in", len(msg.force_kg))
            # The rate the timestamps show, not only the declared one (shared with process).
            rate = m.batch_rate_hz(msg)
            if rate != msg.rate_hz and stream.segmenter is None:
                health.count("rate_mismatch")
                log.warning("samples declared at %g Hz arrive at %.4g Hz: segmenting at %.4g Hz",
                            msg.rate_hz, rate, rate)
            emit(stream.samples(np.asarray(msg.sample_t_ns, dtype=np.int64),
                                np.asarray(msg.force_kg, dtype=np.float64), rate))
        elif isinstance(msg, m.TagRead):
            health.count("tags_in")
            emit(stream.tag(msg.t_ns, msg.tag))
        count_rejections()

    health.set("ok", "waiting for samples")
    try:
        work_inbox(inbox, handle, stop, health.tick)
        emit(stream.flush())
    finally:
        for s in subs:
            s.undeclare()
        health.set("ok", "stopped")
    return 0


def add_args(parser: argparse.ArgumentParser) -> None:
    """Flags of ``walkweigh segment``."""
    add_common_args(parser)


def run(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    """``walkweigh segment``."""
    return run_service("segment", main, args, environ)
