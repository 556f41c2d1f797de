"""The estimate service shell: crossings in, weights out."""

from __future__ import annotations

import argparse
import logging
import queue
import threading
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


def weight_message(c: m.Crossing, method: str, seq: int) -> m.Weight:
    """The weight of one crossing message."""
    est = weigh(np.asarray(c.samples_kg, dtype=np.float64), c.rate_hz, c.status, method)
    return m.Weight(seq=seq, t_ns=c.t_ns, scale=c.scale, crossing_index=c.index, tag=c.tag,
                    weight_kg=est.weight_kg, uncertainty_kg=est.uncertainty_kg, status=est.status,
                    method=est.method, crowded=c.crowded)


def main(session, settings: Settings, stop: threading.Event) -> int:
    """Weigh every crossing until ``stop`` is set."""
    b = settings.bus
    method = resolve_method(settings.estimate.method)
    use_models(settings.estimate.models_dir)
    health = Health(session, settings, "estimate")
    pub = bus.Publisher(session, KEYS["weights"].expr(b.farm, b.scale))
    inbox: queue.Queue[m.Crossing] = queue.Queue(maxsize=10_000)

    def on_error(key: str, exc: Exception) -> None:
        health.count("rejected_payload")
        log.warning("rejected a payload on %s: %s", key, exc)

    sub = bus.subscribe(session, KEYS["crossings"].expr(b.farm, b.scale), m.Crossing,
                        lambda key, msg: inbox.put(msg), on_error)
    health.set("ok", f"method {method}")

    def handle(c: m.Crossing) -> None:
        w = weight_message(c, method, pub.next_seq())
        pub.put(w)
        health.count("weights_out")
        health.count(f"weights_{w.status}")

    try:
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
