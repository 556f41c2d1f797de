"""Score every weight estimator on the true alone-full intervals of simulated sessions.

Models that need training (fuzzy database, MLP) are trained on the development seeds and
evaluated on held-out seeds, like every other method. Prints a table of APE (mean |error| %) and
MPE (max |error| %) overall, for fast and slow cows, and for walking vs stopping cows, plus the
cost per estimate of each method (and of the default one over every test crossing, in CPU
time) and of the pendulum model's response grid.

    python benchmarks/estimators.py                       # train 0-99, test 1000-1099, 100 Hz
    python benchmarks/estimators.py --rate 50 --write-models
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace

import numpy as np

from services.acquire.simulator import SimParams, simulate_session
from services.estimate import core, training
from services.estimate.fuzzy import estimate_fuzzy, load_fuzzy_database
from services.estimate.mlp import estimate_mlp, load_mlp

FAST_M_S = 0.75


def collect(seeds, params):
    xs, ws, speeds, kinds = [], [], [], []
    for seed in seeds:
        s = simulate_session(seed, 12, params)
        for c in s.cows:
            if not c.alone_full_s:
                continue
            a, b = max(c.alone_full_s, key=lambda iv: iv[1] - iv[0])
            i0 = int(np.ceil(a * s.rate_hz))
            i1 = int(np.floor(b * s.rate_hz)) + 1
            xs.append((s.force_kg[i0:i1].copy(), s.rate_hz))
            ws.append(c.weight_kg)
            speeds.append(c.speed_m_s)
            kinds.append(c.kind)
    return xs, np.array(ws), np.array(speeds), np.array(kinds)


def _range(text):
    a, b = text.split(":")
    return range(int(a), int(b))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-seeds", type=_range, default=range(0, 100))
    ap.add_argument("--test-seeds", type=_range, default=range(1000, 1100))
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--methods", default=",".join(core.ESTIMATORS))
    ap.add_argument(
        "--write-models", action="store_true", help="write trained models to services/estimate/models"
    )
    args = ap.parse_args()
    params = replace(SimParams(), rate_hz=args.rate)

    t0 = time.perf_counter()
    tr_x, tr_w, _, tr_k = collect(args.train_seeds, params)
    te_x, te_w, te_v, te_k = collect(args.test_seeds, params)
    print(f"simulated {len(tr_x)} training and {len(te_x)} test crossings "
          f"in {time.perf_counter() - t0:.1f} s at {args.rate:g} Hz")

    # Train on walking crossings of the development seeds (a stop is averaged anyway).
    keep = tr_k != "stop"
    tr_x = [x for x, k in zip(tr_x, keep, strict=True) if k]
    tr_w = tr_w[keep]
    out_dir = training.MODELS_DIR if args.write_models else tempfile.mkdtemp()
    t0 = time.perf_counter()
    files = training.train_models(tr_x, tr_w, out_dir, source=f"simulator seeds {args.train_seeds}")
    print(f"trained fuzzy database + MLP on {len(tr_x)} crossings in "
          f"{time.perf_counter() - t0:.1f} s -> {files['fuzzy'].parent}")
    db = load_fuzzy_database(files["fuzzy"])
    mlp = load_mlp(files["mlp"])

    est = {m: core.ESTIMATORS[m] for m in args.methods.split(",") if m in core.ESTIMATORS}
    # Freshly trained models (identical to the shipped ones when run with --write-models).
    est["fuzzy-new-k1"] = lambda x, r: estimate_fuzzy(x, r, db=db)
    est["fuzzy-new-k5"] = lambda x, r: estimate_fuzzy(x, r, db=db, k_nearest=5)
    est["mlp-new"] = lambda x, r: estimate_mlp(x, r, mlp)
    groups = {
        "fast": te_v >= FAST_M_S,
        "slow": te_v < FAST_M_S,
        "walking": te_k != "stop",
        "stop": te_k == "stop",
    }
    t0 = time.perf_counter()
    table = training.evaluate_methods(te_x, te_w, est, groups)
    print(f"scored {len(est)} methods in {time.perf_counter() - t0:.1f} s "
          f"(fast: speed >= {FAST_M_S} m/s)\n")
    print(table.format())

    print("\ncost per estimate (mean over 200 test crossings):")
    sample = te_x[:200]
    for name, fn in est.items():
        t0 = time.perf_counter()
        for x, r in sample:
            fn(x, r)
        print(f"  {name:<18}{1000 * (time.perf_counter() - t0) / len(sample):8.2f} ms")
    # The default method over every test crossing, in CPU time (best of 3 passes), so other load on
    # the machine inflates it less than the wall-clock figures above.
    best = float("inf")
    for _ in range(3):
        t0 = time.process_time()
        for x, r in te_x:
            core.estimate(x, r)
        best = min(best, time.process_time() - t0)
    print(f"  default ({core.DEFAULT_METHOD}): {1000 * best / len(te_x):.2f} ms CPU per crossing over all "
          f"{len(te_x)} test crossings (best of 3)")
    try:
        from services.estimate import pendulum
    except ImportError:
        return
    t0 = time.perf_counter()
    pendulum.response_grid(refresh=True)
    print(f"  pendulum response grid build: {time.perf_counter() - t0:.2f} s (once per process)")


if __name__ == "__main__":
    main()
