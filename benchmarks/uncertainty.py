"""What a weight's uncertainty covers, through the whole pipeline.

Every weight comes with ``uncertainty_kg``. This runs the §7.5 protocol sessions of each seed
(9 groups of 6 cows, 3 passes each, the true weights' protocol references) from raw force through
the segmenter to the estimator, and prints, for the tagged weights of lone and of crowded passes,
how many lie within one and within two uncertainties of the cow's true weight, the median
uncertainty and error, and the passes weighed more than 2 % off: how many uncertainties they
missed by, and how many had status ``ok``.

    python benchmarks/uncertainty.py --seeds 1-20 [--physics alt] [--method cycles]
"""

from __future__ import annotations

import argparse

import numpy as np
from evaluate_seeds import seed_range  # the sibling script, run from benchmarks/

from services.acquire.simulator import SimParams
from services.estimate.core import DEFAULT_METHOD
from services.estimate.weigh import weigh
from services.evaluation import PHYSICS, protocol_crossings
from shared.config import Settings


def _weights(seed: int, physics: str, method: str) -> list[tuple[float, float, float, bool, str]]:
    """(error kg, uncertainty kg, true kg, crowded, status) of every tagged weight of a seed."""
    out = []
    for _, sess, crossings in protocol_crossings(seed, Settings(), SimParams(**PHYSICS[physics])):
        cows = {c.tag: c for c in sess.cows}
        for c in crossings:
            if c.tag not in cows:
                continue
            e = weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, method, c.crowded)
            if e.weight_kg is None or e.uncertainty_kg is None:
                continue
            kg = cows[c.tag].weight_kg
            out.append((e.weight_kg - kg, e.uncertainty_kg, kg, bool(c.crowded), e.status))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-20", help="seed range, e.g. 1-20 (development seeds)")
    ap.add_argument("--physics", default="default", choices=sorted(PHYSICS))
    ap.add_argument("--method", default=DEFAULT_METHOD)
    args = ap.parse_args()
    rows = [r for seed in seed_range(args.seeds) for r in _weights(seed, args.physics, args.method)]
    err = np.array([r[0] for r in rows])
    u = np.array([r[1] for r in rows])
    kg = np.array([r[2] for r in rows])
    crowded = np.array([r[3] for r in rows])
    ok = np.array([r[4] == "ok" for r in rows])
    z = np.abs(err) / np.maximum(u, 1e-9)
    print(f"seeds {args.seeds}, {args.physics} physics, method {args.method}: {len(rows)} tagged weights\n")
    print(f"{'passes':10s} {'weights':>8s} {'within 1 u':>11s} {'within 2 u':>11s} "
          f"{'median u kg':>12s} {'median |error| kg':>18s}")
    for name, m in (("lone", ~crowded), ("crowded", crowded), ("all", np.ones_like(crowded))):
        if not m.any():
            continue
        print(f"{name:10s} {int(m.sum()):8d} {np.mean(z[m] <= 1):10.0%} {np.mean(z[m] <= 2):10.0%} "
              f"{np.median(u[m]):12.2f} {np.median(np.abs(err[m])):18.2f}")
    bad = np.abs(err) / kg > 0.02
    zs = ", ".join(f"{x:.1f}" for x in sorted(z[bad]))
    print(f"\nmore than 2 % off: {int(bad.sum())}, of them status ok: {int((bad & ok).sum())}; "
          f"their |error| in uncertainties: {zs or '-'}")


if __name__ == "__main__":
    main()
