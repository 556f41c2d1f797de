"""What `walkweigh process` weighs with and without a herd file, over several milkings.

A crowded pass is weighed only against the cow's reference weight. Live, the store gives the
median of her latest good weighings, else the herd file's; `process` does the same offline
(``ReferenceBook``). This simulates milkings of a herd (as `walkweigh up` and `walkweigh sim
--groups` do: every cow crosses once a milking), runs the offline pipeline on them four ways and
prints, per way, the weighable passes (alone with four legs >= ``min_alone_s``) that got a weight
with her tag, how many of those weights were more than 2 % off, and the worst:

- herd file only, as `process` did before the reference book (``--herd``);
- no herd file and no history: only lone passes can be weighed;
- the reference book without a herd file (her earlier weighings in the recording);
- the reference book and the herd file (what `process --herd` does now).

    python benchmarks/process_references.py --seeds 1-8 --cows 12 --milkings 6
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator

from services.acquire.sources import Samples, SimSession, session_events, sim_sessions
from services.evaluation import _weighable
from services.pipeline import RawEvent, ReferenceBook, process_events
from services.simtools import reference_herd
from shared import messages as m
from shared.config import Settings
from shared.recording import SampleArrays


def _events(sessions: list[SimSession]) -> Iterator[RawEvent]:
    for sess in sessions:
        for ev in session_events(sess, 20):
            if isinstance(ev, Samples):
                yield "samples", SampleArrays("w1", ev.rate_hz, ev.t_ns, ev.force_kg)
            else:
                yield "tag", m.TagRead(seq=0, t_ns=ev.t_ns, scale="w1", tag=ev.tag, raw=ev.tag)


def _run(sessions: list[SimSession], references: Callable[[str], float | None],
         book: ReferenceBook | None, settings: Settings) -> tuple[int, int, list[float]]:
    """(weighable passes, of those weighed with her tag, their errors in %)."""
    found = []
    for r in process_events(_events(sessions), settings, references):
        if book is not None:
            book.record(r.crossing.tag, r.weight_kg, r.status)
        found.append(r)
    n = 0
    errors = []
    for sess in sessions:
        for cow in sess.cows:
            if not _weighable(cow, settings.segment.min_alone_s):
                continue
            n += 1
            on = sess.t0_ns + int(cow.t_on_s * 1e9)
            off = sess.t0_ns + int(cow.t_off_s * 1e9)
            mine = [r.weight_kg for r in found if r.crossing.tag == cow.tag and r.weight_kg is not None
                    and on <= r.crossing.t_start_ns <= off]
            if mine:
                errors.append(abs(mine[0] / cow.weight_kg - 1) * 100)
    return n, len(errors), errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-8")
    ap.add_argument("--cows", type=int, default=12)
    ap.add_argument("--milkings", type=int, default=6)
    args = ap.parse_args()
    a, _, b = args.seeds.partition("-")
    seeds = range(int(a), int(b or a) + 1)
    settings = Settings()
    ways = {
        "herd file only (before)": lambda herd: (herd.get, None),
        "no herd file, no history": lambda herd: ({}.get, None),
        "no herd file, her earlier weighings": lambda herd: (book := ReferenceBook({}), book),
        "herd file and her earlier weighings": lambda herd: (book := ReferenceBook(herd), book),
    }
    print(f"seeds {args.seeds}, {args.cows} cows x {args.milkings} milkings each\n")
    print(f"{'references':38s} {'weighed/weighable':>20s} {'> 2 % off':>10s} {'max %':>7s}")
    for name, make in ways.items():
        total = weighed = 0
        errors: list[float] = []
        for seed in seeds:
            sessions = list(sim_sessions(seed, args.cows, args.milkings, 100.0, 0))
            references, book = make(reference_herd(seed, args.cows))
            n, k, e = _run(sessions, references, book, settings)
            total, weighed, errors = total + n, weighed + k, errors + e
        worst = max(errors) if errors else float("nan")
        print(f"{name:38s} {weighed:>7d}/{total:<5d} {100 * weighed / total:5.1f} % "
              f"{sum(x > 2 for x in errors):>8d} {worst:7.2f}")


if __name__ == "__main__":
    main()
