"""How fast `walkweigh process` runs, as a multiple of real time (target: >= 20,000x).

Builds a recording of one scale at 100 Hz from the simulator (milkings of a herd, the empty
platform in between, as a farm day looks), then times process_file on it and prints the
profile's top entries.

    python benchmarks/process_speed.py --hours 24
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from services.acquire.sources import sim_sessions
from services.pipeline import process_file
from shared import messages as m
from shared.config import Settings
from shared.keys import KEYS
from shared.recording import McapWriter


def make_day(path: Path, hours: float, seed: int, cows: int, milkings_per_day: int = 2,
             rate_hz: float = 100.0, batch: int = 100) -> tuple[int, int]:
    """Write `hours` of one scale: milkings spread over the day, empty platform between them."""
    rng = np.random.default_rng(seed)
    total = int(hours * 3600 * rate_hz)
    t0 = 1_700_000_000 * 10**9
    n_milkings = max(1, round(milkings_per_day * hours / 24))
    starts = np.linspace(0, total, n_milkings + 1)[:-1].astype(int) + int(600 * rate_hz)
    s_key, t_key = KEYS["samples"].expr("demo", "scale1"), KEYS["tags"].expr("demo", "scale1")
    force = rng.normal(0.0, 0.3, total)
    tags: list[tuple[int, str]] = []
    crossings = 0
    for k, start in enumerate(starts):
        offset = start
        for sess in sim_sessions(seed * 100 + k, 12, max(1, cows // 12), rate_hz, 0):
            n = len(sess.force_kg)
            if offset + n > total:
                break
            force[offset:offset + n] = sess.force_kg
            tags += [(int(t0 + (offset / rate_hz + ts) * 1e9), tag) for ts, tag in zip(sess.tag_t_s, sess.tag_ids, strict=True)]
            crossings += len(sess.cows)
            offset += n + int(20 * rate_hz)
    t_ns = t0 + np.round(np.arange(total) * (1e9 / rate_hz)).astype(np.int64)
    tags.sort()
    with McapWriter(path) as w:
        k = 0
        for i in range(0, total, batch):
            j = min(i + batch, total)
            while k < len(tags) and tags[k][0] <= t_ns[j - 1]:
                w.write_message(t_key, m.TagRead(seq=k, t_ns=tags[k][0], scale="scale1", tag=tags[k][1]))
                k += 1
            w.write_message(s_key, m.SampleBatch(seq=i // batch, t_ns=int(t_ns[i]), scale="scale1",
                                                 rate_hz=rate_hz, sample_t_ns=t_ns[i:j].tolist(),
                                                 force_kg=force[i:j].tolist(), first_index=i))
    return total, crossings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--cows", type=int, default=120, help="cows per milking")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--profile", action="store_true", help="print the top of a cProfile run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        rec = Path(d) / "day.mcap"
        t = time.perf_counter()
        samples, crossings = make_day(rec, args.hours, args.seed, args.cows)
        print(f"recording: {args.hours:g} h, {samples} samples, {crossings} simulated crossings, "
              f"{rec.stat().st_size / 1e6:.1f} MB, built in {time.perf_counter() - t:.1f} s")
        t = time.perf_counter()
        results = process_file(rec, Settings(), {}, None)
        dt = time.perf_counter() - t
        print(f"process: {dt:.2f} s for {args.hours:g} h -> {args.hours * 3600 / dt:,.0f}x real time; "
              f"{len(results)} crossings, {sum(r.weight_kg is not None for r in results)} weighed")
        # the command itself, as a farm runs it: interpreter start and imports included
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "services.cli", "process", str(rec), "--out", os.devnull],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        dt = time.perf_counter() - t
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        print(f"walkweigh process (command): {dt:.2f} s -> {args.hours * 3600 / dt:,.0f}x real time, "
              f"peak memory {rss:.0f} MB")
        if args.profile:
            prof = cProfile.Profile()
            prof.runcall(process_file, rec, Settings(), {}, None)
            pstats.Stats(prof).sort_stats("cumulative").print_stats(15)


if __name__ == "__main__":
    main()
