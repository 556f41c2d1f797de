"""Weight-history filter on the real kfino walk-over passes: what it flags, what it keeps.

Usage::

    python benchmarks/history.py [--data DIR] [--out DIR]

Per data set and animal it prints the passes, the flagged passes, how many of the zeros and of
the double weights (> 1.6x the animal's +-3-day running median of positive passes, a rule
independent of the filter) are flagged, the smoothed trajectory's range, the largest step
between consecutive passes, the fitted share of good passes and the wall time of
``filter_history``. With matplotlib importable it also writes one PNG per data set to ``--out``;
without it, it says so and skips the figures (matplotlib is not a project dependency).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from services.store.history import daily_weights, filter_history
from services.store.weighings_csv import group_by_tag, read_weighings_csv

DATA_SETS = ("spring1", "merinos1", "merinos2", "lambs")
DAY = 86400.0


def running_median(t: np.ndarray, w: np.ndarray, half_window_s: float = 3 * DAY) -> np.ndarray:
    pos = w > 0
    return np.array([np.median(w[pos & (np.abs(t - ti) <= half_window_s)]) for ti in t])


def load(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    records, report = read_weighings_csv(path, tag_col="IDE", weight_col="Poids", time_col="Day")
    if report.n_rejected:
        print("  import:", report.summary())
    return group_by_tag(records)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data" / "kfino")
    ap.add_argument("--out", type=Path, default=Path("/tmp/walkweigh-history"))
    args = ap.parse_args()
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        plt = None
        print("matplotlib is not importable: figures skipped (not a project dependency)")

    header = (
        f"{'data set':9} {'tag':>5} {'passes':>6} {'flagged':>8} {'zeros':>9} {'doubles':>9} "
        f"{'trajectory kg':>14} {'max step':>8} {'p_ok':>5} {'days':>4} {'ms':>6}"
    )
    print(header)
    for name in DATA_SETS:
        series = load(args.data / f"{name}.csv")
        panels = []
        for tag, (t, w) in series.items():
            t0 = time.perf_counter()
            res = filter_history(t, w)
            ms = (time.perf_counter() - t0) * 1e3
            zeros = w == 0
            doubles = w > 1.6 * running_median(t, w)
            order = np.argsort(t, kind="stable")
            step = float(np.max(np.abs(np.diff(res.smoothed_kg[order])))) if w.size > 1 else 0.0
            days = daily_weights(t, w, res.flags)
            print(
                f"{name:9} {tag[-5:]:>5} {w.size:6d} "
                f"{res.is_outlier.sum():4d} {res.is_outlier.mean():3.0%} "
                f"{(res.is_outlier & zeros).sum():4d}/{zeros.sum():<4d} "
                f"{(res.is_outlier & doubles).sum():4d}/{doubles.sum():<4d} "
                f"{res.smoothed_kg.min():6.1f}-{res.smoothed_kg.max():<6.1f} "
                f"{step:8.2f} {res.p_ok:5.2f} {len(days):4d} {ms:6.1f}"
            )
            panels.append((tag, t, w, res))
        if plt is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            fig, axes = plt.subplots(len(panels), 1, figsize=(10, 3.2 * len(panels)), squeeze=False)
            for ax, (tag, t, w, res) in zip(axes[:, 0], panels, strict=True):
                d = (t - t.min()) / DAY
                order = np.argsort(d, kind="stable")
                ok = ~res.is_outlier
                ax.plot(d[ok], w[ok], ".", color="tab:blue", ms=4, label="ok pass")
                ax.plot(d[~ok], w[~ok], "x", color="tab:red", ms=4, label="flagged pass")
                s, sd = res.smoothed_kg[order], res.smoothed_sd_kg[order]
                ax.plot(d[order], s, "-", color="k", lw=1.2, label="smoothed")
                ax.fill_between(d[order], s - 2 * sd, s + 2 * sd, color="k", alpha=0.15, lw=0)
                ax.set_title(f"{name} {tag}")
                ax.set_xlabel("days since first pass")
                ax.set_ylabel("kg")
                ax.legend(loc="upper left", fontsize=8)
            fig.tight_layout()
            png = args.out / f"history_{name}.png"
            fig.savefig(png, dpi=110)
            plt.close(fig)
            print(f"  figure: {png}")


if __name__ == "__main__":
    main()
