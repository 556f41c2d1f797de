"""A cow's weight history as a picture (``walkweigh cows TAG --plot FILE.png``).

Matplotlib with the non-interactive Agg backend: it runs on a scale computer with no display.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from services.store.reports import CowReport


def plot_cow(r: CowReport, path: str | Path, title: str | None = None) -> Path:
    """Draw every pass (flagged ones in red), the smoothed trajectory, daily weights and alerts.

    Raises
    ------
    ValueError
        The cow has no pass to draw.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not r.passes or r.history is None:
        raise ValueError(f"cow {r.tag} has no weighed pass to plot")
    t = [dt.datetime.fromtimestamp(w.t_ns / 1e9, dt.UTC) for w in r.passes]
    kg = np.array([w.weight_kg for w in r.passes], dtype=float)
    bad = np.asarray(r.history.flags) == "outlier"
    fig, ax = plt.subplots(figsize=(9, 4.2), dpi=110)
    ax.scatter([x for x, b in zip(t, bad, strict=True) if not b], kg[~bad], s=9, c="#4477aa",
               label="pass")
    ax.scatter([x for x, b in zip(t, bad, strict=True) if b], kg[bad], s=14, c="#cc3311", marker="x",
               label=f"flagged pass ({int(bad.sum())})")
    sm = np.asarray(r.history.smoothed_kg, dtype=float)
    sd = np.asarray(r.history.smoothed_sd_kg, dtype=float)
    ax.plot(t, sm, c="#222222", lw=1.6, label="smoothed weight")
    ax.fill_between(t, sm - 2 * sd, sm + 2 * sd, color="#888888", alpha=0.25, lw=0, label="±2 sd")
    if r.days:
        days = [dt.datetime.combine(d.day, dt.time(12), dt.UTC) for d in r.days]
        ax.plot(days, [d.robust_kg for d in r.days], "o", ms=3.5, c="#228833", label="daily weight")
    for n, a in enumerate(r.alerts):
        if isinstance(a.start_day, dt.date):
            ax.axvspan(dt.datetime.combine(a.start_day, dt.time(0), dt.UTC),
                       dt.datetime.combine(a.end_day, dt.time(23, 59), dt.UTC), color="#ee7733", alpha=0.2,
                       label="weight-loss alert" if n == 0 else None)
    pad = 0.05 * (kg.max() - kg.min()) + 1.0
    ax.set_ylim(max(0.0, kg.min() - pad) if kg.min() > 0 else -pad, kg.max() + pad)
    ax.set_ylabel("weight, kg")
    ax.set_title(title or f"cow {r.tag}: {len(r.passes)} passes, {int(bad.sum())} flagged")
    ax.legend(loc="best", fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    fig.autofmt_xdate()
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out
