"""Scale-out (issue 8): N simulated scales at 100 Hz recorded on one 2-core machine.

The target is N >= 50 scales into ONE store with nothing lost and the store under 50 % of one
core. The store records ``walkweigh/<farm>/<scale>/**`` for the one ``bus.scale`` it is given
(``shared.keys.scale_prefix`` rejects a wildcard scale), so one store process serves one
scale: this benchmark measures what N real store processes cost, one per scale
(``python -m services.store --scale-name sK``, each with its own data folder).

For each N: a router-mode session here; N stores; when all report healthy, ONE publisher
process (this script, role ``_pub``) publishes N scales' SampleBatch messages with
:class:`shared.bus.Publisher` (the advanced publisher acquire uses), 100 Hz in batches of 20
(5 messages per scale per second, phases spread evenly), for ``--duration`` seconds. The CPU
time of every store process is taken with psutil over the publishing window. Then the stores
are stopped (SIGTERM: they drain and close their files) and every recording is read back:
each raw sample index of each scale must be there exactly once.

    python benchmarks/scale_out.py --n 1 10 25 50 --duration 30
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))

from latency import (  # noqa: E402 - the sibling script's process helpers
    FARM,
    Children,
    HealthWatch,
    free_port,
    hub_settings,
    service_argv,
    table,
)

RATE_HZ = 100.0
BATCH = 20


def scale_names(n: int) -> list[str]:
    """``s1`` .. ``sN``."""
    return [f"s{k}" for k in range(1, n + 1)]


# --------------------------------------------------------------------------- publisher role
def publisher(args: argparse.Namespace) -> int:
    """Child: publish ``--n`` scales at 100 Hz in batches of 20 for ``--duration`` s."""
    from shared import bus
    from shared import messages as m
    from shared.config import BusSettings
    from shared.keys import KEYS

    names = scale_names(args.n)
    settings = BusSettings(farm=FARM, scale=names[0], mode="peer", listen=("tcp/127.0.0.1:0",),
                           connect=(args.hub,), connect_timeout_s=10.0)
    rng = np.random.default_rng(0)
    period = BATCH / RATE_HZ
    n_batches = int(args.duration / period)
    lag: list[float] = []
    with bus.open_session(settings) as s:
        pubs = [bus.Publisher(s, KEYS["samples"].expr(FARM, name)) for name in names]
        deadline = time.monotonic() + 60
        for p in pubs:
            if not p.wait_matching(max(0.1, deadline - time.monotonic())):
                print(f"no store matched {p.key}", file=sys.stderr)
                return 1
        time.sleep(1.0)
        t0_ns = time.time_ns()
        start = time.monotonic()
        noise = rng.normal(0.0, 0.3, BATCH).round(3).tolist()
        for b in range(n_batches):
            for k, (name, p) in enumerate(zip(names, pubs, strict=True)):
                due = start + (b + k / len(names)) * period
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    lag.append(-delay)
                first = b * BATCH
                ts = [t0_ns + int((first + i) * 1e9 / RATE_HZ) for i in range(BATCH)]
                p.put(m.SampleBatch(seq=p.next_seq(), t_ns=ts[0], scale=name, rate_hz=RATE_HZ,
                                    sample_t_ns=ts, force_kg=noise, first_index=first))
        elapsed = time.monotonic() - start
        time.sleep(2.0)
        for p in pubs:
            p.undeclare()
    Path(args.out).write_text(json.dumps({
        "batches": n_batches, "samples": n_batches * BATCH, "elapsed_s": elapsed,
        "max_lag_s": max(lag) if lag else 0.0}))
    return 0


# --------------------------------------------------------------------------- stores-in-one-process role
def stores_in_one_process(args: argparse.Namespace) -> int:
    """Child: the real store's ``main`` for each of ``--n`` scales, as threads on ONE session.

    Not a store mode of the code base: the store serves one scale per ``main`` call, so this
    is the nearest one-process layout the code allows without changing it.
    """
    import dataclasses
    import threading

    from services.store.service import main as store_main
    from shared import bus
    from shared.config import BusSettings, Settings, StoreSettings
    from shared.service import setup_logging, stop_on_signals

    setup_logging("warning", "store")
    stop = stop_on_signals()
    names = scale_names(args.n)
    base = Settings()
    settings = [dataclasses.replace(
        base, bus=BusSettings(farm=FARM, scale=name, mode="peer", listen=("tcp/127.0.0.1:0",),
                              connect=(args.hub,)),
        store=StoreSettings(data_dir=str(Path(args.data) / name))) for name in names]
    codes: list[int] = []
    with bus.open_session(settings[0].bus) as session:
        threads = [threading.Thread(target=lambda st=st: codes.append(store_main(session, st, stop)),
                                    name=f"store-{st.bus.scale}") for st in settings]
        for t in threads:
            t.start()
        while not stop.is_set():
            stop.wait(0.5)
        for t in threads:
            t.join()
    return 0 if all(c == 0 for c in codes) and len(codes) == len(names) else 1


# --------------------------------------------------------------------------- one step
def _check_recording(folder: Path, scale: str, expected: int) -> tuple[int, int, int]:
    """(samples recorded, indices missing, indices recorded more than once) of one scale."""
    from shared import messages as m
    from shared.keys import KEYS
    from shared.recording import read_records

    topic = KEYS["samples"].expr(FARM, scale)
    seen = np.zeros(expected, dtype=np.int64)
    extra = 0
    for path in sorted(folder.glob("*.mcap")):
        for rec in read_records(path, topics=[topic]):
            b = rec.decode()
            assert isinstance(b, m.SampleBatch)
            idx = np.arange(b.first_index, b.first_index + len(b.force_kg))
            extra += int((idx >= expected).sum())
            np.add.at(seen, idx[idx < expected], 1)
    return int(seen.sum()) + extra, int((seen == 0).sum()), int((seen > 1).sum()) + extra


def run_step(n: int, layout: str, args: argparse.Namespace, work: Path) -> list[object]:
    from shared import bus

    hub = f"tcp/127.0.0.1:{free_port()}"
    names = scale_names(n)
    step_dir = work / f"{layout}-n{n}"
    step_dir.mkdir()
    children = Children(step_dir)
    me = Path(__file__).resolve()
    out = step_dir / "pub.json"
    me_proc = psutil.Process()
    try:
        with bus.open_session(hub_settings(hub)) as hub_session:
            health = HealthWatch(hub_session, "*")
            t_start = time.monotonic()
            if layout == "processes":
                for k, name in enumerate(names):
                    argv = service_argv("store", hub, step_dir / name, scale=name)
                    if args.profile and k == 0:
                        # cProfile of the store's main thread (handle(): decode, de-duplicate, record)
                        argv[1:3] = ["-m", "cProfile", "-o", str(step_dir / "store-s1.prof"),
                                     "-m", "services.store"]
                    children.start(f"store-{name}", argv)
                store_keys = [f"store-{name}" for name in names]
            else:
                children.start("stores", [sys.executable, str(me), "_stores", "--n", str(n), "--hub", hub,
                                          "--data", str(step_dir)])
                store_keys = ["stores"]
            if not health.wait({(name, "store") for name in names}, 60 + 4 * n, children):
                bad = [k for k in children.procs if not children.alive(k)]
                raise SystemExit(f"stores not healthy (dead: {bad}):\n"
                                 + (children.tail(bad[0]) if bad else ""))
            startup_s = time.monotonic() - t_start
            stores = [psutil.Process(children.procs[k].pid) for k in store_keys]
            time.sleep(2.0)  # the start-up burst is over: measure the steady state
            pub = children.start("publisher", [sys.executable, str(me), "_pub", "--n", str(n),
                                               "--hub", hub, "--duration", str(args.duration),
                                               "--out", str(out)])
            pub_ps = psutil.Process(pub.pid)
            # the window starts when the publisher starts publishing (after its matching wait)
            time.sleep(min(5.0, args.duration / 4))
            cpu0 = [sum(p.cpu_times()[:2]) for p in stores]
            pub_cpu0, hub_cpu0 = sum(pub_ps.cpu_times()[:2]), sum(me_proc.cpu_times()[:2])
            w0 = time.monotonic()
            window = args.duration / 2
            time.sleep(window)
            w = time.monotonic() - w0
            cpu = [(sum(p.cpu_times()[:2]) - c) / w * 100 for p, c in zip(stores, cpu0, strict=True)]
            pub_cpu = (sum(pub_ps.cpu_times()[:2]) - pub_cpu0) / w * 100
            hub_cpu = (sum(me_proc.cpu_times()[:2]) - hub_cpu0) / w * 100
            rss = sum(p.memory_info().rss for p in stores) / 2**20
            # RSS counts the shared libraries once per process: USS is what each one adds
            uss = sum(p.memory_full_info().uss for p in stores) / 2**20
            pub.wait(args.duration + 120)
            time.sleep(2.0)
            for k in store_keys:
                children.stop(k, 60)
            health.sub.undeclare()
    finally:
        children.stop_all()
    if not out.exists():
        raise SystemExit(f"the publisher failed:\n{children.tail('publisher')}")
    info = json.loads(out.read_text())
    expected = info["samples"]
    recorded = missing = dup = 0
    for name in names:
        r, mi, du = _check_recording(step_dir / name / "recordings", name, expected)
        recorded, missing, dup = recorded + r, missing + mi, dup + du
    lossless = missing == 0 and dup == 0
    prof = step_dir / "store-s1.prof"
    if args.profile and prof.exists():
        import pstats

        print(f"cProfile of store s1 (main thread, whole life) at N={n}: the store's own functions, "
              "then the top entries by internal time:")
        st = pstats.Stats(str(prof))
        st.sort_stats("cumulative").print_stats(r"store/service.py|shared/recording.py", 12)
        st.sort_stats("tottime").print_stats(8)
    total_cpu = float(sum(cpu))
    row = [layout, n, f"{recorded}/{expected * n}", missing, dup, total_cpu, total_cpu / n,
           rss, uss, pub_cpu, hub_cpu, info["max_lag_s"] * 1000, startup_s,
           "yes" if lossless and total_cpu < 50 else "NO"]
    print(f"{layout} N={n}: recorded {recorded}/{expected * n} samples, {missing} missing, {dup} duplicated; "
          f"stores {total_cpu:.1f} % of a core in all ({total_cpu / n:.2f} % per scale), "
          f"{rss:.0f} MB RSS ({uss:.0f} MB USS) in all; publisher {pub_cpu:.1f} %, hub {hub_cpu:.1f} %, "
          f"publisher late by up to {info['max_lag_s'] * 1000:.0f} ms; stores up in {startup_s:.0f} s",
          flush=True)
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd")
    q = sub.add_parser("_pub")
    q.add_argument("--n", type=int, required=True)
    q.add_argument("--hub", required=True)
    q.add_argument("--duration", type=float, required=True)
    q.add_argument("--out", required=True)
    p.add_argument("--n", type=int, nargs="+", default=[1, 10, 25, 50],
                   help="numbers of scales to try (default 1 10 25 50)")
    p.add_argument("--duration", type=float, default=30.0,
                   help="publishing time per step, s; CPU is measured over its middle half (default 30)")
    q = sub.add_parser("_stores")
    q.add_argument("--n", type=int, required=True)
    q.add_argument("--hub", required=True)
    q.add_argument("--data", required=True)
    p.add_argument("--layout", nargs="+", default=["processes", "threads"], choices=["processes", "threads"],
                   help="processes: one real store process per scale (what the code supports); threads: "
                        "the real store main() per scale as threads of ONE process on one session")
    p.add_argument("--all", action="store_true", help="try every N even after one missed the target")
    p.add_argument("--profile", action="store_true",
                   help="run store s1 under cProfile and print where its main thread spends its time")
    args = p.parse_args(argv)
    if args.cmd == "_pub":
        return publisher(args)
    if args.cmd == "_stores":
        return stores_in_one_process(args)
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="ww-scale-") as tmp:
        for layout in args.layout:
            for n in args.n:
                rows.append(run_step(n, layout, args, Path(tmp)))
                if rows[-1][-1] != "yes" and not args.all:
                    print(f"{layout}: N={n} missed the target, larger N not tried", flush=True)
                    break
    header = ["store layout", "N scales", "samples recorded", "missing", "duplicated", "store CPU %",
              "CPU % per scale", "store RSS MB", "store USS MB", "publisher %", "hub %", "publisher late ms",
              "start-up s", "lossless & <50 %"]
    print(f"\nScale-out: N scales at {RATE_HZ:g} Hz (batches of {BATCH}) from one publisher process, "
          f"{args.duration:g} s each; store CPU = all store processes together, % of one core:")
    print(table(rows, header))
    for layout in args.layout:
        ok = [r[1] for r in rows if r[0] == layout and r[-1] == "yes"]
        print(f"{layout}: largest N with nothing lost and the store under 50 % of one core: "
              f"{max(ok) if ok else 'none'} (of those tried)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
