"""Where acquire's samples and tag reads come from: the simulator, or a recording.

A source is an iterator of :class:`Samples` and :class:`TagEvent` in time order. Pacing to
real time (times a speed factor) is separate (:func:`paced`), so the same source feeds the
live service, a replay at ``--max`` speed, and tests.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from threading import Event

import numpy as np

from services.acquire.simulator import SimParams, SimSession, make_herd, simulate_session

#: Empty platform between two simulated milking groups, s.
GROUP_GAP_S = 20.0


@dataclass(frozen=True)
class Samples:
    """Consecutive force samples.

    Attributes
    ----------
    t_ns : np.ndarray
        int64 epoch ns, shape (n,), non-decreasing.
    force_kg : np.ndarray
        float64, shape (n,).
    flags : np.ndarray or None
        Indicator flags per sample (``shared.messages.FLAG_*``), or None.
    rate_hz : float
        Nominal rate.
    """

    t_ns: np.ndarray
    force_kg: np.ndarray
    rate_hz: float
    flags: np.ndarray | None = None


@dataclass(frozen=True)
class TagEvent:
    """One tag read: ``t_ns`` epoch ns, ``tag`` 15 digits, ``raw`` as the reader sent it."""

    t_ns: int
    tag: str
    raw: str = ""


Event_ = Samples | TagEvent


def sim_herd(seed: int, n_cows: int) -> list[tuple[str, float]]:
    """The simulated herd of a seed: the same cows cross at every milking."""
    return make_herd(seed, n_cows)


def sim_sessions(seed: int, n_cows: int, groups: int, rate_hz: float,
                 t0_ns: int, params: SimParams | None = None) -> Iterator[SimSession]:
    """The simulated milkings: one session per group, the same herd each time.

    Group ``g`` uses simulator seed ``seed * 1009 + g`` and starts ``GROUP_GAP_S`` after the
    previous group's last sample. ``groups == 0`` runs forever. ``params``: the physics
    (default ``SimParams()``); its ``rate_hz`` is replaced by ``rate_hz``.
    """
    herd = sim_herd(seed, n_cows)
    params = dataclasses.replace(params or SimParams(), rate_hz=rate_hz)
    g = 0
    start = t0_ns
    while groups == 0 or g < groups:
        sess = simulate_session(seed * 1009 + g, n_cows=n_cows, params=params, herd=herd, t0_ns=start)
        yield sess
        start = int(sess.t0_ns + round(len(sess.force_kg) / sess.rate_hz * 1e9) + GROUP_GAP_S * 1e9)
        g += 1


def session_events(sess: SimSession, batch: int) -> Iterator[Event_]:
    """Events of one simulated session: sample batches with tag reads at their times."""
    t_ns = sess.t_ns
    tag_ns = sess.t0_ns + np.round(np.asarray(sess.tag_t_s) * 1e9).astype(np.int64)
    k = 0
    for i in range(0, len(t_ns), batch):
        j = min(i + batch, len(t_ns))
        while k < len(tag_ns) and tag_ns[k] <= t_ns[j - 1]:
            yield TagEvent(int(tag_ns[k]), sess.tag_ids[k], sess.tag_ids[k])
            k += 1
        yield Samples(t_ns[i:j], np.asarray(sess.force_kg[i:j], dtype=np.float64), sess.rate_hz)
    for k2 in range(k, len(tag_ns)):
        yield TagEvent(int(tag_ns[k2]), sess.tag_ids[k2], sess.tag_ids[k2])


def simulated(seed: int, n_cows: int, groups: int, rate_hz: float, t0_ns: int,
              batch: int) -> Iterator[Event_]:
    """All events of the simulated scale."""
    for sess in sim_sessions(seed, n_cows, groups, rate_hz, t0_ns):
        yield from session_events(sess, batch)


def recorded(path: str | Path) -> Iterator[Event_]:
    """Raw samples and tag reads of an MCAP recording, in time order (foreign and damaged
    messages skipped and counted, as for ``walkweigh process``).
    """
    from shared import messages as m
    from shared.recording import raw_inputs

    for msg in raw_inputs(path):
        if isinstance(msg, m.SampleBatch):
            flags = np.asarray(msg.flags, dtype=np.int64) if msg.flags else None
            yield Samples(np.asarray(msg.sample_t_ns, dtype=np.int64),
                          np.asarray(msg.force_kg, dtype=np.float64), msg.rate_hz, flags)
        else:
            yield TagEvent(msg.t_ns, msg.tag, msg.raw)


def event_time_ns(ev: Event_) -> int:
    """Time of an event: a tag's read time, a batch's last sample."""
    return ev.t_ns if isinstance(ev, TagEvent) else int(ev.t_ns[-1])


def paced(events: Iterable[Event_], speed: float, stop: Event,
          clock=time.monotonic) -> Iterator[Event_]:
    """Release events when their time comes, ``speed`` times faster than real time.

    ``speed == inf`` releases them as fast as they are consumed.
    """
    start_wall: float | None = None
    start_ns = 0
    for ev in events:
        if stop.is_set():
            return
        t = event_time_ns(ev)
        if start_wall is None:
            start_wall, start_ns = clock(), t
        if np.isfinite(speed):
            due = start_wall + (t - start_ns) / 1e9 / speed
            delay = due - clock()
            if delay > 0 and stop.wait(delay):
                return
        yield ev
