"""The §7.5 protocol over many held-out seeds: how often the targets hold, not only on one seed.

`walkweigh evaluate --seed S` is one simulated protocol (162 passes): its MPE is the worst single
pass, so it moves a lot from seed to seed. This runs the protocol for every seed of a range, on both
physics, with the default method, and prints per seed MPE / APE / coverage, then the pooled figures:
the error distribution of every weighed pass, how many passes were weighed more than 2 % off, and
the share of seeds that meet each target (APE <= 0.5 %, MPE <= 2 %, >= 99 % of the weighable passes
weighed, no never-alone pass weighed). A weighable pass counts as weighed when it got a weight, with her
tag or -- her read missed -- with none (the error of those untagged weights is printed apart); weights
given to the wrong cow are counted.

    python benchmarks/evaluate_seeds.py --seeds 1000-1019
"""

from __future__ import annotations

import argparse

import numpy as np

from services.acquire.simulator import SimParams
from services.estimate.core import DEFAULT_METHOD
from services.evaluation import PHYSICS, run_protocol, score
from shared.config import Settings


def seed_range(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1019", help="range of held-out seeds, e.g. 1000-1019")
    ap.add_argument("--physics", default="default,alt")
    ap.add_argument("--method", default=DEFAULT_METHOD)
    ap.add_argument("--warm", action="store_true",
                    help="each session starts from what the segmenter learned in the seed's "
                    "sessions before (as the segment service, which keeps it), not as a new scale")
    args = ap.parse_args()
    settings = Settings()
    unknown = [p for p in args.physics.split(",") if p not in PHYSICS]
    if unknown:
        ap.error(f"unknown physics {','.join(unknown)} (known: {', '.join(PHYSICS)})")
    for physics in args.physics.split(","):
        params = SimParams(**PHYSICS[physics])
        errors: list[float] = []
        met = {"ape": 0, "mpe": 0, "coverage": 0, "never_alone": 0, "wrong_cow": 0}
        tot = {"weighed": 0, "weighable": 0, "weighed_read": 0, "read": 0, "never": 0, "tagged": 0,
               "wrong": 0}
        untagged_err: list[float] = []
        seeds = seed_range(args.seeds)
        print(f"{physics} physics, method {args.method}"
              + (", warm (learned state carried from session to session)" if args.warm else ""))
        print("seed   MPE %   APE %   weighed/weighable   (with her tag)   (of those read)   never-alone   wrong cow")
        for seed in seeds:
            result = run_protocol(seed, [args.method], settings, params, warm=args.warm)
            s = score(result, args.method, 9)
            mpe, ape = s["all"]
            w, n = s["weighed_of_weighable_any"]
            wt, _ = s["weighed_of_weighable"]
            wr, nr = s["weighed_of_weighable_read"]
            na, _ = s["weighed_of_never_alone"]
            errors += [abs(r.estimates[args.method] / r.true_kg - 1) * 100 for r in result["rows"]
                       if r.estimates.get(args.method) is not None]
            untagged_err += [abs(r.untagged[args.method] / r.true_kg - 1) * 100 for r in result["rows"]
                             if args.method in r.untagged]
            met["ape"] += ape <= 0.5
            met["mpe"] += mpe <= 2.0
            met["coverage"] += w >= 0.99 * n
            met["never_alone"] += na == 0
            met["wrong_cow"] += s["wrong_cow_weights"] == 0
            for k, v in zip(tot, (w, n, wr, nr, na, wt, s["wrong_cow_weights"]), strict=True):
                tot[k] += v
            print(f"{seed:5d} {mpe:7.2f} {ape:7.3f}   {w:4d}/{n:<4d} {100 * w / n:5.1f} %   "
                  f"{100 * wt / n:5.1f} %   {wr:4d}/{nr:<4d} {100 * wr / nr:5.1f} %   {na:6d}   "
                  f"{s['wrong_cow_weights']:6d}")
        e = np.array(errors)
        print(f"pooled over {len(seeds)} seeds: {e.size} weighed passes, error p50 {np.percentile(e, 50):.2f} "
              f"p95 {np.percentile(e, 95):.2f} p99 {np.percentile(e, 99):.2f} max {e.max():.2f} %; "
              f"> 2 % off: {int((e > 2).sum())} ({100 * (e > 2).mean():.2f} %), > 1 % off: {int((e > 1).sum())}")
        print(f"weighed {tot['weighed']}/{tot['weighable']} weighable passes "
              f"({100 * tot['weighed'] / tot['weighable']:.1f} %; with her tag "
              f"{100 * tot['tagged'] / tot['weighable']:.1f} %), {tot['weighed_read']}/{tot['read']} of "
              f"those whose tag was read ({100 * tot['weighed_read'] / tot['read']:.1f} %); never-alone "
              f"passes weighed: {tot['never']}; weights given to the wrong cow: {tot['wrong']}")
        if untagged_err:
            u = np.array(untagged_err)
            print(f"weights without a tag, by the pass they came from: {u.size}, error max {u.max():.2f} %, "
                  f"> 2 % off: {int((u > 2).sum())}")
        print("seeds meeting each target: " + ", ".join(
            f"{k} {v}/{len(seeds)}" for k, v in met.items()) + "\n")


if __name__ == "__main__":
    main()
