"""What short dropouts of the load signal cost: missing samples and NaN bursts.

A serial indicator loses frames (a garbled frame is dropped by acquire, two in a row leave a
hole), and an indicator in overload or a cell fault gives NaN.  This simulates sessions, then
puts bursts into the force samples at random times — on average ``--rate`` bursts a second,
each 1 to ``--max-len`` samples long — either as missing samples (``drop``) or as NaN
(``nan``), and runs the streaming segmenter on the clean and the damaged signal, with holes
up to ``max_bridge_s`` bridged (the default) and without (``max_bridge_s=0``, as before the
bridge).  It prints, per way, the weighable cows (alone with four legs >= ``min_alone_s``) that got a weight with
their tag, how many of those weights were more than 2 % off, the worst, and the gaps seen.

Reference weights: true weight times (1 + N(0, 2 %)).  Seeds < 100 are for development.

    python benchmarks/dropouts.py --seeds 1000-1009 --rate 0.2 --max-len 8
"""

from __future__ import annotations

import argparse

import numpy as np

from services.acquire.simulator import SimParams, simulate_session
from services.evaluation import PHYSICS, _weighable
from services.segment.crossings import Segmenter, SegmenterParams
from shared.config import SegmentSettings

MIN_ALONE_S = SegmentSettings().min_alone_s


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def damage(t_ns: np.ndarray, f: np.ndarray, mode: str, rate_per_s: float, max_len: int,
           rate_hz: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``t_ns, f`` with random bursts of 1..``max_len`` samples removed or set to NaN."""
    n_bursts = rng.poisson(rate_per_s * t_ns.size / rate_hz)
    bad = np.zeros(t_ns.size, bool)
    for start, length in zip(rng.integers(0, t_ns.size, n_bursts),
                             rng.integers(1, max_len + 1, n_bursts), strict=True):
        bad[start:start + length] = True
    if mode == "drop":
        return t_ns[~bad], f[~bad]
    return t_ns, np.where(bad, np.nan, f)


def run(sess, t_ns, f, refs, bridge_s):
    seg = Segmenter(SegmenterParams(rate_hz=sess.rate_hz, max_bridge_s=bridge_s), refs.get)
    tags = sorted((sess.t0_ns + int(round(x * 1e9)), tag)
                  for x, tag in zip(sess.tag_t_s, sess.tag_ids, strict=True))
    out, chunk = [], max(1, int(sess.rate_hz * 0.2))
    for a in range(0, t_ns.size, chunk):
        b = min(a + chunk, t_ns.size)
        while tags and tags[0][0] <= t_ns[b - 1]:
            out += seg.add_tag(*tags.pop(0))
        out += seg.add_samples(t_ns[a:b], f[a:b])
    for tg in tags:
        out += seg.add_tag(*tg)
    return out + seg.flush(), seg.n_gaps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1009")
    ap.add_argument("--cows", type=int, default=12)
    ap.add_argument("--rate", type=float, default=0.2, help="bursts per second")
    ap.add_argument("--max-len", type=int, default=8, help="longest burst, samples")
    ap.add_argument("--physics", choices=tuple(PHYSICS), default="default")
    args = ap.parse_args()
    params = SimParams(**PHYSICS[args.physics])
    bridge = SegmenterParams.max_bridge_s
    ways = {"clean": ("clean", bridge), "drop": ("drop", bridge), "nan": ("nan", bridge),
            "drop, no bridge": ("drop", 0.0), "nan, no bridge": ("nan", 0.0)}
    rows: dict[str, list] = {way: [0, 0, 0, 0.0, 0] for way in ways}
    for seed in parse_seeds(args.seeds):
        sess = simulate_session(seed, n_cows=args.cows, params=params)
        rng = np.random.default_rng([seed, 7])
        refs = {c.tag: c.weight_kg * (1 + 0.02 * rng.standard_normal()) for c in sess.cows}
        f = np.asarray(sess.force_kg, dtype=np.float64)
        for way, row in rows.items():
            mode, bridge_s = ways[way]
            if mode == "clean":
                t, x = sess.t_ns, f
            else:
                t, x = damage(sess.t_ns, f, mode, args.rate, args.max_len, sess.rate_hz,
                              np.random.default_rng([seed, 8]))
            out, gaps = run(sess, t, x, refs, bridge_s)
            row[4] += gaps
            for cow in sess.cows:
                if not _weighable(cow, MIN_ALONE_S) or not cow.tag_read_times_s:
                    continue
                row[0] += 1
                got = [c for c in out if c.tag == cow.tag and c.status in ("ok", "long")]
                if got:
                    err = abs(got[0].samples_kg.mean() / cow.weight_kg - 1) * 100
                    row[1] += 1
                    row[2] += err > 2
                    row[3] = max(row[3], err)
    print(f"seeds {args.seeds}, {args.cows} cows, {args.physics} physics; bursts "
          f"{args.rate:g}/s of 1-{args.max_len} samples, max_bridge_s {bridge:g}")
    print(f"{'signal':<16} {'weighed (tag read)':>20} {'> 2 % off':>10} {'worst %':>8} "
          f"{'gaps':>6}")
    for way, (n, w, bad, worst, gaps) in rows.items():
        print(f"{way:<16} {w:>9}/{n:<4} {100 * w / max(n, 1):5.1f} % {bad:>10} {worst:>8.2f} "
              f"{gaps:>6}")


if __name__ == "__main__":
    main()
