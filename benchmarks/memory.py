"""Memory of each service over an hour of accelerated running (issue 8): flat, not growing.

The four real services (``python -m services.<name>``, as ``walkweigh up`` starts them) run
around a router-mode session of this process, the simulated scale publishing milkings without
end (``--groups 0``) at ``--speed`` times real time, until ``--sim-hours`` of simulated time
have passed. Every second the resident set size (RSS, psutil) and the CPU time of each service
is sampled; the store records to a temporary folder, removed at the end.

Printed per service: RSS at the start (first sample after acquire started), peak and end, and
the slope of a least-squares line of RSS against simulated time, in MB per simulated hour,
over the whole run and over its second half (after warm-up, the figure that says whether it
keeps growing). Also the CPU used (% of one core) and, to show the pipeline kept up, how many
crossings and weights appeared on the bus.

    python benchmarks/memory.py --speed 30 --sim-hours 1
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))

from latency import (  # noqa: E402 - the sibling script's process helpers
    FARM,
    SCALE,
    Children,
    HealthWatch,
    free_port,
    hub_settings,
    prepare_herd,
    service_argv,
    table,
)

SERVICES = ("store", "estimate", "segment", "acquire")


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of ``y`` against ``x`` (NaN with fewer than 3 points)."""
    if len(x) < 3 or np.ptp(x) == 0:
        return float("nan")
    return float(np.polyfit(x, y, 1)[0])


def run(args: argparse.Namespace) -> int:
    from shared import bus
    from shared import messages as m
    from shared.keys import KEYS

    hub = f"tcp/127.0.0.1:{free_port()}"
    wall_s = args.sim_hours * 3600.0 / args.speed
    counts = {"crossings": 0, "weights": 0, "samples": 0}
    sample_span_ns = [0, 0]
    lock = threading.Lock()

    def counter(name: str):
        def handler(key: str, msg: m.Message) -> None:
            with lock:
                counts[name] += len(msg.force_kg) if isinstance(msg, m.SampleBatch) else 1
                if isinstance(msg, m.SampleBatch) and msg.sample_t_ns:
                    sample_span_ns[0] = sample_span_ns[0] or msg.sample_t_ns[0]
                    sample_span_ns[1] = msg.sample_t_ns[-1]
        return handler

    series: dict[str, list[tuple[float, float, float]]] = {s: [] for s in SERVICES}
    with tempfile.TemporaryDirectory(prefix="ww-mem-") as tmp:
        work = Path(tmp)
        data_dir = work / "data"
        data_dir.mkdir()
        prepare_herd(data_dir, args.seed, args.cows)
        children = Children(work)
        try:
            with bus.open_session(hub_settings(hub)) as hub_session:
                subs = [bus.subscribe(hub_session, KEYS[k].expr(FARM, SCALE), t, counter(k))
                        for k, t in (("crossings", m.Crossing), ("weights", m.Weight),
                                     ("samples", m.SampleBatch))]
                health = HealthWatch(hub_session, SCALE)
                for name in ("store", "estimate", "segment"):
                    children.start(name, service_argv(name, hub, data_dir))
                if not health.wait({(SCALE, n) for n in ("store", "estimate", "segment")}, 90, children):
                    for n in children.procs:
                        print(f"--- {n}\n{children.tail(n)}", file=sys.stderr)
                    raise SystemExit("services did not come up")
                children.start("acquire", service_argv("acquire", hub, data_dir, extra=[
                    "--source", "sim", "--speed", str(args.speed), "--seed", str(args.seed),
                    "--cows", str(args.cows), "--groups", "0"]))
                procs = {n: psutil.Process(children.procs[n].pid) for n in SERVICES}
                cpu0 = {n: sum(procs[n].cpu_times()[:2]) for n in SERVICES}
                t0 = time.monotonic()
                print(f"memory: {args.sim_hours:g} simulated hour(s) at speed {args.speed:g}: "
                      f"{wall_s:.0f} s of wall time", flush=True)
                next_print = t0 + 30
                while (now := time.monotonic()) - t0 < wall_s:
                    sim_h = (now - t0) * args.speed / 3600.0
                    for n in SERVICES:
                        if not children.alive(n):
                            raise SystemExit(f"{n} died:\n{children.tail(n)}")
                        series[n].append((now - t0, sim_h, procs[n].memory_info().rss / 2**20))
                    if now >= next_print:
                        print(f"  {now - t0:5.0f} s, {sim_h:5.2f} sim h: " + ", ".join(
                            f"{n} {series[n][-1][2]:.0f} MB" for n in SERVICES)
                            + f"; {counts['crossings']} crossings, {counts['weights']} weights", flush=True)
                        next_print += 30
                    time.sleep(max(0.0, t0 + len(series["store"]) * args.interval - time.monotonic()))
                elapsed = time.monotonic() - t0
                cpu = {n: (sum(procs[n].cpu_times()[:2]) - cpu0[n]) / elapsed * 100 for n in SERVICES}
                sim_seen_h = (sample_span_ns[1] - sample_span_ns[0]) / 3.6e12
                children.stop("acquire")
                time.sleep(2.0)
                for n in ("segment", "estimate", "store"):
                    children.stop(n)
                    time.sleep(0.5)
                for s in (*subs, health.sub):
                    s.undeclare()
                rec_mb = sum(p.stat().st_size for p in (data_dir / "recordings").glob("*.mcap")) / 2**20
        finally:
            children.stop_all()

    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["service", "wall_s", "sim_h", "rss_mb"])
            for n in SERVICES:
                w.writerows([n, *row] for row in series[n])
    rows = []
    for n in SERVICES:
        a = np.asarray(series[n])
        run_ = a[a[:, 0] >= min(args.warmup, a[-1, 0] / 2)]
        half = a[a[:, 1] >= a[-1, 1] / 2]
        last = a[a[:, 1] >= a[-1, 1] * 3 / 4]
        rows.append([n, run_[0, 2], a[:, 2].max(), a[-1, 2], _slope(run_[:, 1], run_[:, 2]),
                     _slope(half[:, 1], half[:, 2]), _slope(last[:, 1], last[:, 2]), cpu[n]])
    sim_h = series["store"][-1][1]
    print(f"\n{sim_h:.2f} simulated hours in {elapsed:.0f} s (speed {args.speed:g}); on the bus: "
          f"{counts['samples']} samples spanning {sim_seen_h:.2f} simulated hours, {counts['crossings']} "
          f"crossings, {counts['weights']} weights; recording {rec_mb:.0f} MB")
    print(f"\nRSS of each service (psutil, every {args.interval:g} s); start: after {args.warmup:g} s of "
          "warm-up; slopes in MB per simulated hour, after the warm-up, over the second half and over "
          "the last quarter of the run:")
    print(table(rows, ["service", "start MB", "peak MB", "end MB", "slope MB/sim-h",
                       "slope 2nd half", "slope last 1/4", "CPU % of a core"]))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--speed", type=float, default=30.0, help="simulator speed (default 30)")
    p.add_argument("--sim-hours", type=float, default=1.0, help="simulated hours (default 1)")
    p.add_argument("--cows", type=int, default=12, help="cows per milking group (default 12)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--interval", type=float, default=1.0, help="RSS sampling period, s (default 1)")
    p.add_argument("--warmup", type=float, default=10.0,
                   help="wall seconds after acquire starts before 'start' is taken (default 10)")
    p.add_argument("--csv", help="write the RSS series to this CSV file")
    args = p.parse_args(argv)
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
