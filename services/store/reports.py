"""What the farmer reads: each cow's latest weight, trend and alerts, from the stored weighings.

Joins the database (:mod:`services.store.db`) and the per-animal history filter
(:mod:`services.store.history`): a cow's passes with a weight go through
:func:`~services.store.history.filter_history` (outlier flags, filtered weight), the accepted
ones give daily weights, the daily weights a 7-day trend and loss alerts. Nothing is cached:
every report is recomputed from the weighings, so it always agrees with the database.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from services.store.db import Database, Weighing
from services.store.history import (
    Alert,
    DailyWeight,
    HistoryParams,
    HistoryResult,
    daily_weights,
    filter_history,
    trend_kg_per_day,
    weight_loss_alerts,
)
from shared import messages as m

#: Window of the trend shown to the farmer, days.
TREND_DAYS = 7.0
_NS = 1e9


@dataclass(frozen=True)
class CowReport:
    """One cow's history as the farmer sees it.

    Attributes
    ----------
    tag : str
        The cow.
    passes : tuple[Weighing, ...]
        Her weighings that have a weight, in time order.
    history : HistoryResult or None
        Filter output, one entry per pass (None when she has no pass).
    days : tuple[DailyWeight, ...]
        Daily weights from the accepted passes, kg.
    trend_kg_per_day : float
        Theil-Sen slope over the last :data:`TREND_DAYS` days, kg/day; NaN with too few days.
    alerts : tuple[Alert, ...]
        Loss episodes (more than 5 % within 7 days), oldest first.
    reference_kg : float or None
        Herd-file reference weight, kg.
    """

    tag: str
    passes: tuple[Weighing, ...]
    history: HistoryResult | None
    days: tuple[DailyWeight, ...]
    trend_kg_per_day: float
    alerts: tuple[Alert, ...]
    reference_kg: float | None

    @property
    def latest_kg(self) -> float | None:
        """Latest daily weight, kg."""
        return self.days[-1].robust_kg if self.days else None

    @property
    def outliers(self) -> int:
        """Passes the filter flagged."""
        return 0 if self.history is None else int(np.count_nonzero(self.history.is_outlier))

    def current_alert(self) -> Alert | None:
        """The latest alert if its window ends on the latest day (an ongoing loss)."""
        if self.alerts and self.days and self.alerts[-1].end_day == self.days[-1].day:
            return self.alerts[-1]
        return None


def cow_report(db: Database, tag: str, tz_offset_s: float = 0.0,
               params: HistoryParams = HistoryParams()) -> CowReport:  # noqa: B008 - frozen
    """Build one cow's report from the database.

    Parameters
    ----------
    db : Database
        Open herd database.
    tag : str
        The cow.
    tz_offset_s : float
        Farm time minus UTC, seconds: where a day starts.
    params : HistoryParams
        History filter settings.
    """
    passes = tuple(w for w in db.weighings(tag=tag) if w.weight_kg is not None)
    ref = db.herd_reference(tag)
    if not passes:
        return CowReport(tag, passes, None, (), math.nan, (), ref)
    t_s = np.array([w.t_ns for w in passes], dtype=float) / _NS
    kg = np.array([w.weight_kg for w in passes], dtype=float)
    hist = filter_history(t_s, kg, params)
    days = tuple(daily_weights(t_s, kg, hist.flags, tz_offset_s=tz_offset_s))
    day_list = [d.day for d in days]
    day_kg = [d.robust_kg for d in days]
    trend = trend_kg_per_day(day_list, day_kg, window_days=TREND_DAYS)
    alerts = tuple(weight_loss_alerts(day_list, day_kg, window_days=TREND_DAYS))
    return CowReport(tag, passes, hist, days, trend, alerts, ref)


def herd_reports(db: Database, tz_offset_s: float = 0.0,
                 progress: Callable[[int, int], None] | None = None) -> Iterator[CowReport]:
    """Every cow's report, by tag; ``progress(done, total)`` after each cow."""
    tags = db.tags()
    for i, tag in enumerate(tags, start=1):
        yield cow_report(db, tag, tz_offset_s)
        if progress is not None:
            progress(i, len(tags))


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 3)


def alert_message(a: Alert) -> m.CowAlert:
    """An alert as it travels on the bus."""
    return m.CowAlert(start_day=str(a.start_day), end_day=str(a.end_day),
                      start_kg=round(a.start_kg, 3), end_kg=round(a.end_kg, 3),
                      loss_fraction=round(a.loss_fraction, 5))


def history_message(r: CowReport, t_ns: int) -> m.CowHistory:
    """A cow's report as the reply to a history query."""
    return m.CowHistory(
        seq=0, t_ns=t_ns, tag=r.tag, passes=len(r.passes), outliers=r.outliers,
        latest_kg=_num(r.latest_kg), trend_kg_per_day=_num(r.trend_kg_per_day),
        reference_kg=_num(r.reference_kg),
        days=[m.CowDay(day=str(d.day), weight_kg=round(d.robust_kg, 3), passes=d.n_passes)
              for d in r.days],
        alerts=[alert_message(a) for a in r.alerts])


def latest_message(r: CowReport) -> m.CowLatest:
    """A cow's line of the herd table."""
    alert = r.current_alert()
    return m.CowLatest(
        tag=r.tag, last_pass_t_ns=r.passes[-1].t_ns if r.passes else 0,
        latest_kg=_num(r.latest_kg), latest_day=str(r.days[-1].day) if r.days else "",
        trend_kg_per_day=_num(r.trend_kg_per_day),
        alert=alert_message(alert) if alert is not None else None)
