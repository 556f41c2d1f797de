"""The acquire service shell: a source of samples and tag reads wired to the bus."""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections.abc import Iterable, Mapping

import numpy as np

from services.acquire import sources
from shared import messages as m
from shared.bus import Publisher, open_session
from shared.config import Settings
from shared.keys import KEYS
from shared.service import (
    Health,
    add_common_args,
    settings_from_args,
    setup_logging,
    stop_on_signals,
)

log = logging.getLogger("walkweigh.acquire")


def events_for(settings: Settings, stop: threading.Event | None = None, health: Health | None = None,
               config_path: str | None = None) -> Iterable[sources.Event_]:
    """The configured source's events (the simulator and replays unpaced; hardware live)."""
    a = settings.acquire
    if a.source == "sim":
        return sources.simulated(a.sim_seed, a.sim_cows, a.sim_groups, a.sim_rate_hz,
                                 time.time_ns(), a.batch_samples)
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

    def wait_subscribers(self, timeout_s: float) -> bool:
        """Wait until the samples have a subscriber (so the first crossing is not lost)."""
        return self._samples.wait_matching(timeout_s)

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


def main(session, settings: Settings, stop: threading.Event,
         events: Iterable[sources.Event_] | None = None, config_path: str | None = None) -> int:
    """Publish the configured source until it ends or ``stop`` is set; return an exit code."""
    health = Health(session, settings, "acquire")
    pub = AcquirePublisher(session, settings, health)
    src = events if events is not None else events_for(settings, stop, health, config_path)
    # Hardware delivers in real time already: no pacing.
    speed = math.inf if settings.acquire.source == "serial" else settings.acquire.speed
    if not pub.wait_subscribers(5.0):
        log.warning("no subscriber to the samples yet: publishing anyway")
    health.set("ok", f"source {settings.acquire.source}, speed {speed:g}x")
    for ev in sources.paced(src, speed, stop):
        pub.publish(ev)
        health.tick()
    health.set("ok", "source finished" if not stop.is_set() else "stopped")
    return 0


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
    settings = settings_from_args(args, environ, acquire_overrides(args))
    setup_logging(settings.log_level, "acquire", args.log_json)
    stop = stop_on_signals()
    with open_session(settings.bus) as session:
        return main(session, settings, stop, config_path=args.config or environ.get("WALKWEIGH_CONFIG"))
