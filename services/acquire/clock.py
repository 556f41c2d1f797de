"""Host timestamps for samples and tag reads.

Every sample and tag read is stamped on one clock: the host's monotonic clock, mapped once to wall
time (``HostClock``). A monotonic clock never steps backwards when NTP adjusts the wall clock, so
two reads keep their order and their interval; the single offset makes the values comparable with
the epoch times used in recordings and the herd database.

Serial indicators stream at a nominal rate from their own crystal, and the bytes reach Python in
bursts (USB-serial latency timers, read timeouts, scheduler). Arrival times are therefore the true
sample times plus a non-negative, jittery delay. ``RateEstimator`` turns them into a smooth
timeline ``t_i = t_0 + (i - i_0) / rate``:

* the rate is the least-squares slope of arrival time against sample index over the last
  ``window_s`` seconds (so the indicator's crystal error is measured, not assumed);
* the anchor re-anchors slowly: its target is the lower envelope of the arrivals about that line
  (the least-delayed arrivals, the best available estimate of when samples were taken, since a
  delay is never negative), and it moves toward the target by at most ``max_slew`` of a period
  per sample, so the published spacing never jumps;
* an arrival later than the timeline by more than the gap threshold means samples were lost or the
  stream paused: the gap is counted and the timeline restarts at that arrival;
* published times never exceed the arrival (a sample cannot be stamped after it arrived) and are
  strictly increasing (at least 1 ns apart), whatever the arrivals do.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["Gap", "HostClock", "RateEstimator"]


class HostClock:
    """Monotonic nanosecond clock mapped to wall time by one fixed offset.

    Parameters
    ----------
    monotonic_ns : callable () -> int
        Monotonic clock in ns (``time.monotonic_ns``); injectable for tests.
    wall_ns : callable () -> int
        Wall clock in ns since the epoch (``time.time_ns``), read once at construction.
    """

    def __init__(
        self,
        monotonic_ns: Callable[[], int] = time.monotonic_ns,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self._mono = monotonic_ns
        # Bracket the wall read between two monotonic reads: the midpoint halves the error the
        # time between the calls would otherwise add to the offset.
        m0 = monotonic_ns()
        w = wall_ns()
        m1 = monotonic_ns()
        self.offset_ns = w - (m0 + m1) // 2

    def now_ns(self) -> int:
        """Current time, ns since the epoch, never decreasing."""
        return self._mono() + self.offset_ns

    def to_wall_ns(self, monotonic_ns: int) -> int:
        """Map a reading of the monotonic clock (ns) to ns since the epoch."""
        return monotonic_ns + self.offset_ns


@dataclass(frozen=True)
class Gap:
    """A detected interruption of the sample stream.

    Attributes
    ----------
    index : int
        Index of the first sample after the gap.
    t_ns : int
        Its arrival time, ns.
    late_ns : int
        How much later than the timeline it arrived, ns (~ missing samples x period).
    """

    index: int
    t_ns: int
    late_ns: int


class RateEstimator:
    """Smooth, monotonic sample timestamps and the measured sample rate.

    The published timeline is the line ``t_i = a + i * period``. The period is the least-squares
    slope of arrivals against index; the intercept's target ``a*`` is the lower envelope of the
    arrivals, ``min_j (arrival_j - j * period)`` over the history, i.e. the line through the
    least-delayed arrivals; ``a`` moves toward ``a*`` by at most ``max_slew * period`` per sample,
    so published spacing stays within ``1 +- max_slew`` periods and never jumps.

    Parameters
    ----------
    nominal_rate_hz : float or None
        Rate the indicator is configured for (> 0). Used until enough arrivals are seen; None
        stamps early samples with their arrival times.
    window_s : float
        Length of arrival history for the rate fit and envelope, s (> 0).
    min_span_s : float
        Shortest history before the rate is fitted, s (0 < min_span_s <= window_s).
    max_slew : float
        Largest change of the intercept per sample, as a fraction of the period, in (0, 1).
    gap_s : float
        Minimum lateness counted as a gap, s (> 0). The threshold is the largest of ``gap_s``,
        five periods and six times the measured jitter.
    refit_s : float
        Time between rate and envelope updates, s of arrivals (> 0). Time rather than a sample
        count keeps the cost per second the same at 10 Hz and at 1 kHz.
    """

    def __init__(
        self,
        nominal_rate_hz: float | None = None,
        *,
        window_s: float = 10.0,
        min_span_s: float = 1.0,
        max_slew: float = 0.01,
        gap_s: float = 0.5,
        refit_s: float = 0.5,
    ) -> None:
        if nominal_rate_hz is not None and not nominal_rate_hz > 0:
            raise ValueError(f"nominal_rate_hz must be > 0, got {nominal_rate_hz}")
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        if not 0 < min_span_s <= window_s:
            raise ValueError(f"min_span_s must be in (0, window_s={window_s}], got {min_span_s}")
        if not 0 < max_slew < 1:
            raise ValueError(f"max_slew must be in (0, 1), got {max_slew}")
        if not gap_s > 0:
            raise ValueError(f"gap_s must be > 0, got {gap_s}")
        if not refit_s > 0:
            raise ValueError(f"refit_s must be > 0, got {refit_s}")
        self.nominal_rate_hz = nominal_rate_hz
        self._window_ns = window_s * 1e9
        self._min_span_ns = min_span_s * 1e9
        self._max_slew = max_slew
        self._gap_ns = gap_s * 1e9
        self._refit_ns = refit_s * 1e9
        self._last_refit_ns: int | None = None
        self._period_ns: float | None = None if nominal_rate_hz is None else 1e9 / nominal_rate_hz
        self._jitter_ns = 0.0
        self._hist_i: deque[int] = deque()
        self._hist_t: deque[int] = deque()
        self._i = 0
        # Intercept and its target, both relative to sample index 0: t_i = a + i * period.
        self._a = 0.0
        self._a_target = 0.0
        self._last: int | None = None
        self.gaps: list[Gap] = []

    @property
    def rate_hz(self) -> float | None:
        """Current rate estimate, Hz (None before any estimate and without a nominal rate)."""
        return None if self._period_ns is None else 1e9 / self._period_ns

    @property
    def jitter_ns(self) -> float:
        """Standard deviation of arrival times about the fitted line, ns."""
        return self._jitter_ns

    @property
    def count(self) -> int:
        """Samples stamped so far."""
        return self._i

    def update(self, arrival_ns: int) -> int:
        """Stamp the next sample.

        Parameters
        ----------
        arrival_ns : int
            Host time at which the sample's bytes were read, ns. Expected non-decreasing.

        Returns
        -------
        int
            Published sample time, ns: strictly greater than the previous one and, but for
            those 1 ns steps, not later than ``arrival_ns``.
        """
        i = self._i
        self._i += 1
        floor = -(1 << 62) if self._last is None else self._last + 1
        period = self._period_ns
        if period is None:
            pub = max(arrival_ns, floor)
        else:
            err = arrival_ns - (self._a + i * period)
            threshold = max(self._gap_ns, 5 * period, 6 * self._jitter_ns)
            if self._last is None or err > threshold:
                if self._last is not None:
                    self.gaps.append(Gap(i, arrival_ns, round(err)))
                    # The history before the gap belongs to another segment of the timeline.
                    self._hist_i.clear()
                    self._hist_t.clear()
                self._a = self._a_target = arrival_ns - i * period
            else:
                slew = self._max_slew * period
                self._a += min(max(self._a_target - self._a, -slew), slew)
            pub = max(min(round(self._a + i * period), arrival_ns), floor)
        self._last = pub
        self._hist_i.append(i)
        self._hist_t.append(arrival_ns)
        while arrival_ns - self._hist_t[0] > self._window_ns:
            self._hist_i.popleft()
            self._hist_t.popleft()
        if self._last_refit_ns is None or arrival_ns - self._last_refit_ns >= self._refit_ns:
            self._last_refit_ns = arrival_ns
            self._refit(i)
        return pub

    def _refit(self, i: int) -> None:
        if len(self._hist_t) < 2:
            return
        idx = np.asarray(self._hist_i, dtype=float)
        t = np.asarray(self._hist_t, dtype=float)
        i0, t0 = idx[0], t[0]
        idx -= i0
        t -= t0
        if len(t) >= 10 and t[-1] >= self._min_span_ns:
            slope, intercept = np.polyfit(idx, t, 1)
            if slope > 0:
                self._jitter_ns = float(np.std(t - (slope * idx + intercept)))
                if self._period_ns is not None:
                    # Keep the line continuous at sample i when its slope changes.
                    self._a += i * (self._period_ns - slope)
                else:
                    self._a = self._hist_t[-1] - i * slope
                self._period_ns = float(slope)
        if self._period_ns is not None:
            # Arrival = sample time + a delay >= 0: the least-delayed arrivals mark the line.
            self._a_target = t0 - i0 * self._period_ns + float(np.min(t - idx * self._period_ns))
