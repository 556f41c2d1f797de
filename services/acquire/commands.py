"""acquire's bench commands: ``walkweigh emulate`` (a scale and reader without hardware) and
``walkweigh calibrate zero|span`` (a raw-counts input).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Mapping

import numpy as np

from services.acquire.calibration import calibrate_span, calibrate_zero, save_calibration
from services.acquire.frames import FORMATS, make_parser
from services.acquire.hardware import CALIBRATION_SECTION, scale_calibration
from services.acquire.serialio import SerialSource, Stamped
from services.acquire.sources import sim_sessions
from shared.service import stop_on_signals


def _cmd_emulate(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    from services.acquire.emulator import open_port, play

    scale = open_port(args.scale)
    rfid = open_port(args.rfid) if args.rfid else None
    for name, port in (("scale", scale), ("rfid", rfid)):
        if port is not None and not isinstance(port, str):
            where = getattr(port, "url", None) or f"socket://127.0.0.1:{getattr(port, 'port', '?')}"
            print(f"{name}: {where}", flush=True)
    stop = stop_on_signals()
    if args.wait_stdin:
        # A test (or a technician) says when the reader is listening: the first crossing is not lost.
        sys.stdin.readline()
    speed = math.inf if args.max else args.speed
    total = 0
    for sess in sim_sessions(args.seed, args.cows, args.groups, args.rate, time.time_ns()):
        if stop.is_set():
            break
        if args.wait_client:
            for port in (scale, rfid):
                if hasattr(port, "wait_for_client"):
                    port.wait_for_client(60.0)
        stats = play(sess.force_kg, sess.rate_hz, sess.tag_t_s, sess.tag_ids, scale, rfid, args.format,
                     speed=speed, stop_event=stop, tag_style=args.tag_style)
        total += stats.n_samples
        print(f"played {stats.n_samples} samples, {stats.n_tags} tags in {stats.elapsed_s:.1f} s",
              file=sys.stderr, flush=True)
    if args.linger > 0:
        stop.wait(args.linger)
    for port in (scale, rfid):
        if port is not None and hasattr(port, "close"):
            port.close()
    return 0


def _read_counts(url: str, baud: int, seconds: float) -> np.ndarray:
    """Raw counts read from a ``line`` input for ``seconds``."""
    src = SerialSource(url, make_parser("line"), baudrate=baud)
    stop = threading.Event()
    timer = threading.Timer(seconds, stop.set)
    timer.start()
    counts = [item.value.weight_kg for item in src.events(stop) if isinstance(item, Stamped)]
    timer.cancel()
    return np.asarray(counts, dtype=np.float64)


def _cmd_calibrate(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    if args.step == "span" and not args.known_kg:
        print("walkweigh calibrate span needs --known-kg M", file=sys.stderr)
        return 2
    config = args.config or environ.get("WALKWEIGH_CONFIG") or "walkweigh.toml"
    counts = _read_counts(args.scale, args.baud, args.seconds)
    if len(counts) < 2:
        print(f"walkweigh calibrate: only {len(counts)} readings from {args.scale} in "
              f"{args.seconds:g} s: is the indicator sending raw counts?", file=sys.stderr)
        return 2
    previous = scale_calibration(config)
    try:
        if args.step == "zero":
            cal = calibrate_zero(counts, previous)
        else:
            if previous is None:
                print("walkweigh calibrate span: calibrate zero first (no [calibration] in "
                      f"{config})", file=sys.stderr)
                return 2
            cal = calibrate_span(counts, args.known_kg, previous)
    except ValueError as exc:
        print(f"walkweigh calibrate: {exc}", file=sys.stderr)
        return 2
    save_calibration(config, cal, CALIBRATION_SECTION)
    print(f"{config} [{CALIBRATION_SECTION}]: offset {cal.offset_counts:.3f} counts, "
          f"{cal.kg_per_count:.6g} kg/count, from {len(counts)} readings")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``emulate`` and ``calibrate``."""
    p = sub.add_parser("emulate", help="play simulated milkings as a real indicator and reader would",
                       description="A device emulator for the bench and the tests: simulated crossings "
                                   "in any scale protocol on a pseudo-terminal or a loopback TCP port.")
    p.add_argument("--format", choices=FORMATS, default="ad", help="scale protocol (default %(default)s)")
    p.add_argument("--scale", default="pty", help="pty, tcp:PORT, or a pyserial URL (default pty)")
    p.add_argument("--rfid", default="pty", help="pty, tcp:PORT, a pyserial URL, or '' for none")
    p.add_argument("--tag-style", default="iso", help="how the reader prints tags (iso, allflex, tiris, ...)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cows", type=int, default=12)
    p.add_argument("--groups", type=int, default=1, help="milkings to play (0: forever)")
    p.add_argument("--rate", type=float, default=100.0, help="sample rate, Hz")
    p.add_argument("--speed", type=float, default=1.0, help="multiple of real time")
    p.add_argument("--max", action="store_true", help="as fast as the line takes it")
    p.add_argument("--wait-client", action="store_true", help="on tcp: wait for a reader to connect")
    p.add_argument("--wait-stdin", action="store_true", help="start playing after a line on stdin")
    p.add_argument("--linger", type=float, default=0.0, help="keep the ports open this long after")
    p.set_defaults(func=_cmd_emulate)

    p = sub.add_parser("calibrate", help="zero and span of a raw-counts scale input",
                       description="Read raw counts from the scale and write the calibration, with "
                                   "its time, to the [calibration] table of the configuration file.")
    p.add_argument("step", choices=["zero", "span"])
    p.add_argument("--known-kg", type=float, help="the mass on the platform (span)")
    p.add_argument("--scale", required=True, help="pyserial URL of the indicator (format line)")
    p.add_argument("--baud", type=int, default=9600)
    p.add_argument("--seconds", type=float, default=5.0, help="how long to average (default 5 s)")
    p.add_argument("--config", help="configuration file (default $WALKWEIGH_CONFIG or walkweigh.toml)")
    p.set_defaults(func=_cmd_calibrate)


