"""How the default pipeline holds up when the simulated physics is not the one it was built on.

Accuracy is judged on sessions from an independent simulator of the same physics, whose choices
will differ from ours: where the antenna reads the tag, how the weight is shared between front and
hind legs, the platform's length, the cows' leg spacing, the noise. This runs the §7.5 protocol
(``--groups`` groups of 6 cows, 3 crossings each) for every variant below, one
:class:`~services.acquire.simulator.SimParams` change each, on the same seeds, and prints per
variant the weighable passes weighed (with her tag or, her read missed, with none), the passes
weighed more than 2 % off, the worst error, and the weights given to the wrong cow.

Nothing is tuned on these figures: they show where the segmenter's assumptions (above all that a
tag is read when the ear passes an antenna near mid-platform, after the front legs are on) bind.

    python benchmarks/physics_sweep.py --seeds 1000-1002
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from evaluate_seeds import seed_range  # the sibling script, run from benchmarks/

from services.acquire.simulator import SimParams
from services.estimate.core import DEFAULT_METHOD
from services.evaluation import ALT_PHYSICS, run_protocol, score
from shared.config import Settings

_HEAD = SimParams().head_offset_m

#: (name, what changes, SimParams fields)
VARIANTS: list[tuple[str, str, dict[str, float]]] = [
    ("default", "the physics everything was developed on", {}),
    ("alt", "the second physics of evaluate_seeds.py", ALT_PHYSICS),
    ("read at step-on", "antenna where the ear is as the front hooves step on", {"antenna_x_m": _HEAD}),
    ("read 0.15 m before", "the tag read just before she steps on", {"antenna_x_m": _HEAD - 0.15}),
    ("read 0.2 m later", "antenna 0.2 m nearer the exit", {"antenna_x_m": SimParams().antenna_x_m + 0.2}),
    ("front share 0.50", "front legs carry half the weight (default 0.55)", {"front_share": 0.5}),
    ("front share 0.60", "front legs carry 60 % (the load swings more in her alone stage)",
     {"front_share": 0.6}),
    ("platform 2.0 m", "shorter platform (default 2.3 m), antenna at its middle",
     {"platform_length_m": 2.0, "antenna_x_m": 1.0}),
    ("platform 2.6 m", "longer platform, antenna at its middle",
     {"platform_length_m": 2.6, "antenna_x_m": 1.3}),
    ("leg spacing 1.5 m", "longer cows (default 1.3 m between front and hind hooves)",
     {"leg_spacing_m": 1.5}),
    ("noise 5 kg", "load cell noise sd 5 kg (default 0.5)", {"noise_kg": 5.0}),
    ("50 Hz", "sampled at 50 Hz (default 100)", {"rate_hz": 50.0}),
    ("drift 100 kg/h", "zero offset 30 kg drifting 100 kg/h", {"zero_offset_kg": 30.0,
                                                             "drift_kg_per_h": 100.0}),
    ("read latency 0.8 s", "the reader reports up to 0.8 s late (default 0.2)",
     {"read_latency_max_s": 0.8}),
    ("crowded 80 %", "80 % of the cows follow the one before closely (default 40 %)",
     {"p_crowded": 0.8}),
    ("missed reads 10 %", "10 % of the tags not read (default 3 %)", {"p_missed_read": 0.1}),
    ("slow herd", "speeds 0.15-0.6 m/s (default 0.2-1.0)", {"speed_min_m_s": 0.15,
                                                         "speed_max_m_s": 0.6}),
    ("fast herd", "speeds 0.5-1.3 m/s", {"speed_min_m_s": 0.5, "speed_max_m_s": 1.3}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1002", help="seed range, e.g. 1000-1002")
    ap.add_argument("--groups", type=int, default=9, help="groups of 6 cows per seed")
    ap.add_argument("--only", default="", help="comma-separated variant names (default: all)")
    ap.add_argument("--warm", action="store_true",
                    help="each session starts from what the segmenter learned in the seed's "
                    "sessions before (a scale that weighs all day), not as a new scale")
    args = ap.parse_args()
    settings = Settings()
    method = DEFAULT_METHOD
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    print(f"method {method}, seeds {args.seeds}, {args.groups} groups of 6 cows x 3 crossings"
          + (", warm (learned state carried from session to session)" if args.warm else ""))
    print(f"{'variant':20s} {'weighed/weighable':>18s} {'':>7s} {'> 2 % off':>10s} {'max %':>7s} "
          f"{'wrong cow':>9s}  what changes")
    for name, what, change in VARIANTS:
        if only and name not in only:
            continue
        params = dataclasses.replace(SimParams(), **change)
        w = n = bad = weighed = wrong = 0
        worst = 0.0
        for seed in seed_range(args.seeds):
            result = run_protocol(seed, [method], settings, params, groups=args.groups,
                                  warm=args.warm)
            s = score(result, method, args.groups)
            a, b = s["weighed_of_weighable_any"]
            w, n, wrong = w + a, n + b, wrong + s["wrong_cow_weights"]
            err = np.array([abs(r.estimates[method] / r.true_kg - 1) * 100 for r in result["rows"]
                            if r.estimates.get(method) is not None])
            bad, weighed = bad + int((err > 2).sum()), weighed + err.size
            worst = max(worst, float(err.max()) if err.size else 0.0)
        print(f"{name:20s} {f'{w}/{n}':>18s} {100 * w / max(n, 1):6.1f}% {f'{bad}/{weighed}':>10s} "
              f"{worst:7.2f} {wrong:9d}  {what}", flush=True)


if __name__ == "__main__":
    main()
