"""Simulated sessions as files: what ``walkweigh sim`` writes, and the reference herd of ``up``.

The files have exactly the formats ``walkweigh import-csv`` and ``walkweigh process --herd``
read, so a simulated session travels the same path as one from another system.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from services.acquire.simulator import SimParams
from services.acquire.sources import sim_herd, sim_sessions

#: Reference weights of the simulated herd differ from the true weights by this relative
#: standard deviation: they stand for weights known from earlier days.
REFERENCE_SPREAD = 0.02


def reference_herd(seed: int, n_cows: int) -> dict[str, float]:
    """Reference weights of the simulated herd (true weight times ``1 + N(0, 2 %)``)."""
    rng = np.random.default_rng([seed, 7])
    return {tag: round(kg * (1.0 + REFERENCE_SPREAD * rng.standard_normal()), 1)
            for tag, kg in sim_herd(seed, n_cows)}


def write_herd_csv(path: str | Path, refs: dict[str, float]) -> None:
    """Write ``tag,reference_weight_kg``."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tag", "reference_weight_kg"])
        for tag, kg in refs.items():
            w.writerow([tag, kg])


def add_sim_args(p: argparse.ArgumentParser) -> None:
    """Flags of ``walkweigh sim``."""
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default %(default)s)")
    p.add_argument("--cows", type=int, default=12, help="cows in the herd (default %(default)s)")
    p.add_argument("--groups", type=int, default=1, help="milkings (default %(default)s)")
    p.add_argument("--rate", type=float, default=100.0, help="sample rate, Hz (default %(default)s)")
    p.add_argument("--t0", type=float, default=1_700_000_000.0, help="start, s since epoch")
    p.add_argument("--physics", choices=("default", "alt"), default="default",  # evaluation.PHYSICS
                   help="simulator physics: ours, or the differently tuned one of evaluate")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a SimParams field on top of --physics, e.g. antenna_x_m=0.6 (repeatable)")
    p.add_argument("--out", required=True, help="folder for samples.csv, rfid.csv, herd.csv, truth.json")


def sim_params(physics: str, settings: list[str], rate_hz: float) -> SimParams:
    """The :class:`SimParams` of ``walkweigh sim``'s ``--physics``, ``--set`` and ``--rate``.

    Raises
    ------
    ValueError
        An item is not ``NAME=VALUE``, names no ``SimParams`` field, holds no number, or the
        parameters fail the simulator's checks.
    """
    from services.evaluation import PHYSICS  # here: it loads the estimators and the segmenter

    fields = {f.name: f for f in dataclasses.fields(SimParams)}
    kw: dict[str, object] = dict(PHYSICS[physics])
    for item in settings:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"--set {item!r}: expected NAME=VALUE, e.g. antenna_x_m=0.6")
        if name not in fields or name == "rate_hz":
            hint = "use --rate" if name == "rate_hz" else "see SimParams in services/acquire/simulator.py"
            raise ValueError(f"--set {item!r}: no simulator parameter {name!r} ({hint})")
        kind = int if fields[name].type in (int, "int") else float
        try:
            kw[name] = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise ValueError(f"--set {item!r}: {text!r} is not {what}") from None
    return SimParams(**kw, rate_hz=rate_hz)


def write_sim(args: argparse.Namespace) -> Path:
    """Write a simulated session's samples, tag reads, herd and truth to a folder.

    Raises
    ------
    ValueError
        The simulator cannot run at ``args.rate``, or a ``--set`` is wrong (see
        :func:`sim_params`; checked before any file is written).
    """
    params = sim_params(args.physics, args.set, args.rate)  # its checks, before a half-written folder
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    truth = []
    with open(out / "samples.csv", "w") as fs, open(out / "rfid.csv", "w") as fr:
        fs.write("t,force_kg\n")
        fr.write("t,tag\n")
        for sess in sim_sessions(args.seed, args.cows, args.groups, args.rate, int(args.t0 * 1e9),
                                 params):
            t0 = sess.t0_ns / 1e9
            t = t0 + np.arange(len(sess.force_kg)) / sess.rate_hz
            fs.writelines(f"{a:.4f},{b:.3f}\n" for a, b in zip(t, sess.force_kg, strict=True))
            fr.writelines(f"{t0 + a:.4f},{tag}\n" for a, tag in zip(sess.tag_t_s, sess.tag_ids, strict=True))
            for c in sess.cows:
                truth.append({"tag": c.tag, "weight_kg": c.weight_kg, "kind": c.kind,
                              "t_on": t0 + c.t_on_s, "t_off": t0 + c.t_off_s,
                              "alone_full": [[t0 + a, t0 + b] for a, b in c.alone_full_s],
                              "sequence": c.sequence, "speed_m_s": c.speed_m_s})
    write_herd_csv(out / "herd.csv", reference_herd(args.seed, args.cows))
    (out / "truth.json").write_text(json.dumps(truth, indent=1))
    return out
