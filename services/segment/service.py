"""The segment service shell: samples and tag reads in, crossings and detector traces out.

Bus callbacks only enqueue; one worker thread feeds the :class:`Segmenter` core, so the core
sees one ordered stream and reference-weight queries never run inside a Zenoh callback.

A restarted segment loses nothing acquire still holds: before it takes live input it fetches
the sample batches and tag reads acquire's publishers keep in their caches
(:func:`shared.bus.fetch_cached`, 5000 messages per key) and segments them again from the oldest, in
time order, so the crossing that was open when it died, and those that closed while it was
down, are found as if it had never stopped. Crossings it had published already come out again;
estimate recognises them by the stretch their sections cover (``services/estimate/service.py``),
store by their section's end, and records them once.
The core gives the same crossings for any chunking, and its zero tracker forgets where it
started once the platform has been empty a few seconds: from the start of the session a
crossing found again has the same section times; from a cache that starts mid-session its
bounds can be a sample off, and the first one is partial. It fetches again
when the first live message shows a publisher that published before it (the first fetch, right
after the session opens, can reach no cache yet). What comes both from a cache and live is fed
once. Detector traces are not published for what it segments from the caches (its previous
run published most of them; the trace of the time it was down is missing from the viewer and
the recording).

What the core learned of the scale (where the antenna reads, how a lone cow's load swings) is
kept in the data folder (:func:`learned_file`) whenever it changes, and a restart starts from it.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from services.segment.crossings import Crossing, describe_learned
from services.segment.stream import SegmentStream, read_learned_file, write_learned_file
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


#: Tag reads remembered to feed each read once (a cache and the live stream both bring it).
TAGS_REMEMBERED = 10_000


#: How long a reference weight asked of store is used before it is asked again, s. Store's answer
#: follows her weighings (the median of her latest good ones), and a cow without one gets one
#: from her first lone pass; a segment runs for weeks, so a first answer kept for good would
#: freeze her reference (or its absence). A cow crosses once a milking: one query a pass.
REFERENCE_MAX_AGE_S = 300.0


class ReferenceCache:
    """Reference weights asked of store, each used for ``max_age_s`` before it is asked again.

    Parameters
    ----------
    ask : callable
        ``tag -> kg or None``: the query to store (None also when it did not answer).
    max_age_s : float
        How long an answer, None included, is used, s (> 0).
    clock : callable
        Monotonic seconds.
    """

    def __init__(self, ask: Callable[[str], float | None], max_age_s: float = REFERENCE_MAX_AGE_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not max_age_s > 0:
            raise ValueError(f"max_age_s must be > 0, got {max_age_s!r}")
        self._ask = ask
        self._max_age_s = max_age_s
        self._clock = clock
        self._known: dict[str, tuple[float, float | None]] = {}

    def __call__(self, tag: str) -> float | None:
        """Her reference weight, kg, or None; asked of store when the answer is old or missing."""
        now = self._clock()
        hit = self._known.get(tag)
        if hit is None or now - hit[0] >= self._max_age_s:
            hit = self._known[tag] = (now, self._ask(tag))
        return hit[1]


def learned_file(settings: Settings) -> Path | None:
    """Where the segment service keeps what it learned of its scale (None: ``keep_learned`` off)."""
    if not settings.segment.keep_learned:
        return None
    b = settings.bus
    return Path(settings.store.data_dir) / f"segmenter-{b.farm}-{b.scale}.json"


def _resume(path: Path | None, health: Health) -> dict[str, object] | None:
    """The learned state kept in ``path``; a bad file is set aside (``.rejected``) and told."""
    if path is None:
        return None
    try:
        state = read_learned_file(path)
    except (ValueError, OSError) as exc:
        health.count("learned_state_rejected")
        bad = path.with_name(path.name + ".rejected")
        try:
            os.replace(path, bad)
        except OSError:
            bad = path
        log.warning("%s; kept as %s, learning the scale afresh", exc, bad)
        return None
    if state is not None:
        log.info("resuming what the segmenter learned of this scale (%s): %d read phase(s), "
                 "%d swing(s) of alone stages; delete the file after moving the antenna",
                 path, len(state["read_phases"]), len(state["lone_swing"]))  # type: ignore[arg-type]
    return state


def main(session, settings: Settings, stop: threading.Event) -> int:
    """Segment until ``stop`` is set, then close what is open and publish it."""
    b = settings.bus
    health = Health(session, settings, "segment")
    state_path = learned_file(settings)
    kept = _resume(state_path, health)
    crossings_pub = bus.Publisher(session, KEYS["crossings"].expr(b.farm, b.scale))
    trace_pub = bus.Publisher(session, KEYS["trace"].expr(b.farm, b.scale))
    inbox: queue.Queue[m.Message] = queue.Queue(maxsize=10_000)

    def ask(tag: str) -> float | None:
        reply = bus.query(session, KEYS["reference"].expr(b.farm, tag=tag), m.ReferenceWeight,
                          settings.segment.reference_timeout_s)
        health.count("reference_queries")
        return reply.weight_kg if isinstance(reply, m.ReferenceWeight) else None

    stream = SegmentStream.from_settings(settings.segment, ReferenceCache(ask), learned_state=kept)
    expected_index: int | None = None
    last_t: int | None = None  # time of the newest sample fed
    tags_fed: set[tuple[int, str]] = set()
    tags_order: deque[tuple[int, str]] = deque()
    recovering = False  # feeding what a cache held: traces were published before, or are stale
    fetched = False  # a cache fetch brought samples

    def on_error(key: str, exc: Exception) -> None:
        health.count("rejected_payload")
        log.warning("rejected a payload on %s: %s", key, exc)

    def enqueue(key: str, msg: m.Message) -> None:
        inbox.put(msg)

    samples_key = KEYS["samples"].expr(b.farm, b.scale)
    tags_key = KEYS["tags"].expr(b.farm, b.scale)
    subs = [
        bus.subscribe(session, samples_key, m.SampleBatch, enqueue, on_error),
        bus.subscribe(session, tags_key, m.TagRead, enqueue, on_error),
    ]

    told: tuple[object, ...] = ()

    def tell_learned() -> None:
        # the technician's log says when the segmenter's view of the scale changes: where the
        # antenna reads, the one-plateau tolerances (not every new leader's phase)
        nonlocal told
        seg = stream.segmenter
        if seg is None:
            return
        got = seg.learned()
        key = (got["read_phase"] is None, got["read_at_step_on"],
               round(float(got["plateau_split_rel"]), 3), round(float(got["plateau_tol_rel"]), 3))
        if key != told:
            told = key
            log.info("segmenter learned: %s", describe_learned(got))

    def keep_learned() -> None:
        # what was learned survives a restart: written when it changed (at most once a
        # crossing, a few kB), atomically
        nonlocal kept
        state = stream.learned_state()
        if state_path is None or state is None or state == kept:
            return
        try:
            write_learned_file(state_path, state)
        except OSError as exc:
            health.count("learned_state_unsaved")
            log.warning("could not keep the learned state in %s: %s", state_path, exc)
        else:
            kept = state

    def emit(found: list[Crossing]) -> None:
        if found:
            tell_learned()
            keep_learned()
        for c in found:
            crossings_pub.put(crossing_message(c, b.scale, crossings_pub.next_seq()))
            health.count("crossings_out")
            health.count(f"crossings_{c.status}")
            if recovering:
                health.count("crossings_recovered")
        seg = stream.segmenter
        if seg is None:
            return
        t, filt, det = seg.drain_trace()
        tr = seg.drain_transients()
        if len(t) and not recovering:
            trace_pub.put(m.DetectorTrace(
                seq=trace_pub.next_seq(), t_ns=int(t[0]), scale=b.scale,
                sample_t_ns=[int(x) for x in t], filtered_kg=[float(x) for x in filt],
                detector=[float(x) for x in det], transients_t_ns=[int(x) for x in tr]))

    reported: dict[str, int] = {}

    def count_rejections() -> None:
        # The core counts what it rejects or repairs (NaN/inf samples, bridged holes, time
        # gaps or steps backwards, tags with no cow); the health counters carry the increments.
        seg = stream.segmenter
        if seg is None:
            return
        for name, n in seg.counts().items():
            if n > reported.get(name, 0):
                health.count(name, n - reported.get(name, 0))
                reported[name] = n

    def feed_batch(msg: m.SampleBatch) -> bool:
        """Segment one batch; False if it was fed already (it came from a cache and live)."""
        nonlocal expected_index, last_t
        if not msg.sample_t_ns:
            return False
        if (expected_index is not None and last_t is not None and msg.first_index < expected_index
                and msg.sample_t_ns[-1] <= last_t):
            # Behind both the index and the time fed: a batch seen before, not a restarted
            # source (whose index starts again at 0 with later times).
            health.count("batches_duplicate")
            return False
        if expected_index is not None and msg.first_index != expected_index:
            health.count("sample_gaps")
            log.warning("sample gap: expected index %d, got %d", expected_index, msg.first_index)
        expected_index = msg.first_index + len(msg.force_kg)
        last_t = msg.sample_t_ns[-1] if last_t is None else max(last_t, msg.sample_t_ns[-1])
        health.count("samples_in", len(msg.force_kg))
        # The rate the timestamps show, not only the declared one (shared with process).
        rate = m.batch_rate_hz(msg)
        if rate != msg.rate_hz and stream.segmenter is None:
            health.count("rate_mismatch")
            log.warning("samples declared at %g Hz arrive at %.4g Hz: segmenting at %.4g Hz",
                        msg.rate_hz, rate, rate)
        emit(stream.samples(np.asarray(msg.sample_t_ns, dtype=np.int64),
                            np.asarray(msg.force_kg, dtype=np.float64), rate))
        return True

    def feed_tag(msg: m.TagRead) -> bool:
        """Hand one tag read to the core; False if it was fed already."""
        ident = (msg.t_ns, msg.tag)
        if ident in tags_fed:
            health.count("tags_duplicate")
            return False
        tags_fed.add(ident)
        tags_order.append(ident)
        if len(tags_order) > TAGS_REMEMBERED:
            tags_fed.discard(tags_order.popleft())
        health.count("tags_in")
        emit(stream.tag(msg.t_ns, msg.tag))
        return True

    def catch_up() -> None:
        """Segment what acquire's caches hold, oldest first, samples and tags in time order."""
        nonlocal recovering, fetched
        batches = bus.fetch_cached(session, samples_key, m.SampleBatch, stop, on_error)
        tags = bus.fetch_cached(session, tags_key, m.TagRead, stop, on_error)
        if not batches and not tags:
            return
        # what a later fetch is for (handle) is the samples: one that reached only the tag
        # cache (the sample cache's route not known yet) is not done; tags come again deduped
        fetched = bool(batches)
        # A tag read before the samples of its time, as the live stream brings them; the core
        # takes any order within its tag lateness, so this is the order of a recording.
        events = sorted([*((x.sample_t_ns[0] if x.sample_t_ns else x.t_ns, 1, x.first_index, x)
                           for x in batches), *((x.t_ns, 0, 0, x) for x in tags)],
                        key=lambda e: e[:3])
        n_samples = n_tags = 0
        recovering = True
        try:
            for *_, msg in events:
                if isinstance(msg, m.SampleBatch):
                    n_samples += len(msg.force_kg) if feed_batch(msg) else 0
                else:
                    n_tags += feed_tag(msg)
                count_rejections()
                health.tick()
        finally:
            recovering = False
        health.count("samples_recovered", n_samples)
        health.count("tags_recovered", n_tags)
        log.info("segmented again what the caches held: %d samples, %d tag reads, %d crossings",
                 n_samples, n_tags, health.counters["crossings_recovered"])

    def handle(msg: m.Message) -> None:
        if isinstance(msg, m.SampleBatch):
            if not fetched and expected_index is None and (msg.first_index > 0 or msg.seq > 0):
                # The stream began before this segmenter: a restart whose first fetch, right
                # after the session opened, reached no cache. The publisher is reachable now.
                catch_up()
            feed_batch(msg)
        elif isinstance(msg, m.TagRead):
            feed_tag(msg)
        count_rejections()

    health.set("ok", "waiting for samples")
    try:
        catch_up()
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
