"""``walkweigh evaluate`` (the thesis §7.5 protocol on held-out simulated milkings) and
``walkweigh train`` (the fuzzy database and the MLP from recordings with static weights).

Like the offline pipeline, this composes the segment and estimate cores: raw force to weight,
segmentation included, so the figures are those of the product, not of an estimator alone.

Protocol (thesis §7.5): 54 cows in 9 groups of 6; each group leaves the parlour three times
(crowded, as cows do); every crossing is weighed by every method; per group the maximal (MPE)
and average (APE) absolute percentage error over the weighed crossings, as in Tables 7.3/7.4.
Besides: how many crossings that can be weighed (alone with four legs >= ``min_alone_s``) got
a weight, and whether any that cannot got one; single vs crowded and fast vs slow splits.

Every weight is also given to a pass by time, not only by tag: to the cow whose alone
stretch its chosen interval overlaps most (else the cow on the platform at its middle). So a
pass whose tag read was missed but that was weighed (``tag`` null, as ``walkweigh process``
writes it) counts as weighed-without-tag, and a weight whose tag is not the cow it was taken
from counts as a wrong cow -- the error that costs a farmer most.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.acquire.simulator import CowTruth, SimParams, SimSession, make_herd, simulate_session
from services.acquire.sources import Samples, TagEvent, session_events
from services.estimate.core import DEFAULT_METHOD, ESTIMATORS
from services.estimate.weigh import weigh
from services.segment.crossings import Crossing
from services.segment.stream import SegmentStream
from shared.config import Settings

#: Speed from which a crossing counts as fast, m/s (the thesis's 1.32 s crossing of Fig. 4.8).
FAST_M_S = 0.7
#: Relative spread of the reference weights (weights "known from earlier days").
REFERENCE_SPREAD = 0.02
#: Physics of a second, differently tuned simulator: noisier cells, softer platform, other
#: gait shares; the judge of an algorithm that only fits the default physics.
ALT_PHYSICS = dict(noise_kg=3.0, ringing_hz=9.0, ringing_damping=0.15, heel_strike_frac=0.4,
                   front_share=0.5, leg_spacing_m=1.5, drift_kg_per_h=20.0, zero_offset_kg=15.0)
#: ``--physics`` name -> the SimParams fields it sets (``evaluate``, ``sim``, the benchmarks).
PHYSICS: dict[str, dict[str, float]] = {"default": {}, "alt": ALT_PHYSICS}


@dataclass
class _Row:
    group: int
    tag: str
    true_kg: float
    crowded: bool
    fast: bool
    weighable: bool
    never_alone: bool
    read: bool = True  # the reader reported her tag at least once during the pass
    estimates: dict[str, float | None] = field(default_factory=dict)
    untagged: dict[str, float] = field(default_factory=dict)  # weights of her pass without a tag


def _segment(sess, refs: Mapping[str, float], settings: Settings,
             learned: dict[str, object] | None = None) -> list[Crossing]:
    """The session's crossings.

    ``learned``, if given, is the state started from, replaced by the state at the end (a
    scale that weighs session after session).
    """
    stream = SegmentStream.from_settings(settings.segment, refs.get,
                                         learned_state=learned or None)
    out: list[Crossing] = []
    for ev in session_events(sess, 20):
        if isinstance(ev, Samples):
            out += stream.samples(ev.t_ns, ev.force_kg, ev.rate_hz)
        elif isinstance(ev, TagEvent):
            out += stream.tag(ev.t_ns, ev.tag)
    out += stream.flush()
    if learned is not None:
        learned.clear()
        learned.update(stream.learned_state() or {})
    return out


def _weighable(c: CowTruth, min_alone_s: float) -> bool:
    return any(b - a >= min_alone_s for a, b in c.alone_full_s)


def _owner(cows: Sequence[CowTruth], a_s: float, b_s: float) -> int | None:
    """Index of the cow a weight over ``[a_s, b_s)`` (s from sample 0) was taken from."""
    overlap = [sum(max(0.0, min(b, b_s) - max(a, a_s)) for a, b in c.alone_full_s) for c in cows]
    best = int(np.argmax(overlap)) if overlap else None
    if best is not None and overlap[best] > 0:
        return best
    mid = (a_s + b_s) / 2
    on = [i for i, c in enumerate(cows) if c.t_on_s <= mid <= c.t_off_s]
    return on[0] if len(on) == 1 else None


def protocol_references(seed: int, herd: Sequence[tuple[str, float]]) -> dict[str, float]:
    """The protocol's reference weights: each true weight times ``1 + N(0, REFERENCE_SPREAD)``."""
    rng = np.random.default_rng([seed, 11])
    return {tag: kg * (1 + REFERENCE_SPREAD * rng.standard_normal()) for tag, kg in herd}


def protocol_crossings(seed: int, settings: Settings, params: SimParams, groups: int = 9,
                       cows_per_group: int = 6, repeats: int = 3, warm: bool = False,
                       ) -> Iterator[tuple[int, SimSession, list[Crossing]]]:
    """The §7.5 protocol's sessions in order, each with its crossings: ``(group, session, crossings)``.

    ``group`` counts from 0. The herd and its references come from ``seed``; each session is
    segmented as by a new scale, unless ``warm`` (see :func:`run_protocol`).
    """
    herd = make_herd(seed, groups * cows_per_group)
    refs = protocol_references(seed, herd)
    learned: dict[str, object] | None = {} if warm else None
    for g in range(groups):
        group = herd[g * cows_per_group:(g + 1) * cows_per_group]
        for rep in range(repeats):
            sess = simulate_session(seed * 1000 + g * 10 + rep, n_cows=cows_per_group,
                                    params=params, herd=group)
            yield g, sess, _segment(sess, refs, settings, learned)


def run_protocol(seed: int, methods: Sequence[str], settings: Settings, params: SimParams,
                 groups: int = 9, cows_per_group: int = 6, repeats: int = 3,
                 warm: bool = False) -> dict[str, object]:
    """Simulate the §7.5 protocol and weigh every crossing with every method.

    Each session is segmented as by a new scale, unless ``warm``: then the segmenter starts
    each session from what it learned in the ones before (as the segment service does).

    Returns
    -------
    dict
        ``rows`` (one per cow and pass); per method ``untagged`` (weights with no tag) and
        ``wrong_cow`` (weights with a tag, taken from another cow's pass).
    """
    rows: list[_Row] = []
    untagged = dict.fromkeys(methods, 0)
    wrong_cow = dict.fromkeys(methods, 0)
    for g, sess, crossings in protocol_crossings(seed, settings, params, groups, cows_per_group,
                                                 repeats, warm):
        by_tag = {}
        first = len(rows)
        for cow in sess.cows:
            row = _Row(g + 1, cow.tag, cow.weight_kg, cow.sequence is not None or cow.kind == "crowded",
                       cow.speed_m_s >= FAST_M_S, _weighable(cow, settings.segment.min_alone_s),
                       not cow.alone_full_s, bool(cow.tag_read_times_s))
            rows.append(row)
            by_tag.setdefault(cow.tag, row)
        for c in crossings:
            row = by_tag.get(c.tag) if c.tag else None
            k = _owner(sess.cows, (c.t_start_ns - sess.t0_ns) / 1e9, (c.t_end_ns - sess.t0_ns) / 1e9)
            owner = rows[first + k] if k is not None else None
            for method in methods:
                est = weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, method, c.crowded)
                if est.weight_kg is None:
                    continue
                if c.tag is not None and owner is not None and owner.tag != c.tag:
                    wrong_cow[method] += 1
                if row is None:
                    untagged[method] += 1
                    if owner is not None and c.tag is None:
                        owner.untagged.setdefault(method, est.weight_kg)
                elif method not in row.estimates or row.estimates[method] is None:
                    row.estimates[method] = est.weight_kg
    return {"rows": rows, "untagged": untagged, "wrong_cow": wrong_cow}


def _errors(rows: list[_Row], method: str) -> np.ndarray:
    return np.array([abs(r.estimates[method] / r.true_kg - 1) * 100 for r in rows
                     if r.estimates.get(method) is not None])


def _mpe_ape(err: np.ndarray) -> tuple[float, float]:
    return (float(err.max()), float(err.mean())) if len(err) else (float("nan"), float("nan"))


def score(result: dict[str, object], method: str, groups: int) -> dict[str, object]:
    """Per-group MPE/APE and the coverage figures of one method."""
    rows: list[_Row] = result["rows"]  # type: ignore[assignment]
    per_group = [_mpe_ape(_errors([r for r in rows if r.group == g], method)) for g in range(1, groups + 1)]
    weighable = [r for r in rows if r.weighable]
    splits = {
        name: _mpe_ape(_errors([r for r in rows if pick(r)], method))
        for name, pick in (("single", lambda r: not r.crowded), ("crowded", lambda r: r.crowded),
                           ("slow", lambda r: not r.fast), ("fast", lambda r: r.fast))
    }
    allerr = _errors(rows, method)
    return {
        "method": method,
        "groups": per_group,
        "all": _mpe_ape(allerr),
        "splits": splits,
        "weighed_of_weighable": (sum(r.estimates.get(method) is not None for r in weighable), len(weighable)),
        # a weight for the pass, with her tag or, when her read was missed, with none
        "weighed_of_weighable_any": (sum(r.estimates.get(method) is not None or method in r.untagged
                                         for r in weighable), len(weighable)),
        # the same over the weighable passes whose tag was read (a pass with no read cannot
        # be given to a cow: segment never guesses the tag)
        "weighed_of_weighable_read": (sum(r.estimates.get(method) is not None for r in weighable if r.read),
                                      sum(r.read for r in weighable)),
        "weighed_of_short": (sum(r.estimates.get(method) is not None for r in rows
                                 if not r.weighable and not r.never_alone),
                             sum(not r.weighable and not r.never_alone for r in rows)),
        "weighed_of_never_alone": (sum(r.estimates.get(method) is not None for r in rows if r.never_alone),
                                   sum(r.never_alone for r in rows)),
        "untagged_weights": result["untagged"][method],  # type: ignore[index]
        "wrong_cow_weights": result["wrong_cow"][method],  # type: ignore[index]
        "passes": len(rows),
    }


def format_table(s: dict[str, object]) -> str:
    """One method's figures in the form of thesis Tables 7.3/7.4."""
    groups = s["groups"]
    head = "Group    " + "".join(f"{g:>6}" for g in range(1, len(groups) + 1)) + "   Mean"
    mpe = [g[0] for g in groups]
    ape = [g[1] for g in groups]

    def line(name: str, vals: list[float]) -> str:
        return f"{name:<9}" + "".join(f"{v:6.2f}" for v in vals) + f"{np.nanmean(vals):7.2f}"

    w, n = s["weighed_of_weighable"]
    wa, _ = s["weighed_of_weighable_any"]
    wr, nr = s["weighed_of_weighable_read"]
    sw, sn = s["weighed_of_short"]
    uw, un = s["weighed_of_never_alone"]
    sp = s["splits"]
    split = "  ".join(f"{k} {v[0]:.2f}/{v[1]:.2f}" for k, v in sp.items())
    return "\n".join([
        f"method {s['method']}: MPE/APE all {s['all'][0]:.2f} / {s['all'][1]:.3f} %",
        head, line("MPE [%]", mpe), line("APE [%]", ape),
        f"weighed {w}/{n} weighable passes ({100 * w / max(n, 1):.1f} %; {wr}/{nr} = "
        f"{100 * wr / max(nr, 1):.1f} % of those whose tag was read; {wa}/{n} = "
        f"{100 * wa / max(n, 1):.1f} % with a weight, tagged or not), "
        f"{sw}/{sn} passes alone for less than that, {uw}/{un} passes never alone got a weight "
        f"(must be 0), {s['untagged_weights']} weights without a tag, "
        f"{s['wrong_cow_weights']} given to the wrong cow",
        f"MPE/APE [%]: {split}",
    ])


def _cmd_evaluate(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    settings = Settings()
    methods = sorted(ESTIMATORS) if args.methods == "all" else args.methods.split(",")
    unknown = [m for m in methods if m not in ESTIMATORS]
    if unknown:
        print(f"walkweigh evaluate: unknown method(s) {', '.join(unknown)}; "
              f"known: {', '.join(sorted(ESTIMATORS))}", file=sys.stderr)
        return 2
    params = SimParams(rate_hz=args.rate, **PHYSICS[args.physics])
    result = run_protocol(args.seed, methods, settings, params, args.groups)
    scores = [score(result, m, args.groups) for m in methods]
    if args.json:
        print(json.dumps(scores))
        return 0
    print(f"thesis §7.5 protocol: {args.groups} groups of 6 cows x 3 passes, seed {args.seed}, "
          f"{args.rate:g} Hz, {args.physics} physics; default method {DEFAULT_METHOD}\n")
    for s in sorted(scores, key=lambda s: s["all"][1]):
        print(format_table(s) + "\n")
    return 0


def _read_static(path: str) -> dict[str, float]:
    from services.store.db import read_herd_csv

    refs, problems = read_herd_csv(path)
    for p in problems:
        print(f"{path}: {p}", file=sys.stderr)
    return refs


def _cmd_train(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    from services.estimate.training import train_models
    from services.pipeline import process_events, raw_events

    static = _read_static(args.static)
    settings = Settings()
    settings = dataclasses.replace(settings, estimate=dataclasses.replace(settings.estimate, method="mean"))
    crossings, weights = [], []
    for rec in args.recordings:
        for r in process_events(raw_events(rec), settings, static.get):
            c = r.crossing
            if c.status == "ok" and c.tag in static and len(c.samples_kg):
                crossings.append((np.asarray(c.samples_kg), c.rate_hz))
                weights.append(static[c.tag])
    if len(crossings) < 3:
        print(f"walkweigh train: only {len(crossings)} usable crossings of cows in {args.static}",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = train_models(crossings, weights, out_dir=out, mlp_algorithm=args.algorithm,
                         source=", ".join(args.recordings))
    print(f"trained on {len(crossings)} crossings: " + ", ".join(f"{k} -> {v}" for k, v in files.items()))
    print(f"use them with --cfg estimate.models_dir={out}")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``evaluate`` and ``train``."""
    p = sub.add_parser("evaluate", help="the thesis §7.5 protocol on held-out simulated milkings",
                       description=__doc__.split("\n\n")[2])
    p.add_argument("--seed", type=int, default=1000, help="held-out seed (development uses < 100)")
    p.add_argument("--groups", type=int, default=9)
    p.add_argument("--rate", type=float, default=100.0, help="sample rate, Hz")
    p.add_argument("--physics", choices=tuple(PHYSICS), default="default",
                   help="alt: a differently tuned simulator (noise, platform, gait)")
    p.add_argument("--methods", default="all", help="comma-separated, or all")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("train", help="fit the fuzzy database and the MLP from recordings + static weights")
    p.add_argument("recordings", nargs="+", help="MCAP recordings")
    p.add_argument("--static", required=True, help="CSV tag,reference_weight_kg of statically weighed cows")
    p.add_argument("--out", default="walkweigh-data/models", help="folder for the model files")
    p.add_argument("--algorithm", choices=["lm-br", "scg"], default="lm-br", help="MLP training")
    p.set_defaults(func=_cmd_train)
