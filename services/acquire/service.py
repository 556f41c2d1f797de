"""The acquire service shell: a source of samples and tag reads wired to the bus."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.acquire import sources
from shared import bus
from shared import messages as m
from shared.bus import Publisher
from shared.config import Settings
from shared.keys import KEYS
from shared.service import (
    Health,
    add_common_args,
    run_service,
)

log = logging.getLogger("walkweigh.acquire")


def events_for(settings: Settings, stop: threading.Event | None = None, health: Health | None = None,
               config_path: str | None = None, sim_t0_ns: int | None = None) -> Iterable[sources.Event_]:
    """The configured source's events (the simulator and replays unpaced; hardware live).

    ``sim_t0_ns`` is the simulated scale's time origin (epoch ns; default: now).
    """
    a = settings.acquire
    if a.source == "sim":
        t0 = time.time_ns() if sim_t0_ns is None else int(sim_t0_ns)
        return sources.simulated(a.sim_seed, a.sim_cows, a.sim_groups, a.sim_rate_hz, t0,
                                 a.batch_samples)
    if a.source == "replay":
        if not a.replay_file:
            raise ValueError("acquire.source = replay needs acquire.replay_file")
        return sources.recorded(a.replay_file)
    from services.acquire.hardware import hardware_events

    def on_port_health(port: str, h) -> None:
        if health is None:
            return
        for name in ("bytes_in", "frames_ok", "frames_rejected", "discarded_bytes", "reconnects", "gaps"):
            health.counters[f"{port}_{name}"] = getattr(h, name)
        health.set("ok" if h.state == "ok" else "degraded", f"{port} {h.url}: {h.state} ({h.detail})")

    return hardware_events(settings, stop or threading.Event(), on_port_health, config_path)


class AcquirePublisher:
    """Turns source events into bus messages: samples batched, tags as reads.

    Samples keep a running index so consumers detect gaps; a batch never has time going
    backwards (a sample older than the last published one is dropped and counted).
    """

    def __init__(self, session, settings: Settings, health: Health) -> None:
        b = settings.bus
        self.scale = b.scale
        self._samples = Publisher(session, KEYS["samples"].expr(b.farm, b.scale))
        self._tags = Publisher(session, KEYS["tags"].expr(b.farm, b.scale))
        self._health = health
        self._index = 0
        self._last_ns = -1

    def skip(self, n: int) -> None:
        """Account for ``n`` samples the source produced that were never published.

        The running index moves on, so consumers see the gap (a restarted acquire that
        continues a timeline, :class:`Timeline`).
        """
        if n < 0:
            raise ValueError(f"cannot skip a negative number of samples ({n})")
        self._index += n

    @property
    def index(self) -> int:
        """End (exclusive) of the sample indices published (or skipped) so far."""
        return self._index

    def wait_subscribers(self, timeout_s: float) -> bool:
        """Wait until samples and tags have subscribers (so the first crossing is not lost)."""
        return self._samples.wait_matching(timeout_s) and self._tags.wait_matching(timeout_s)

    def publish(self, ev: sources.Event_) -> None:
        """Publish one event."""
        if isinstance(ev, sources.TagEvent):
            self._tags.put(m.TagRead(seq=self._tags.next_seq(), t_ns=ev.t_ns, scale=self.scale,
                                     tag=ev.tag, raw=ev.raw))
            self._health.count("tags_out")
            return
        t_ns = np.asarray(ev.t_ns, dtype=np.int64)
        keep = np.ones(len(t_ns), dtype=bool)
        if len(t_ns):
            # Time must never go backwards on the bus: drop (and count) what does.
            running = np.maximum.accumulate(np.concatenate(([self._last_ns], t_ns)))[:-1]
            keep = t_ns >= running
        dropped = int((~keep).sum())
        if dropped:
            self._health.count("rejected_time_backwards", dropped)
            log.warning("dropped %d samples whose time went backwards", dropped)
        t_ns = t_ns[keep]
        if not len(t_ns):
            return
        force = np.asarray(ev.force_kg, dtype=np.float64)[keep]
        bad = int((~np.isfinite(force)).sum())
        if bad:
            self._health.count("samples_not_finite", bad)
        flags = [] if ev.flags is None else [int(x) for x in np.asarray(ev.flags)[keep]]
        self._samples.put(m.SampleBatch(
            seq=self._samples.next_seq(), t_ns=int(t_ns[0]), scale=self.scale,
            rate_hz=float(ev.rate_hz), sample_t_ns=t_ns.tolist(),
            force_kg=[x if math.isfinite(x) else None for x in force.tolist()],
            flags=flags, first_index=self._index))
        self._index += len(t_ns)
        self._last_ns = int(t_ns[-1])
        self._health.count("samples_out", len(t_ns))


@dataclass(frozen=True)
class Timeline:
    """Where a paced source (simulator, replay) stands in time, kept across restarts.

    A paced source at ``speed`` is at source time ``source_origin_ns + (now - wall_origin_ns)
    * speed``. A restarted acquire reads this from the file its first run wrote and skips what
    is already past: like a real scale, whose cows do not wait while acquire is down, the
    samples of the down time are lost (a counted gap in the sample index) and none is
    published twice (a replay from the start would weigh every cow of the session again).

    Attributes
    ----------
    wall_origin_ns : int
        Epoch ns at which the first run published its first event.
    source_origin_ns : int
        Source time of that event, ns.
    speed : float
        Multiple of real time (finite, > 0).
    """

    wall_origin_ns: int
    source_origin_ns: int
    speed: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"a timeline needs a finite speed > 0, not {self.speed}")

    def source_now_ns(self, wall_ns: int) -> int:
        """Source time reached at epoch ``wall_ns``, ns."""
        return self.source_origin_ns + int((wall_ns - self.wall_origin_ns) * self.speed)

    @classmethod
    def load(cls, path: str | Path) -> Timeline | None:
        """The timeline in ``path``; None if there is none yet.

        Raises
        ------
        ValueError
            The file exists but is not a timeline.
        """
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            return None
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a timeline file ({exc})") from None
        try:
            return cls(int(data["wall_origin_ns"]), int(data["source_origin_ns"]), float(data["speed"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: not a timeline file ({exc!r})") from None

    def save(self, path: str | Path) -> None:
        """Write the timeline (atomically: a kill leaves the old file or the new one)."""
        tmp = Path(f"{path}.tmp")
        tmp.write_text(json.dumps(dataclasses.asdict(self)))
        os.replace(tmp, path)


def skip_past(events: Iterable[sources.Event_], until_ns: int,
              on_skip: Callable[[int, int], None]) -> Iterator[sources.Event_]:
    """Drop the samples and tag reads older than ``until_ns``; report ``on_skip(samples, tags)``.

    A batch straddling ``until_ns`` keeps its samples from ``until_ns`` on.
    """
    n_samples = n_tags = 0
    reported = False
    for ev in events:
        if not reported:
            if isinstance(ev, sources.TagEvent):
                if ev.t_ns < until_ns:
                    n_tags += 1
                    continue
            else:
                t = np.asarray(ev.t_ns, dtype=np.int64)
                keep = t >= until_ns
                if not keep.all():
                    n_samples += int((~keep).sum())
                    if not keep.any():
                        continue
                    ev = sources.Samples(t[keep], np.asarray(ev.force_kg)[keep], ev.rate_hz,
                                         None if ev.flags is None else np.asarray(ev.flags)[keep])
            reported = True
            on_skip(n_samples, n_tags)
        yield ev
    if not reported:
        on_skip(n_samples, n_tags)


def main(session, settings: Settings, stop: threading.Event,
         events: Iterable[sources.Event_] | None = None, config_path: str | None = None,
         timeline_file: str | None = None) -> int:
    """Publish the configured source until it ends or ``stop`` is set; return an exit code.

    With ``timeline_file`` (``walkweigh up`` passes one) a paced source continues, after a
    restart, where the first run's clock says it is now (:class:`Timeline`).
    """
    health = Health(session, settings, "acquire")
    pub = AcquirePublisher(session, settings, health)
    # Hardware delivers in real time already: no pacing.
    speed = math.inf if settings.acquire.source == "serial" else settings.acquire.speed
    if not pub.wait_subscribers(5.0):
        log.warning("no subscriber to the samples yet: publishing anyway")
    timeline = None
    if timeline_file and events is None and settings.acquire.source != "serial" and math.isfinite(speed):
        timeline = Timeline.load(timeline_file)
    if events is not None:
        src: Iterable[sources.Event_] = events
    elif timeline is not None and settings.acquire.source == "sim":
        src = events_for(settings, stop, health, config_path, sim_t0_ns=timeline.source_origin_ns)
    else:
        src = events_for(settings, stop, health, config_path)
    if timeline is not None:
        until = timeline.source_now_ns(time.time_ns())

        def on_skip(n_samples: int, n_tags: int) -> None:
            # The first run published the beginning of these; the rest, up to here, was lost
            # while acquire was down (consumers see the gap in the index).
            pub.skip(n_samples)
            health.count("restarts_resumed")
            log.warning("restarted: continuing the %s timeline at sample index %d (%d tag reads "
                        "before it); what the previous run had not published up to there is lost",
                        settings.acquire.source, n_samples, n_tags)

        src = skip_past(src, until, on_skip)
    elif timeline_file and events is None and settings.acquire.source != "serial" and math.isfinite(speed):
        src = _record_origin(src, speed, timeline_file)
    health.set("ok", f"source {settings.acquire.source}, speed {speed:g}x")
    watch = StoreWatch(session, KEYS["recorded"].expr(settings.bus.farm, settings.bus.scale), stop)
    watch.start()
    try:
        for ev in sources.paced(src, speed, stop):
            pub.publish(ev)
            health.tick()
        if not stop.is_set():
            linger(watch, pub.index, settings.acquire.linger_s, stop, health)
    finally:
        watch.close()
    health.set("ok", "source finished" if not stop.is_set() else "stopped")
    return 0


class StoreWatch:
    """Asks the store, every ``period_s``, how far it has recorded this scale's samples.

    A thread, so a store that is down (its query times out) never holds up publishing.
    ``seen`` tells whether any store answered during the session; ``last`` is its latest answer.
    Once ``published_end`` is set (the source has ended: every sample is published), each query
    carries it, so the store also learns of samples it never saw a later batch after (a restart
    that resumed the timeline just before its end).
    """

    def __init__(self, session, key: str, stop: threading.Event, period_s: float = 1.0) -> None:
        self._session = session
        self._key = key
        self._stop = stop
        self.period_s = period_s
        self._closed = threading.Event()
        self.seen = False
        self.last: m.Recorded | None = None
        self.published_end: int | None = None
        self._fresh = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="acquire-store-watch", daemon=True)

    def start(self) -> None:
        """Start asking."""
        self._thread.start()

    def close(self) -> None:
        """Stop asking (returns within about two periods)."""
        self._closed.set()
        with self._fresh:
            self._fresh.notify_all()
        self._thread.join(2 * self.period_s + 1.0)

    def wait(self, timeout_s: float) -> m.Recorded | None:
        """The next answer within ``timeout_s`` (None if the store did not answer)."""
        with self._fresh:
            before = self.last
            self._fresh.wait_for(lambda: self.last is not before or self._closed.is_set(), timeout_s)
            return self.last if self.last is not before else None

    def _run(self) -> None:
        while not (self._closed.is_set() or self._stop.is_set()):
            started = time.monotonic()
            end = self.published_end
            reply = bus.query(self._session, self._key, m.Recorded, timeout_s=self.period_s,
                              parameters=None if end is None else {m.PUBLISHED_END: end})
            if isinstance(reply, m.Recorded):
                with self._fresh:
                    self.seen, self.last = True, reply
                    self._fresh.notify_all()
            self._closed.wait(max(0.0, self.period_s - (time.monotonic() - started)))


def linger(watch: StoreWatch, end: int, linger_s: float, stop: threading.Event, health: Health) -> bool:
    """After the source ended: wait for the store to confirm samples ``[0, end)`` recorded.

    Acquire's cache of what it published ends with the process: a store that is down (restarting)
    at this moment fetches what it missed from that cache when it comes back, so acquire stays up,
    answering, until the store says it has all (or ``linger_s`` passes, or ``stop``).  Only when a
    store answered during the session: with none there is nobody to wait for.  Returns True when
    confirmed; otherwise logs and counts (``samples_unconfirmed``) what may be lost.
    """
    if linger_s <= 0 or not watch.seen:
        return False
    watch.published_end = end
    deadline = time.monotonic() + linger_s
    reply = watch.last
    told = False
    while not stop.is_set():
        if (reply is not None and reply.samples_end is not None and reply.samples_end >= end
                and reply.samples_missing == 0):
            log.info("store recorded all %d samples (or counted lost what no cache held): "
                     "ending the session", end)
            return True
        left = deadline - time.monotonic()
        if left <= 0:
            break
        if not told:
            told = True
            health.set("ok", "source finished; waiting for the store to record every sample")
            log.info("source finished: waiting up to %.0f s for the store to record samples up to %d",
                     linger_s, end)
        reply = watch.wait(min(left, 2 * watch.period_s + 0.5)) or reply
    got = 0 if reply is None or reply.samples_end is None else reply.samples_end - reply.samples_missing
    unconfirmed = max(0, end - got)
    health.count("samples_unconfirmed", unconfirmed)
    log.warning("the store did not confirm %d of %d samples before this session ends: they are lost "
                "if it did not record them", unconfirmed, end)
    return False


def _record_origin(events: Iterable[sources.Event_], speed: float,
                   path: str) -> Iterator[sources.Event_]:
    """Pass ``events`` on; write the timeline when the first one is released."""
    first = True
    for ev in events:
        if first:
            Timeline(time.time_ns(), sources.event_time_ns(ev), speed).save(path)
            first = False
        yield ev


def add_args(parser: argparse.ArgumentParser) -> None:
    """Flags of ``walkweigh acquire``."""
    add_common_args(parser)
    g = parser.add_argument_group("acquire")
    g.add_argument("--source", choices=["sim", "serial", "replay"])
    g.add_argument("--speed", type=float, help="multiple of real time (simulator, replay)")
    g.add_argument("--max", action="store_true", help="as fast as possible (replay)")
    g.add_argument("--seed", type=int, help="simulator seed")
    g.add_argument("--cows", type=int, help="cows per simulated milking group")
    g.add_argument("--groups", type=int, help="simulated milking groups (0: forever)")
    g.add_argument("--scale", dest="scale_url", help="pyserial URL of the weighing indicator")
    g.add_argument("--scale-format", help="frame format: line, ad, sma, toledo, rinstrum")
    g.add_argument("--rfid", dest="rfid_url", help="pyserial URL of the RFID reader")
    g.add_argument("--replay", dest="replay_file", help="MCAP recording to publish")
    g.add_argument("--timeline", dest="timeline_file", metavar="FILE",
                   help="simulator/replay clock kept across restarts: written by the first run, "
                        "read by a restarted one, which continues where the clock is now "
                        "(walkweigh up manages it)")


def acquire_overrides(args: argparse.Namespace) -> dict[str, dict[str, object]]:
    """The acquire section from dedicated flags (None: not given)."""
    a: dict[str, object] = {
        "speed": math.inf if getattr(args, "max", False) else getattr(args, "speed", None),
        "sim_seed": getattr(args, "seed", None),
        "sim_cows": getattr(args, "cows", None),
        "sim_groups": getattr(args, "groups", None),
        "scale_url": getattr(args, "scale_url", None),
        "scale_format": getattr(args, "scale_format", None),
        "rfid_url": getattr(args, "rfid_url", None),
        "replay_file": getattr(args, "replay_file", None),
        "source": getattr(args, "source", None),
    }
    if a["source"] is None:
        if a["replay_file"]:
            a["source"] = "replay"
        elif a["scale_url"]:
            a["source"] = "serial"
    return {"acquire": a}


def run(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    """``walkweigh acquire``."""
    return run_service("acquire", main, args, environ, acquire_overrides(args),
                       config_path=args.config or environ.get("WALKWEIGH_CONFIG"),
                       timeline_file=getattr(args, "timeline_file", None))
