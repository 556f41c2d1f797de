"""Segmentation quality of the streaming chapter-5 segmenter on held-out simulated sessions.

Prints, over the sessions of ``--seeds`` (keep >= 1000: seeds 0-99 are for development):

- inside own / inside any: share of weighed crossings (status ok or long) whose chosen
  interval lies inside a true alone-with-four-legs interval of the cow whose tag it carries
  (own), or of any cow (any; untagged crossings count here only);
- boundary error: |chosen start - true alone start| and |end - end|, ms (median, p90), over
  weighed crossings inside a true interval;
- unweighable flagged: share of truly unweighable cows that got no weighed crossing;
- found: share of cows (that stepped fully on) with a crossing carrying their tag or, if
  their read was missed, an untagged crossing over their pass;
- tag correct: share of weighed tagged crossings whose interval lies in the tagged cow's pass;
- weighed: share of cows with a true alone interval >= min_alone_s that were weighed, and
  the same over those whose tag was read (a pass with no read is never given a tag);
- weight error: |mean of chosen samples - true weight| / true weight (median, p95), over
  crossings inside a true interval; and the same for every weighed tagged crossing against
  the tagged cow's weight, inside or not (what the estimate service would report).

- why not weighed: the unweighable crossings of cows that could have been weighed (alone
  >= min_alone_s), counted by the rule that refused them (first words of the reason).

Reference weights are the true weights times (1 + N(0, 2 %)) (earlier days' weighings),
and ``--no-ref`` of the cows have none (new cows).  ``--physics alt`` runs the differently
tuned simulator of ``walkweigh evaluate --physics alt`` (noise, platform, gait).

Example: ``python benchmarks/segmentation.py --seeds 1000-1019``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from services.acquire.simulator import SimParams, simulate_session
from services.evaluation import ALT_PHYSICS
from services.segment.crossings import Segmenter, SegmenterParams


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def _why(reason: str) -> str:
    """The refusing rule of an unweighable crossing, from its reason text."""
    for key in ("not one plateau", "before the transient that bounds it", "runs past the next cow's read", "next cow's read",
                "two full-weight plateaus", "separated by two cows", "no reference",
                "step-on was not seen", "pair of legs", "no subsection", "no tag"):
        if key in reason:
            return key
    return reason.split(";")[0][:40]


def run_session(seed, args, seg_kw):
    phys = dict(ALT_PHYSICS) if getattr(args, "physics", "default") == "alt" else {}
    phys.update({k: float(v) for k, v in (a.split("=", 1) for a in args.sim)})
    sim = SimParams(rate_hz=args.rate, **phys)
    s = simulate_session(seed, n_cows=args.cows, params=sim)
    rng = np.random.default_rng(10_000 + seed)
    refs = {}
    for c in s.cows:
        if rng.random() >= args.no_ref:
            refs[c.tag] = c.weight_kg * (1 + rng.normal(0, 0.02))
    seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz, **seg_kw), refs.get)
    t = s.t_ns
    tags = sorted((s.t0_ns + int(round(x * 1e9)), tag) for x, tag in zip(s.tag_t_s, s.tag_ids,
                                                                         strict=True))
    out = []
    chunk = max(1, int(s.rate_hz * 0.2))  # 200 ms batches, tags delivered as they fall due
    for a in range(0, t.size, chunk):
        b = min(a + chunk, t.size)
        while tags and tags[0][0] <= t[b - 1]:
            out += seg.add_tag(*tags.pop(0))
        out += seg.add_samples(t[a:b], s.force_kg[a:b])
    for tg in tags:
        out += seg.add_tag(*tg)
    out += seg.flush()
    return s, out


def score(s, out, min_alone_s, m):
    t0 = s.t0_ns
    sec = lambda ns: (ns - t0) / 1e9  # noqa: E731
    by_tag = {c.tag: c for c in s.cows}
    for c in out:
        weighed = c.status in ("ok", "long")
        if not weighed:
            continue
        a, b = sec(c.t_start_ns), sec(c.t_end_ns)
        m["weighed_crossings"] += 1
        hit = None
        for cow in s.cows:
            for lo, hi in cow.alone_full_s:
                if lo - 1e-6 <= a and b <= hi + 1e-6:
                    hit = (cow, lo, hi)
        if hit is not None:
            m["inside_any"] += 1
            m["start_err_ms"].append(abs(a - hit[1]) * 1e3)
            m["end_err_ms"].append(abs(b - hit[2]) * 1e3)
            m["weight_err"].append(abs(c.samples_kg.mean() - hit[0].weight_kg)
                                   / hit[0].weight_kg)
        if c.tag is not None:
            m["tagged_weighed"] += 1
            cow = by_tag.get(c.tag)
            if hit is not None and cow is not None and hit[0] is cow:
                m["inside_own"] += 1
            if cow is not None and cow.t_on_s - 0.05 <= a and b <= cow.t_off_s + 0.05:
                m["tag_correct"] += 1
            if cow is not None:
                # what the estimate service would report, inside the true interval or not
                m["tagged_err"].append(abs(c.samples_kg.mean() - cow.weight_kg) / cow.weight_kg)
        else:
            m["untagged_weighed"] += 1
    for cow in s.cows:
        if cow.kind == "backoff" and not cow.alone_full_s:
            continue
        m["cows"] += 1
        mine = [c for c in out if c.tag == cow.tag]
        if not mine:
            mine = [c for c in out if c.tag is None
                    and sec(c.t_on_ns) < cow.t_off_s and sec(c.t_off_ns) > cow.t_on_s]
        m["found"] += bool(mine)
        weighed_me = [c for c in mine if c.status in ("ok", "long")]
        if not cow.alone_full_s:
            m["unweighable_true"] += 1
            claimed = [c for c in out if c.status in ("ok", "long") and (
                c.tag == cow.tag or (c.tag is None and cow.t_on_s <= sec(c.t_start_ns)
                                     and sec(c.t_end_ns) <= cow.t_off_s))]
            m["unweighable_flagged"] += not claimed
        elif max(hi - lo for lo, hi in cow.alone_full_s) >= min_alone_s:
            m["weighable"] += 1
            m["weighable_weighed"] += bool(weighed_me)
            if cow.tag_read_times_s:
                m["weighable_read"] += 1
                m["weighable_read_weighed"] += bool(weighed_me)
            if mine and not weighed_me:
                why = _why(mine[0].reason) if cow.tag_read_times_s else "tag not read"
                m["why"][why] = m["why"].get(why, 0) + 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1000-1019")
    ap.add_argument("--cows", type=int, default=12)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--no-ref", type=float, default=0.1, help="share of cows without reference")
    ap.add_argument("--detector-window-s", type=float, default=None)
    ap.add_argument("--filter-window-s", type=float, default=None)
    ap.add_argument("--search", choices=("dft", "meanshift"), default="dft",
                    help="transient search: thesis sliding DFT or mean-shift change points")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="any other SegmenterParams field (float), e.g. merge_rel=0.05")
    ap.add_argument("--physics", choices=("default", "alt"), default="default",
                    help="alt: the differently tuned simulator of walkweigh evaluate")
    ap.add_argument("--sim", action="append", default=[], metavar="NAME=VALUE",
                    help="SimParams field (float) to perturb the physics, e.g. noise_kg=3")
    args = ap.parse_args()
    seg_kw: dict = {k: float(v) for k, v in (a.split("=", 1) for a in args.param)}
    seg_kw["search"] = args.search
    if args.detector_window_s is not None:
        seg_kw["detector_window_s"] = args.detector_window_s
    if args.filter_window_s is not None:
        seg_kw["filter_window_s"] = args.filter_window_s
    p = SegmenterParams(rate_hz=args.rate, **seg_kw)
    m = {k: 0 for k in ("weighed_crossings", "inside_any", "inside_own", "tagged_weighed",
                        "untagged_weighed", "tag_correct", "cows", "found", "unweighable_true",
                        "unweighable_flagged", "weighable", "weighable_weighed",
                        "weighable_read", "weighable_read_weighed")}
    m.update(start_err_ms=[], end_err_ms=[], weight_err=[], tagged_err=[], why={})
    seeds = parse_seeds(args.seeds)
    tic = time.perf_counter()
    n_samples = 0
    for seed in seeds:
        s, out = run_session(seed, args, seg_kw)
        n_samples += s.force_kg.size
        score(s, out, p.min_alone_s, m)
    toc = time.perf_counter() - tic

    def share(a, b):
        return f"{m[a] / m[b]:.3f} ({m[a]}/{m[b]})" if m[b] else "n/a"

    def q(name, qs, scale=1.0, unit=""):
        v = np.asarray(m[name]) * scale
        return " ".join(f"p{int(x)}={np.percentile(v, x):.1f}{unit}" for x in qs) if v.size else "n/a"

    print(f"seeds {args.seeds} ({len(seeds)} sessions x {args.cows} cows), {args.physics} "
          f"physics, rate {args.rate:g} Hz, "
          f"filter {p.filter_window_s} s, {p.search} detector {p.detector_s} s, "
          f"min_alone {p.min_alone_s} s")
    print(f"inside own alone interval : {share('inside_own', 'tagged_weighed')}")
    print(f"inside any alone interval : {share('inside_any', 'weighed_crossings')}")
    print(f"tag correct (weighed)     : {share('tag_correct', 'tagged_weighed')}")
    print(f"untagged weighed          : {m['untagged_weighed']}")
    print(f"boundary error start      : {q('start_err_ms', (50, 90), unit=' ms')}")
    print(f"boundary error end        : {q('end_err_ms', (50, 90), unit=' ms')}")
    print(f"unweighable flagged       : {share('unweighable_flagged', 'unweighable_true')}")
    print(f"found at all              : {share('found', 'cows')}")
    print(f"weighable (>= min_alone) weighed: {share('weighable_weighed', 'weighable')}")
    print(f"  of those whose tag was read : {share('weighable_read_weighed', 'weighable_read')}")
    print(f"weight error of chosen part: {q('weight_err', (50, 95), scale=100, unit=' %')}")
    te = np.asarray(m["tagged_err"])
    print(f"weight error, every weighed tagged crossing vs that cow: "
          f"{q('tagged_err', (50, 95, 99), scale=100, unit=' %')} "
          f"max={100 * te.max() if te.size else float('nan'):.1f} %, "
          f"> 2 %: {int((te > 0.02).sum())}/{te.size}, > 3 %: {int((te > 0.03).sum())}")
    print("why weighable cows were not weighed: " + (", ".join(
        f"{k}: {v}" for k, v in sorted(m["why"].items(), key=lambda kv: -kv[1])) or "-"))
    print(f"speed: {n_samples / toc:,.0f} samples/s ({n_samples} samples in {toc:.1f} s)")


if __name__ == "__main__":
    main()
