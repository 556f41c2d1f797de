"""``walkweigh up``: the hub, the four services as separate processes, weights printed.

The hub is a router-mode Zenoh session opened in this process (peers do not relay for each
other). The services are started as ``python -m services.<name>``, downstream first, and
acquire only once the others report healthy, so nothing published is missed. A service that
dies is reported and restarted with backoff; a restarted acquire continues the simulated or
replayed session where its clock is now (``services.acquire.service.Timeline``), so what is
lost is the samples of the time it was down, and no cow is weighed twice. A restarted segment
or estimate takes back from its upstream's cache what it missed; a weight that then comes
twice (the same ``(scale, crossing_index, t_ns)``, as store keys it) is printed once. On Ctrl-C, SIGTERM
or ``--duration`` the system stops upstream first — acquire, then segment (which closes its
open crossing), estimate and store — each given time to drain what it holds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path

from services.acquire.service import acquire_overrides
from shared import bus
from shared import messages as m
from shared.config import BusSettings, Settings
from shared.keys import KEYS
from shared.service import settings_from_args, setup_logging

log = logging.getLogger("walkweigh.up")

ORDER = ("store", "estimate", "segment", "acquire")
#: Weights remembered to print each once: more than estimate's cache can send again.
PRINTED_REMEMBERED = 20_000
READY_TIMEOUT_S = 60.0
MAX_BACKOFF_S = 30.0


@dataclasses.dataclass
class _Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    done: bool = False

    def start(self, env: Mapping[str, str]) -> None:
        self.proc = subprocess.Popen(self.argv, env=dict(env), stdin=subprocess.DEVNULL)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float) -> None:
        if not self.alive():
            return
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            log.error("%s did not stop within %.0f s: killed", self.name, timeout_s)
            self.proc.kill()
            self.proc.wait()


def _child_argv(name: str, args: argparse.Namespace, settings: Settings, hub: str) -> list[str]:
    argv = [sys.executable, "-m", f"services.{name}", "--connect", hub,
            "--listen", "tcp/127.0.0.1:0", "--mode", "peer",
            "--farm", settings.bus.farm, "--scale-name", settings.bus.scale,
            "--data-dir", settings.store.data_dir, "--log-level", settings.log_level]
    if args.config:
        argv += ["--config", args.config]
    for item in args.cfg:
        argv += ["--cfg", item]
    if args.log_json:
        argv.append("--log-json")
    if name == "acquire":
        a = settings.acquire
        argv += ["--cfg", f"acquire.source={a.source}", "--cfg", f"acquire.speed={a.speed}",
                 "--cfg", f"acquire.sim_seed={a.sim_seed}", "--cfg", f"acquire.sim_cows={a.sim_cows}",
                 "--cfg", f"acquire.sim_groups={a.sim_groups}"]
        for key in ("scale_url", "scale_format", "rfid_url", "replay_file"):
            value = getattr(a, key)
            if value:
                argv += ["--cfg", f"acquire.{key}={value}"]
    if name == "estimate":
        argv += ["--cfg", f"estimate.method={settings.estimate.method}"]
    return argv


def _prepare_herd(settings: Settings, herd_file: str | None) -> None:
    from services.store.db import Database

    db = Database(settings.store.database_path())
    try:
        if herd_file:
            n, problems = db.import_herd(herd_file)
            log.info("imported %d cows from %s (%d rows rejected)", n, herd_file, len(problems))
        elif settings.acquire.source == "sim":
            from services.simtools import reference_herd

            refs = reference_herd(settings.acquire.sim_seed, settings.acquire.sim_cows)
            for tag, kg in refs.items():
                db.set_reference(tag, kg)
            log.info("simulated herd: %d cows with reference weights from 'earlier days'", len(refs))
    finally:
        db.close()


def up(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    """Run the whole system until the source ends, ``--duration`` passes, or a signal."""
    overrides = acquire_overrides(args)
    overrides["estimate"] = {"method": args.method}
    settings = settings_from_args(args, environ, overrides)
    setup_logging(settings.log_level, "up", args.log_json)
    Path(settings.store.data_dir).mkdir(parents=True, exist_ok=True)
    _prepare_herd(settings, args.herd)

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())

    hub_bus = BusSettings(farm=settings.bus.farm, scale=settings.bus.scale, mode="router",
                          listen=(args.hub,), connect=())
    env = dict(environ)
    env["PYTHONUNBUFFERED"] = "1"
    children = {name: _Child(name, _child_argv(name, args, settings, args.hub)) for name in ORDER}
    # A restarted acquire continues the simulated (or replayed) session on the first run's clock
    # instead of starting it again: the cows of the down time are lost, none is weighed twice.
    timeline = Path(settings.store.data_dir) / f".acquire-timeline-{os.getpid()}.json"
    timeline.unlink(missing_ok=True)
    children["acquire"].argv += ["--timeline", str(timeline)]
    healthy: set[str] = set()
    out_lock = threading.Lock()
    weights = 0
    printed: set[tuple[str, int, int]] = set()
    printed_order: deque[tuple[str, int, int]] = deque()

    def on_weight(key: str, w: m.Message) -> None:
        nonlocal weights
        assert isinstance(w, m.Weight)
        ident = (w.scale, w.crossing_index, w.t_ns)
        with out_lock:
            if ident in printed:
                return
            printed.add(ident)
            printed_order.append(ident)
            if len(printed_order) > PRINTED_REMEMBERED:
                printed.discard(printed_order.popleft())
        weights += 1
        with out_lock:
            if args.json:
                print(json.dumps(w.as_record()), flush=True)
            else:
                kg = f"{w.weight_kg:7.1f} kg" if w.weight_kg is not None else "      - kg"
                unc = f" ±{w.uncertainty_kg:.1f}" if w.uncertainty_kg is not None else ""
                print(f"{w.tag or '(no tag)':>15}  {kg}{unc}  {w.status}  {w.method}", flush=True)

    def on_health(key: str, h: m.Message) -> None:
        assert isinstance(h, m.Health)
        if h.state == "ok" and h.service not in healthy:
            healthy.add(h.service)
            log.info("%s is up: %s", h.service, h.detail)
        elif h.state != "ok":
            log.warning("%s is %s: %s", h.service, h.state, h.detail)

    b = settings.bus
    with bus.open_session(hub_bus) as hub:
        subs = [
            bus.subscribe(hub, KEYS["weights"].expr(b.farm, b.scale), m.Weight, on_weight),
            bus.subscribe(hub, KEYS["health"].expr(b.farm, b.scale, service="*"), m.Health, on_health),
        ]
        t_start = time.monotonic()
        deadline = t_start + args.duration if args.duration else None
        viewer: subprocess.Popen | None = None
        try:
            for name in ("store", "estimate", "segment"):
                children[name].start(env)
            while not stop.is_set() and not {"store", "estimate", "segment"} <= healthy:
                if time.monotonic() - t_start > READY_TIMEOUT_S:
                    log.error("services not healthy after %.0f s: %s", READY_TIMEOUT_S,
                              sorted({"store", "estimate", "segment"} - healthy))
                    return 1
                if any(not c.alive() for n, c in children.items() if n != "acquire"):
                    log.error("a service exited during start-up")
                    return 1
                time.sleep(0.05)
            if args.view:
                viewer = _start_viewer(args, settings, env)
            children["acquire"].start(env)
            _supervise(children, env, stop, deadline)
        finally:
            _shutdown(children)
            if viewer is not None and viewer.poll() is None:
                viewer.send_signal(signal.SIGTERM)
                try:
                    viewer.wait(30)
                except subprocess.TimeoutExpired:
                    viewer.kill()
            for s in subs:
                s.undeclare()
            timeline.unlink(missing_ok=True)
    log.info("stopped after %.1f s, %d weights", time.monotonic() - t_start, weights)
    return 0


def _start_viewer(args: argparse.Namespace, settings: Settings, env: Mapping[str, str]) -> subprocess.Popen:
    from services.view import has_display, start_viewer_process

    mode = args.view
    if mode == "auto":
        mode = "native" if has_display(env) else "web"
    sink = [] if mode == "native" else ["--web"] if mode == "web" else ["--save", mode]
    log.info("viewer: %s", mode)
    return start_viewer_process(["--connect", args.hub, "--farm", settings.bus.farm,
                                 "--scale-name", settings.bus.scale, *sink], env)


def _supervise(children: dict[str, _Child], env: Mapping[str, str], stop: threading.Event,
               deadline: float | None) -> None:
    while not stop.is_set():
        if deadline is not None and time.monotonic() >= deadline:
            return
        now = time.monotonic()
        for c in children.values():
            if c.done or c.proc is None:
                continue
            if c.alive():
                continue
            code = c.proc.returncode
            if c.name == "acquire" and code == 0:
                log.info("the source has ended")
                c.done = True
                return
            if c.next_start == 0.0:
                delay = min(MAX_BACKOFF_S, 0.5 * 2 ** c.restarts)
                log.error("%s exited with code %s: restarting in %.1f s", c.name, code, delay)
                c.next_start = now + delay
            elif now >= c.next_start:
                c.restarts += 1
                c.next_start = 0.0
                c.start(env)
        stop.wait(0.1)


def _shutdown(children: dict[str, _Child]) -> None:
    # Upstream first, so each stage gets what the one before it still had.
    children["acquire"].stop(10.0)
    for name, settle in (("segment", 0.5), ("estimate", 1.0), ("store", 1.0)):
        time.sleep(settle)
        children[name].stop(30.0)
