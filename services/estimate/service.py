"""The estimate service shell: crossings in, weights out.

Each crossing is weighed once. A crossing is known by its scale, its section
``[t_on_ns, t_off_ns)`` and its tag: sections of one scale follow each other, so a crossing whose
section lies mostly (more than half of the shorter one) inside a section already weighed, with
the same tag, is that crossing again (:class:`Weighed`; a cow whose read was missed is published
in a read cow's section with no tag, and is another crossing unless she weighed the same
samples). It comes again when segment restarts and segments what acquire still caches
(``services/segment/service.py``), also found from a later start (its first, partial section)
or closed early by a stop (``flush``).

A restarted estimate fetches the crossings segment's publisher still caches (5000) and weighs
those it has not weighed, so the crossings that closed while it was down get their weight.
What its previous run had weighed already is weighed again: the same crossing gives the same
weight with the same ``(scale, crossing_index, t_ns)``, which store and ``walkweigh up`` keep
once.
"""

from __future__ import annotations

import argparse
import bisect
import logging
import queue
import threading
from collections import deque
from collections.abc import Mapping

import numpy as np

from services.estimate.weigh import resolve_method, use_models, weigh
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

log = logging.getLogger("walkweigh.estimate")

#: Sections remembered per scale: more than segment's cache can send again.
SECTIONS_REMEMBERED = 20_000
#: Sections looked at before a crossing's once one ends before it starts (:meth:`Weighed.seen`).
LOOK_BEHIND = 4


def weight_message(c: m.Crossing, method: str, seq: int) -> m.Weight:
    """The weight of one crossing message."""
    est = weigh(np.asarray(c.samples_kg, dtype=np.float64), c.rate_hz, c.status, method, c.crowded)
    return m.Weight(seq=seq, t_ns=c.t_ns, scale=c.scale, crossing_index=c.index, tag=c.tag,
                    weight_kg=est.weight_kg, uncertainty_kg=est.uncertainty_kg, status=est.status,
                    method=est.method, crowded=c.crowded)


class Weighed:
    """The sections of the crossings weighed, per scale; the oldest forgotten first.

    One section can hold more than one crossing: a cow whose read was missed, found in a read
    cow's section, is published as a crossing of her own with no tag (before the read cow's
    when she led her on, after it when she followed her off). Two crossings are the same one
    when their sections overlap by more than half of the shorter and they carry the same tag,
    or, one tag being missing (a restart's first, partial section may have lost the read),
    when they weighed the same samples (their chosen intervals overlap by more than half of
    the shorter) or the later one, with no tag, weighed none (unweighable: it brings nothing
    new).

    Parameters
    ----------
    limit : int
        Sections remembered per scale (> 0).
    """

    def __init__(self, limit: int = SECTIONS_REMEMBERED) -> None:
        if limit <= 0:
            raise ValueError(f"limit must be > 0, got {limit!r}")
        self._limit = limit
        self._starts: dict[str, list[int]] = {}
        self._entries: dict[str, list[tuple[int, int, str | None, int, int]]] = {}
        self._order: dict[str, deque[tuple[int, int, str | None, int, int]]] = {}

    def seen(self, scale: str, t_on_ns: int, t_off_ns: int, tag: str | None = None,
             chosen: tuple[int, int] = (0, 0)) -> bool:
        """Whether the crossing of section ``[t_on_ns, t_off_ns)`` with ``tag`` and chosen
        interval ``chosen`` (``t_start_ns``, ``t_end_ns``) on ``scale`` was weighed already.
        """
        starts, entries = self._starts.get(scale, []), self._entries.get(scale, [])
        j = bisect.bisect_left(starts, t_off_ns) - 1
        behind = 0
        # Sections follow each other, so their ends grow with their starts; a few more are
        # looked at past the first that ends before this one starts, in case one ran long.
        while j >= 0 and behind < LOOK_BEHIND:
            on, off, other, c0, c1 = entries[j]
            if other == tag:
                if _mostly(on, off, t_on_ns, t_off_ns):
                    return True
            elif (other is None or tag is None) and (
                    _mostly(c0, c1, *chosen)
                    or (tag is None and chosen[1] <= chosen[0]
                        and _mostly(on, off, t_on_ns, t_off_ns))):
                return True
            if off <= t_on_ns:
                behind += 1
            j -= 1
        return False

    def add(self, scale: str, t_on_ns: int, t_off_ns: int, tag: str | None = None,
            chosen: tuple[int, int] = (0, 0)) -> None:
        """Remember the section of a crossing weighed (the arguments of :meth:`seen`)."""
        starts = self._starts.setdefault(scale, [])
        entries = self._entries.setdefault(scale, [])
        order = self._order.setdefault(scale, deque())
        entry = (int(t_on_ns), int(t_off_ns), tag, int(chosen[0]), int(chosen[1]))
        i = bisect.bisect_right(starts, t_on_ns)
        starts.insert(i, t_on_ns)
        entries.insert(i, entry)
        order.append(entry)
        if len(order) > self._limit:
            oldest = order.popleft()
            k = bisect.bisect_left(starts, oldest[0])
            while entries[k] != oldest:
                k += 1
            del starts[k], entries[k]

    def __len__(self) -> int:
        return sum(len(s) for s in self._starts.values())


def _mostly(a0: int, a1: int, b0: int, b1: int) -> bool:
    """True if ``[a0, a1)`` and ``[b0, b1)`` overlap by more than half of the shorter one
    (never for an empty interval).
    """
    if a1 <= a0 or b1 <= b0:
        return False
    overlap = min(a1, b1) - max(a0, b0)
    return overlap > 0 and 2 * overlap > min(a1 - a0, b1 - b0)


def main(session, settings: Settings, stop: threading.Event) -> int:
    """Weigh every crossing until ``stop`` is set."""
    b = settings.bus
    method = resolve_method(settings.estimate.method)
    use_models(settings.estimate.models_dir)
    health = Health(session, settings, "estimate")
    pub = bus.Publisher(session, KEYS["weights"].expr(b.farm, b.scale))
    inbox: queue.Queue[m.Crossing] = queue.Queue(maxsize=10_000)
    weighed = Weighed()
    fetched = False  # a cache fetch brought something
    first = True  # no live crossing seen yet

    def on_error(key: str, exc: Exception) -> None:
        health.count("rejected_payload")
        log.warning("rejected a payload on %s: %s", key, exc)

    crossings_key = KEYS["crossings"].expr(b.farm, b.scale)
    sub = bus.subscribe(session, crossings_key, m.Crossing, lambda key, msg: inbox.put(msg), on_error)
    health.set("ok", f"method {method}")

    def weigh_once(c: m.Crossing) -> bool:
        key = (c.scale, c.t_on_ns, c.t_off_ns, c.tag, (c.t_start_ns, c.t_end_ns))
        if weighed.seen(*key):
            health.count("crossings_duplicate")
            return False
        weighed.add(*key)
        w = weight_message(c, method, pub.next_seq())
        pub.put(w)
        health.count("weights_out")
        health.count(f"weights_{w.status}")
        return True

    def catch_up() -> None:
        """Weigh what segment's cache holds and was not weighed here, oldest first."""
        nonlocal fetched
        cached = bus.fetch_cached(session, crossings_key, m.Crossing, stop, on_error)
        if not cached:
            return
        fetched = True
        n = 0
        for c in sorted(cached, key=lambda c: (c.scale, c.t_on_ns)):
            n += weigh_once(c)
            health.tick()
        health.count("crossings_recovered", n)
        log.info("weighed %d of the %d crossings segment's cache held", n, len(cached))

    def handle(c: m.Crossing) -> None:
        nonlocal first
        if first and not fetched and c.seq > 0:
            # The first crossing seen was not its publisher's first: a restart whose fetch,
            # right after the session opened, reached no cache. It is reachable now.
            catch_up()
        first = False
        weigh_once(c)

    try:
        catch_up()
        work_inbox(inbox, handle, stop, health.tick)
    finally:
        sub.undeclare()
        health.set("ok", "stopped")
    return 0


def add_args(parser: argparse.ArgumentParser) -> None:
    """Flags of ``walkweigh estimate``."""
    add_common_args(parser)
    parser.add_argument("--method", help="estimator (default: the one chosen by measurement)")


def run(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    """``walkweigh estimate``."""
    return run_service("estimate", main, args, environ, {"estimate": {"method": args.method}})
