"""Live latencies of the running system (issue 8): bus hop and crossing-to-weight.

Two measurements, both on 127.0.0.1 only, every process started here and stopped on exit:

``hop``
    A publisher and a subscriber in two separate processes, through a router-mode session in
    this process. The publisher sends SampleBatch messages of about 1 KB (``--size``) at
    ``--rate`` per second with :class:`shared.bus.Publisher` (the advanced publisher every
    service uses); ``t_ns`` holds the wall time of the send and the subscriber takes
    ``time.time_ns()`` on receipt (same machine, same clock). Run in two bus modes: ``peer``
    (what the services do: peers that listen on loopback and are introduced by the hub, so the
    data may flow peer to peer) and ``client`` (every message routed through the router).
    Target: p99 <= 5 ms.

``live``
    The four real services (``python -m services.<name>``) around a router-mode session of this
    process, the simulated scale at ``--speed`` (1: real time). This process subscribes to the
    raw samples, tag reads, crossings and weights, stamping each on arrival, and feeds the
    samples one at a time to its own copy of the segmenter core (the same ``SegmentStream`` the
    segment service runs: chunking-invariant, so it closes each crossing on the same sample).
    Per crossing (matched by index and section end):

    - ``t_end``: the wall time of the crossing's last sample (section end ``t_off_ns``),
    - ``t_enable``: the wall time of the sample after which the segmenter can close the
      section. It must wait, by design, for the platform to stay empty ``empty_hold_s``,
      for tags that may lag the samples by ``tag_lateness_s`` (2 s) and for the detector to
      be known a search pad past the end (about 1.3 s at 100 Hz);
    - ``t_batch``: arrival here of the batch holding that sample (acquire publishes a batch
      when its last sample is due: ``batch_samples`` / rate, 0.2 s by default);
    - ``t_crossing``, ``t_weight``: arrival here of the crossing and of its weight.

    Sample times are mapped to wall times by the simulator's pacing
    (``wall = anchor + (t - t0) / speed``; the anchor is the earliest arrival of any batch
    minus its due time, so it includes one hop). Printed per crossing and as percentiles:
    ``wait = t_enable - t_end`` (what segmentation must wait, in wall time),
    ``beyond = t_weight - t_enable`` (target p99 <= 1 s; includes batching),
    ``software = t_weight - t_batch`` (segment + reference query + estimate + three hops),
    and ``total = t_weight - t_end``.

    python benchmarks/latency.py hop --duration 20
    python benchmarks/latency.py live --speed 1 --cows 12 --groups 2
    python benchmarks/latency.py            # both, with the defaults
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FARM = "bench"
SCALE = "scale1"


# --------------------------------------------------------------------------- processes
def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def hub_settings(endpoint: str):
    """Bus settings of a router-mode hub listening on ``endpoint`` only."""
    from shared.config import BusSettings

    return BusSettings(farm=FARM, scale=SCALE, mode="router", listen=(endpoint,), connect=())


class Children:
    """Child processes, each in its own process group, all stopped on exit (even on a signal).

    ``stop`` sends SIGTERM to the group (services drain and exit), then SIGKILL after a timeout.
    """

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.procs: dict[str, subprocess.Popen] = {}
        atexit.register(self.stop_all)
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, _raise_exit)

    def start(self, name: str, argv: Sequence[str], env: Mapping[str, str] | None = None) -> subprocess.Popen:
        e = dict(os.environ if env is None else env)
        e["PYTHONUNBUFFERED"] = "1"
        log = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the child
        p = subprocess.Popen(list(argv), env=e, stdin=subprocess.DEVNULL, stdout=log,
                             stderr=subprocess.STDOUT, start_new_session=True)
        log.close()
        self.procs[name] = p
        return p

    def alive(self, name: str) -> bool:
        p = self.procs.get(name)
        return p is not None and p.poll() is None

    def stop(self, name: str, timeout_s: float = 30.0) -> int | None:
        p = self.procs.get(name)
        if p is None:
            return None
        if p.poll() is None:
            _killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                print(f"  {name} did not stop within {timeout_s:.0f} s: killed", file=sys.stderr)
        # whatever the child left in its group goes too
        _killpg(p.pid, signal.SIGKILL)
        p.wait()
        return p.returncode

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            self.stop(name, 10.0)

    def tail(self, name: str, n: int = 15) -> str:
        path = self.log_dir / f"{name}.log"
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:]) if path.exists() else ""


def _killpg(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _raise_exit(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


def service_argv(name: str, hub: str, data_dir: Path, scale: str = SCALE,
                 extra: Sequence[str] = ()) -> list[str]:
    """``python -m services.<name>`` as ``walkweigh up`` starts it (a peer of the hub)."""
    return [sys.executable, "-m", f"services.{name}", "--connect", hub, "--listen", "tcp/127.0.0.1:0",
            "--mode", "peer", "--farm", FARM, "--scale-name", scale, "--data-dir", str(data_dir),
            "--log-level", "warning", *extra]


def prepare_herd(data_dir: Path, seed: int, cows: int) -> None:
    """Reference weights of the simulated herd in the store's database, as ``walkweigh up`` does."""
    from services.simtools import reference_herd
    from services.store.db import Database

    db = Database(str(data_dir / "walkweigh.sqlite"))
    try:
        for tag, kg in reference_herd(seed, cows).items():
            db.set_reference(tag, kg)
    finally:
        db.close()


class HealthWatch:
    """Services seen healthy, from their Health messages on the hub."""

    def __init__(self, hub_session, scale: str = "*") -> None:
        from shared import bus
        from shared import messages as m
        from shared.keys import KEYS

        self.ok: set[tuple[str, str]] = set()
        self.last: dict[tuple[str, str], m.Health] = {}
        self._lock = threading.Lock()

        def on_health(key: str, h: m.Message) -> None:
            assert isinstance(h, m.Health)
            with self._lock:
                self.last[(h.scale, h.service)] = h
                if h.state == "ok":
                    self.ok.add((h.scale, h.service))

        key = f"walkweigh/{FARM}/{scale}/health/*" if scale == "*" else KEYS["health"].expr(
            FARM, scale, service="*")
        self.sub = bus.subscribe(hub_session, key, m.Health, on_health)

    def wait(self, wanted: set[tuple[str, str]], timeout_s: float, children: Children | None = None) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if wanted <= self.ok:
                    return True
            if children is not None and any(not children.alive(n) for n in children.procs):
                return False
            time.sleep(0.05)
        return False


def pct(x: Sequence[float], q: float) -> float:
    """Percentile ``q`` (0-100) of ``x``, NaN when empty."""
    return float(np.percentile(np.asarray(x, dtype=float), q)) if len(x) else float("nan")


def _cell(c: object) -> str:
    if isinstance(c, float):
        return f"{c:.0f}" if abs(c) >= 100 else f"{c:.1f}" if abs(c) >= 10 else f"{c:.3g}"
    return str(c)


def table(rows: list[list[object]], header: list[str]) -> str:
    """A plain-text table (also valid markdown)."""
    cells = [[str(c) for c in header]] + [[_cell(c) for c in r] for r in rows]
    w = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(r)) + " |" for r in cells]
    lines.insert(1, "|" + "|".join("-" * (x + 2) for x in w) + "|")
    return "\n".join(lines)


# --------------------------------------------------------------------------- hop latency
def _hop_bus(mode: str, hub: str):
    from shared.config import BusSettings

    listen = ("tcp/127.0.0.1:0",) if mode == "peer" else ()
    return BusSettings(farm=FARM, scale=SCALE, mode=mode, listen=listen, connect=(hub,),
                       connect_timeout_s=10.0)


def _hop_message(seq: int, t_ns: int, n_samples: int):
    from shared import messages as m

    ts = [t_ns + i * 10_000_000 for i in range(n_samples)]
    return m.SampleBatch(seq=seq, t_ns=t_ns, scale=SCALE, rate_hz=100.0, sample_t_ns=ts,
                         force_kg=[612.345678 + 0.001 * i for i in range(n_samples)],
                         first_index=seq * n_samples)


def _samples_for_size(size: int) -> int:
    from shared import messages as m

    n = 1
    while len(m.encode(_hop_message(10**6, time.time_ns(), n + 1))) <= size:
        n += 1
    return n


def hop_pub(args: argparse.Namespace) -> int:
    """Child: publish ``--count`` messages at ``--rate``, send time in ``t_ns``."""
    from shared import bus

    n_samples = _samples_for_size(args.size)
    with bus.open_session(_hop_bus(args.mode, args.hub)) as s:
        pub = bus.Publisher(s, f"walkweigh/{FARM}/{SCALE}/raw/samples",
                            cache=0 if args.publisher == "plain" else bus.DEFAULT_CACHE)
        if not pub.wait_matching(30.0):
            print("no subscriber matched", file=sys.stderr)
            return 1
        time.sleep(0.5)  # let the peer-to-peer link settle before the first timed message
        period = 1.0 / args.rate
        start = time.monotonic()
        for k in range(args.count):
            delay = start + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pub.put(_hop_message(pub.next_seq(), time.time_ns(), n_samples))
        time.sleep(0.5)
        pub.undeclare()
    return 0


def hop_sub(args: argparse.Namespace) -> int:
    """Child: receive ``--count`` messages, write receipt minus send times (ns) to ``--out``."""
    from shared import bus
    from shared import messages as m

    lat: list[int] = []
    sizes: list[int] = []
    done = threading.Event()

    def on_sample(sample) -> None:
        now = time.time_ns()
        data = sample.payload.to_bytes()
        msg = m.decode(m.SampleBatch, data)
        lat.append(now - msg.t_ns)
        sizes.append(len(data))
        if len(lat) >= args.count:
            done.set()

    with bus.open_session(_hop_bus(args.mode, args.hub)) as s:
        sub = s.declare_subscriber(f"walkweigh/{FARM}/{SCALE}/raw/samples", on_sample)
        done.wait(args.count / args.rate + 60.0)
        sub.undeclare()
    Path(args.out).write_text(json.dumps({"lat_ns": lat, "size": int(np.median(sizes)) if sizes else 0}))
    return 0


@dataclass
class HopResult:
    mode: str
    received: int
    sent: int
    size: int
    lat_ms: list[float] = field(default_factory=list)
    wake_ms: list[float] = field(default_factory=list)


def run_hop(mode: str, duration_s: float, rate: float, size: int, work: Path,
            publisher: str = "advanced") -> HopResult:
    """One hop measurement: router here, subscriber and publisher as two child processes."""
    from shared import bus

    count = int(duration_s * rate)
    hub = f"tcp/127.0.0.1:{free_port()}"
    wake: list[float] = []
    done = threading.Event()

    def wake_probe() -> None:
        # the same machine's scheduling delay, no bus: how late a thread wakes from a 10 ms sleep
        while not done.is_set():
            t = time.perf_counter()
            time.sleep(0.01)
            wake.append((time.perf_counter() - t - 0.01) * 1e3)

    out = work / f"hop-{mode}.json"
    children = Children(work)
    me = [sys.executable, os.path.abspath(__file__)]
    common = ["--mode", mode, "--hub", hub, "--count", str(count), "--rate", str(rate), "--size", str(size),
              "--publisher", publisher]
    try:
        with bus.open_session(hub_settings(hub)):
            children.start(f"hop-sub-{mode}", [*me, "_hop-sub", *common, "--out", str(out)])
            time.sleep(1.0)
            children.start(f"hop-pub-{mode}", [*me, "_hop-pub", *common])
            probe = threading.Thread(target=wake_probe, daemon=True)
            probe.start()
            children.procs[f"hop-pub-{mode}"].wait(duration_s + 90)
            done.set()
            probe.join()
            children.procs[f"hop-sub-{mode}"].wait(30)
    finally:
        done.set()
        children.stop_all()
    if not out.exists():
        print(children.tail(f"hop-sub-{mode}"), children.tail(f"hop-pub-{mode}"), sep="\n", file=sys.stderr)
        return HopResult(mode, 0, count, 0, wake_ms=wake)
    data = json.loads(out.read_text())
    return HopResult(mode, len(data["lat_ns"]), count, data["size"], [x / 1e6 for x in data["lat_ns"]],
                     wake)


def cmd_hop(args: argparse.Namespace) -> list[list[object]]:
    with tempfile.TemporaryDirectory(prefix="ww-hop-") as tmp:
        rows = []
        for mode in args.modes:
            r = run_hop(mode, args.duration, args.rate, args.size, Path(tmp), args.publisher)
            lat = r.lat_ms
            rows.append([mode, r.size, f"{r.received}/{r.sent}", pct(lat, 50), pct(lat, 99),
                         pct(lat, 99.9), max(lat) if lat else float("nan"),
                         100.0 * float(np.mean(np.asarray(lat) > 5.0)) if lat else float("nan"),
                         pct(r.wake_ms, 99), "yes" if lat and pct(lat, 99) <= 5.0 else "NO"])
            print(f"hop {mode}: {r.received}/{r.sent} messages of {r.size} B, median {pct(lat, 50):.3f} ms, "
                  f"p99 {pct(lat, 99):.3f} ms, max {max(lat) if lat else float('nan'):.3f} ms", flush=True)
    header = ["bus mode", "bytes", "received", "p50 ms", "p99 ms", "p99.9 ms", "max ms", "% > 5 ms",
              "wake-up p99 ms", "p99<=5ms"]
    print("\nBus hop latency, publisher -> subscriber in two processes through a router on loopback, "
          f"{args.rate:g} msg/s for {args.duration:g} s, {args.publisher} shared.bus.Publisher:")
    print(table(rows, header))
    print("(wake-up p99: how late a thread of the router process woke from a 10 ms sleep during the same "
          "run, no bus involved: the machine's scheduling delay under its current load)")
    return rows


# --------------------------------------------------------------------------- live latency
@dataclass
class _Arrivals:
    """What the observer saw, stamped on arrival (wall ns)."""

    batches: list[tuple[int, object]] = field(default_factory=list)
    crossings: dict[int, tuple[int, object]] = field(default_factory=dict)
    weights: dict[int, tuple[int, object]] = field(default_factory=dict)


def _observe(hub_session, events: queue.Queue, arrivals: _Arrivals) -> list[object]:
    from shared import bus
    from shared import messages as m
    from shared.keys import KEYS

    def raw(key: str, msg: m.Message) -> None:
        events.put((time.time_ns(), msg))

    def crossing(key: str, msg: m.Message) -> None:
        assert isinstance(msg, m.Crossing)
        arrivals.crossings[msg.index] = (time.time_ns(), msg)

    def weight(key: str, msg: m.Message) -> None:
        assert isinstance(msg, m.Weight)
        arrivals.weights[msg.crossing_index] = (time.time_ns(), msg)

    return [
        bus.subscribe(hub_session, KEYS["samples"].expr(FARM, SCALE), m.SampleBatch, raw),
        bus.subscribe(hub_session, KEYS["tags"].expr(FARM, SCALE), m.TagRead, raw),
        bus.subscribe(hub_session, KEYS["crossings"].expr(FARM, SCALE), m.Crossing, crossing),
        bus.subscribe(hub_session, KEYS["weights"].expr(FARM, SCALE), m.Weight, weight),
    ]


class _Replica:
    """The segmenter core fed one sample at a time: which sample closed each crossing."""

    def __init__(self, seed: int, cows: int) -> None:
        from services.segment.stream import SegmentStream
        from services.simtools import reference_herd
        from shared.config import SegmentSettings

        refs = reference_herd(seed, cows)
        s = SegmentSettings()
        self.stream = SegmentStream(s.min_alone_s, s.long_crossing_s, refs.get)
        # crossing index -> (t_off_ns, enabling sample t_ns or tag t_ns, arrival ns of its message)
        self.closed: dict[int, tuple[int, int, int]] = {}
        self.t0_ns: int | None = None
        self.anchor_ns: int | None = None  # min over batches of arrival - due offset

    def feed(self, arrival_ns: int, msg, speed: float) -> None:
        from shared import messages as m

        if isinstance(msg, m.TagRead):
            for c in self.stream.tag(msg.t_ns, msg.tag):
                self.closed[c.index] = (int(c.t_off_ns), int(msg.t_ns), arrival_ns)
            return
        assert isinstance(msg, m.SampleBatch)
        t = np.asarray(msg.sample_t_ns, dtype=np.int64)
        x = np.asarray(msg.force_kg, dtype=np.float64)
        if not len(t):
            return
        if self.t0_ns is None:
            self.t0_ns = int(t[-1])
        due = (int(t[-1]) - self.t0_ns) / speed
        off = arrival_ns - due
        self.anchor_ns = off if self.anchor_ns is None else min(self.anchor_ns, off)
        for i in range(len(t)):
            for c in self.stream.samples(t[i:i + 1], x[i:i + 1], msg.rate_hz):
                self.closed[c.index] = (int(c.t_off_ns), int(t[i]), arrival_ns)
        seg = self.stream.segmenter
        if seg is not None:
            seg.drain_trace()
            seg.drain_transients()

    def flush(self, arrival_ns: int) -> None:
        for c in self.stream.flush():
            self.closed[c.index] = (int(c.t_off_ns), -1, arrival_ns)

    def wall(self, t_ns: int, speed: float) -> float:
        """Wall time (ns) at which the simulator's sample time ``t_ns`` was due."""
        assert self.t0_ns is not None and self.anchor_ns is not None
        return self.anchor_ns + (t_ns - self.t0_ns) / speed


def cmd_live(args: argparse.Namespace) -> list[list[object]]:
    from shared import bus

    hub = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory(prefix="ww-live-") as tmp:
        work = Path(tmp)
        data_dir = work / "data"
        data_dir.mkdir()
        prepare_herd(data_dir, args.seed, args.cows)
        children = Children(work)
        events: queue.Queue = queue.Queue()
        arrivals = _Arrivals()
        replica = _Replica(args.seed, args.cows)
        stop_worker = threading.Event()

        def worker() -> None:
            while not (stop_worker.is_set() and events.empty()):
                try:
                    arr, msg = events.get(timeout=0.1)
                except queue.Empty:
                    continue
                replica.feed(arr, msg, args.speed)

        th = threading.Thread(target=worker, daemon=True)
        t_wall0 = time.monotonic()
        try:
            with bus.open_session(hub_settings(hub)) as hub_session:
                subs = _observe(hub_session, events, arrivals)
                health = HealthWatch(hub_session, SCALE)
                th.start()
                for name in ("store", "estimate", "segment"):
                    children.start(name, service_argv(name, hub, data_dir))
                if not health.wait({(SCALE, n) for n in ("store", "estimate", "segment")}, 90, children):
                    for n in children.procs:
                        print(f"--- {n}\n{children.tail(n)}", file=sys.stderr)
                    raise SystemExit("services did not come up")
                time.sleep(0.5)
                acq = children.start("acquire", service_argv("acquire", hub, data_dir, extra=[
                    "--source", "sim", "--speed", str(args.speed), "--seed", str(args.seed),
                    "--cows", str(args.cows), "--groups", str(args.groups)]))
                sim_s = _sim_seconds(args.seed, args.cows, args.groups)
                print(f"live: {args.cows} cows x {args.groups} group(s) = {sim_s:.0f} s simulated at "
                      f"speed {args.speed:g} (about {sim_s / args.speed + 5:.0f} s)", flush=True)
                acq.wait(sim_s / args.speed + 120)
                # the last crossing closes at flush: give segment and estimate their drain time
                time.sleep(3.0)
                children.stop("segment")
                time.sleep(1.0)
                for n in ("estimate", "store"):
                    children.stop(n)
                for s in subs:
                    s.undeclare()
                health.sub.undeclare()
        finally:
            stop_worker.set()
            th.join(30)
            children.stop_all()
        flushed_at = time.time_ns()
        replica.flush(flushed_at)
        wall_s = time.monotonic() - t_wall0
    return _live_report(args, replica, arrivals, wall_s)


def _sim_seconds(seed: int, cows: int, groups: int) -> float:
    from services.acquire.sources import GROUP_GAP_S, sim_sessions

    total = 0.0
    for sess in sim_sessions(seed, cows, groups, 100.0, 0):
        total += len(sess.force_kg) / sess.rate_hz + GROUP_GAP_S
    return total - GROUP_GAP_S


def _live_report(args: argparse.Namespace, replica: _Replica, arrivals: _Arrivals,
                 wall_s: float) -> list[list[object]]:
    waits, beyond, software, segment, estimate, total = [], [], [], [], [], []
    mismatched, missing, at_flush = 0, 0, 0
    print(f"\nper crossing (ms; speed {args.speed:g}; sample times as wall times by the pacing):")
    print("  idx  status        wait  batching   segment  estimate    beyond  software     total")
    for idx in sorted(arrivals.crossings):
        c_arr, c = arrivals.crossings[idx]
        w = arrivals.weights.get(idx)
        mine = replica.closed.get(idx)
        if w is None:
            missing += 1
            continue
        if mine is None or mine[0] != c.t_off_ns:
            mismatched += 1
            continue
        t_off, t_enable, batch_arr = mine
        if t_enable < 0:
            at_flush += 1  # closed by the end of input, not by a sample: no waiting to speak of
            continue
        w_arr = w[0]
        t_end_w = replica.wall(t_off, args.speed)
        t_en_w = replica.wall(t_enable, args.speed)
        row = [(t_en_w - t_end_w) / 1e6, (batch_arr - t_en_w) / 1e6, (c_arr - batch_arr) / 1e6,
               (w_arr - c_arr) / 1e6, (w_arr - t_en_w) / 1e6, (w_arr - batch_arr) / 1e6,
               (w_arr - t_end_w) / 1e6]
        waits.append(row[0])
        segment.append(row[2])
        estimate.append(row[3])
        beyond.append(row[4])
        software.append(row[5])
        total.append(row[6])
        print(f"  {idx:3d}  {c.status:12s}" + "".join(f"{v:10.1f}" for v in row))
    n = len(total)
    print(f"\n{n} crossings timed ({len(arrivals.crossings)} published, {len(arrivals.weights)} weights; "
          f"{missing} without a weight, {mismatched} not matched by the replica, {at_flush} closed at "
          f"end of input); run took {wall_s:.0f} s")
    header = ["latency (ms)", "p50", "p90", "p99", "max", "target"]
    rows: list[list[object]] = []
    for name, xs, target in (
            ("wait: enabling sample - section end", waits, "by design"),
            ("segment: crossing arrival - enabling batch", segment, ""),
            ("estimate: weight arrival - crossing arrival", estimate, ""),
            ("software: weight - enabling batch arrival", software, ""),
            ("beyond wait: weight - enabling sample", beyond, "p99 <= 1000"),
            ("total: weight - last sample of the crossing", total, "")):
        ok = "" if not target.startswith("p99") else (" (met)" if xs and pct(xs, 99) <= 1000 else " (MISSED)")
        rows.append([name, pct(xs, 50), pct(xs, 90), pct(xs, 99), max(xs) if xs else float("nan"),
                     target + ok])
    print(f"\nLive latency, real services, simulated scale at speed {args.speed:g}, {n} crossings:")
    print(table(rows, header))
    return rows


# --------------------------------------------------------------------------- CLI
def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd")

    def hop_flags(q: argparse.ArgumentParser) -> None:
        q.add_argument("--duration", type=float, default=20.0, help="seconds per bus mode (default 20)")
        q.add_argument("--rate", type=float, default=100.0, help="messages per second (default 100)")
        q.add_argument("--size", type=int, default=1024, help="payload bytes, about (default 1024)")
        q.add_argument("--modes", nargs="+", default=["peer", "client"], choices=["peer", "client"])
        q.add_argument("--publisher", choices=["advanced", "plain"], default="advanced",
                       help="shared.bus.Publisher with its cache (what the services use) or without")

    def live_flags(q: argparse.ArgumentParser) -> None:
        q.add_argument("--speed", type=float, default=1.0, help="simulator speed (default 1: real time)")
        q.add_argument("--cows", type=int, default=12,
                       help="cows per milking group (default 12; over 12 the simulator releases a "
                       "second bunch 900 s later)")
        q.add_argument("--groups", type=int, default=2, help="milking groups (default 2: about 260 s)")
        q.add_argument("--seed", type=int, default=0)

    hop_flags(sub.add_parser("hop", help="bus hop latency"))
    live_flags(sub.add_parser("live", help="crossing-to-weight latency of the running system"))
    both = sub.add_parser("all", help="both (the default)")
    hop_flags(both)
    live_flags(both)
    for role in ("_hop-pub", "_hop-sub"):
        q = sub.add_parser(role)
        q.add_argument("--mode", required=True)
        q.add_argument("--hub", required=True)
        q.add_argument("--count", type=int, required=True)
        q.add_argument("--rate", type=float, required=True)
        q.add_argument("--size", type=int, required=True)
        q.add_argument("--out")
        q.add_argument("--publisher", default="advanced")
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("hop", "live", "all", "_hop-pub", "_hop-sub", "-h", "--help"):
        argv = ["all", *argv]  # flags without a command: both measurements
    args = p.parse_args(argv)
    if args.cmd == "_hop-pub":
        return hop_pub(args)
    if args.cmd == "_hop-sub":
        return hop_sub(args)
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    if args.cmd in ("hop", "all"):
        cmd_hop(args)
    if args.cmd in ("live", "all"):
        cmd_live(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
