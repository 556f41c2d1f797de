"""Whole-cycle estimator: the mean over an integer number of gait periods.

Beyond the thesis. The vertical force of a cow walking steadily is periodic with the step
period ``P`` (thesis section 6.1: one force oscillation per step), and the force averaged over any
whole number of periods is her weight, whatever the waveform (sharp stance peaks, heel strikes,
ringing excited by every touchdown all repeat with the gait). A mean-plus-few-harmonics model
cannot represent a sharp waveform exactly, so its constant term is biased when the interval holds
a non-integer number of cycles; the whole-cycle mean has no such bias.

The period is found with the squared difference function of YIN (de Cheveigne and Kawahara,
2002), ``d(tau) = mean_t (x[t + tau] - x[t])**2``, which vanishes at the period for any periodic
waveform (all lags at once from running energies and one FFT autocorrelation), refined to a
fraction of a sample by a parabola through the minimum. The weight is the
average of all sliding means with window ``k P`` (``k`` the largest whole number of periods that
leaves room to slide), computed exactly at fractional window lengths from the cumulative integral
of the piecewise-constant samples.

When the interval is too short to hold a period plus some overlap, or the signal is not periodic
enough (``d`` at the best lag is not clearly below its average, e.g. a standing cow whose force is
flat, or pure noise), the estimate is the gait-harmonic fit when that fit is confident (status
``ok``: small residual and uncertainty), else the plain mean of the interval; its uncertainty is
at least the distance between the two. Short of a whole period, the harmonic fit's constant term
rests on the waveform it assumes (a sinusoid at the fitted frequency); where the force does not
follow it, as on most stretches a crowd leaves (0.8 s), that cost more than the part of a cycle the
mean is biased by. Through the whole pipeline on development seeds 1-40, with three gait
waveforms (default, alt, no heel strike and a cosine-shaped stance), the passes weighed more than
1 % off went from 91 to 68, 46 to 45 and 79 to 53, those more than 2 % off from 21 to 20, 27 to 25
and 34 to 25 (the plain mean alone: the same within one pass). On whole true alone intervals the
plain mean alone was worse (APE 0.035 -> 0.046 %); with the confident harmonic fit kept, 0.038 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.estimate._base import (
    STATUS_LOW_CONFIDENCE,
    STATUS_OK,
    WeightEstimate,
    prepare,
)
from services.estimate.harmonic import estimate_harmonic


@dataclass(frozen=True)
class CycleParams:
    """Settings of the whole-cycle estimator.

    Attributes
    ----------
    period_min_s, period_max_s : float
        Search range of the gait (step) period in s, ``0 < period_min_s < period_max_s``.
    min_overlap : float
        Fewest samples compared at a lag, as a fraction of the lag, > 0: ``d(tau)`` needs that
        many pairs to be meaningful, so an interval must hold ``(1 + min_overlap)`` periods.
    max_dip_ratio : float
        ``d`` at the chosen lag must be below this fraction of the mean of ``d`` over the
        searched lags, in (0, 1); above it the signal is not periodic enough.

    """

    period_min_s: float = 0.2
    period_max_s: float = 2.5
    min_overlap: float = 0.25
    max_dip_ratio: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 < self.period_min_s < self.period_max_s:
            raise ValueError(
                f"need 0 < period_min_s < period_max_s, got {self.period_min_s}, {self.period_max_s}"
            )
        if self.min_overlap <= 0.0:
            raise ValueError(f"min_overlap must be > 0, got {self.min_overlap}")
        if not 0.0 < self.max_dip_ratio < 1.0:
            raise ValueError(f"max_dip_ratio must be in (0, 1), got {self.max_dip_ratio}")


@dataclass(frozen=True)
class CycleFit:
    """Period and whole-cycle mean of one interval.

    Attributes
    ----------
    period_s : float
        Estimated gait period, s.
    n_periods : int
        Whole periods in the averaging window.
    weight_kg : float
        Mean of the sliding whole-cycle means, kg.
    spread_kg : float
        Standard deviation of the sliding whole-cycle means, kg (zero for a perfectly periodic
        signal without noise).
    dip_ratio : float
        ``d(period) / mean(d)``; small for a clearly periodic signal.
    aperiodic_sd_kg : float
        ``sqrt(d(period) / 2)``: the standard deviation of what does not repeat with the period
        (sensor noise, irregular steps), kg.

    """

    period_s: float
    n_periods: int
    weight_kg: float
    spread_kg: float
    dip_ratio: float
    aperiodic_sd_kg: float


def _interp_nans(x: np.ndarray) -> np.ndarray:
    bad = ~np.isfinite(x)
    if not bad.any():
        return x
    idx = np.arange(x.size)
    out = x.copy()
    out[bad] = np.interp(idx[bad], idx[~bad], x[~bad])
    return out


def _sliding_means(x: np.ndarray, window: float) -> np.ndarray:
    """Means over ``[s, s + window)`` for integer ``s``, exact for fractional windows.

    The samples are read as piecewise constant over unit intervals, whose running integral is
    piecewise linear and is interpolated exactly.
    """
    c = np.concatenate(([0.0], np.cumsum(x)))
    starts = np.arange(0, int(np.floor(x.size - window)) + 1, dtype=float)
    ends = starts + window
    c_end = np.interp(ends, np.arange(c.size, dtype=float), c)
    return (c_end - c[starts.astype(int)]) / window


def _difference_function(x: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """YIN's ``d(tau) = mean_t (x[t + tau] - x[t])**2`` at every lag of ``lags`` (1 <= lag < n).

    Expanded, ``sum_t (x[t + tau] - x[t])**2 = E(tau, n) + E(0, n - tau) - 2 r(tau)``, with ``E(a, b)``
    the energy of ``x[a:b]`` (a running sum of squares) and ``r`` the autocorrelation, so all lags
    cost one FFT instead of one pass over the interval each. ``d`` does not change when a constant
    is added to ``x``, so the mean is removed first: the cancellation then costs an absolute error of
    about 1e-16 of the oscillation's energy (the direct sums agree to ~1e-12 relative at the dip).
    """
    n = x.size
    c = x - np.mean(x)
    energy = np.concatenate(([0.0], np.cumsum(c * c)))
    spec = np.fft.rfft(c, 2 * n)
    r = np.fft.irfft(spec.real**2 + spec.imag**2, 2 * n)[lags]
    sums = (energy[n] - energy[lags]) + energy[n - lags] - 2.0 * r
    return np.maximum(sums, 0.0) / (n - lags)


def fit_cycles(
    force_kg: np.ndarray, rate_hz: float, params: CycleParams = CycleParams()
) -> CycleFit | None:
    """Estimate the gait period and the whole-cycle mean of an interval.

    Parameters
    ----------
    force_kg : numpy.ndarray, shape (n,)
        Uniformly sampled force in kg (finite).
    rate_hz : float
        Sample rate in Hz.
    params : CycleParams, optional
        Settings.

    Returns
    -------
    CycleFit or None
        None when the interval cannot hold ``1 + min_overlap`` periods of the shortest period,
        or no lag is periodic enough.

    """
    x = np.asarray(force_kg, dtype=float)
    n = x.size
    lag_min = max(2, int(np.floor(params.period_min_s * rate_hz)))
    lag_max = min(
        int(np.ceil(params.period_max_s * rate_hz)), int(np.floor(n / (1.0 + params.min_overlap)))
    )
    if lag_max < lag_min + 2:
        return None
    lags = np.arange(lag_min - 1, lag_max + 2)
    lags = lags[(lags >= 1) & (lags < n - 1)]
    d = _difference_function(x, lags)
    inner = (lags >= lag_min) & (lags <= lag_max)
    ref = float(np.mean(d[inner]))
    if ref <= 0.0:
        return None  # a perfectly flat signal: nothing periodic to find
    cand = np.flatnonzero(inner)
    i = int(cand[np.argmin(d[cand])])
    dip = float(d[i] / ref)
    if dip > params.max_dip_ratio:
        return None
    lag = float(lags[i])
    if 0 < i < lags.size - 1:
        # Parabola through the minimum and its neighbours: the period to a fraction of a sample.
        y0, y1, y2 = d[i - 1], d[i], d[i + 1]
        den = y0 - 2.0 * y1 + y2
        if den > 0.0:
            lag += float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))
    k = max(1, int(np.floor(n / (lag * (1.0 + params.min_overlap)))))
    means = _sliding_means(x, k * lag)
    return CycleFit(
        period_s=lag / rate_hz,
        n_periods=k,
        weight_kg=float(np.mean(means)),
        spread_kg=float(np.std(means)),
        dip_ratio=dip,
        aperiodic_sd_kg=float(np.sqrt(d[i] / 2.0)),
    )


#: With a single whole period in the interval, its mean and the harmonic fit must agree this
#: closely (relative) for the whole-cycle mean to stand.
SINGLE_PERIOD_AGREE = 0.015
#: How :func:`estimate_cycles`'s reason begins when its weight is not a mean over two or more
#: whole gait cycles (no period found, or one period that disagrees with the harmonic fit).
NO_PERIOD = "no clear gait period"
ONE_PERIOD = "single gait period"


def estimate_cycles(
    samples_kg: np.ndarray, rate_hz: float, params: CycleParams = CycleParams()
) -> WeightEstimate:
    """Estimate the weight as the mean over whole gait periods.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg; a few NaNs are interpolated over.
    rate_hz : float
        Sample rate in Hz.
    params : CycleParams, optional
        Settings.

    Returns
    -------
    WeightEstimate
        Method ``"cycles"``. The uncertainty combines the spread of the sliding whole-cycle means
        (non-periodic residue such as sway or a changing pace) and the noise left in one
        whole-cycle mean. When no period can be established (same method name, reason saying
        so) the weight is the gait-harmonic fit if that fit is confident, else the plain mean of
        the interval (see the module notes), the uncertainty at least the distance between the
        two; that is ``"low_confidence"`` when the force oscillates by more than 1 % of the
        weight (a gait without a whole period in the interval).

    """
    p = prepare(samples_kg, rate_hz, "cycles")
    if isinstance(p, WeightEstimate):
        return p
    x = _interp_nans(np.asarray(samples_kg, dtype=float).ravel())
    fit = fit_cycles(x, p.rate_hz, params)
    if fit is not None and fit.n_periods < 2:
        # One whole period only: its mean hangs on the period estimate alone (a period 10 % off
        # moves it by several percent when the gait swings by +-20 %). Cross-check it with the
        # harmonic fit, which uses the whole interval: keep it when they agree, else trust the
        # harmonic fit and say the interval is doubtful.
        h = estimate_harmonic(samples_kg, rate_hz)
        gap = abs(fit.weight_kg - h.weight_kg) if h.weight_kg is not None else 0.0
        if h.weight_kg is not None and gap > SINGLE_PERIOD_AGREE * abs(h.weight_kg):
            return WeightEstimate(h.weight_kg, max(h.uncertainty_kg or 0.0, gap), STATUS_LOW_CONFIDENCE,
                                  "cycles", f"{ONE_PERIOD} {fit.weight_kg:.1f} kg disagrees with "
                                  "the harmonic fit")
    if fit is None:
        # No whole period to average over: the harmonic fit if it is confident, else the plain
        # mean; the other one bounds the uncertainty (see the module notes).
        h = estimate_harmonic(samples_kg, rate_hz)
        if h.weight_kg is None:
            return WeightEstimate(None, None, h.status, "cycles", h.reason)
        mean_kg = float(np.mean(p.force_kg))  # as the "mean" method
        sigma = max(h.uncertainty_kg or 0.0, abs(mean_kg - h.weight_kg))
        status = h.status
        if status == STATUS_OK:
            weight_kg, reason = h.weight_kg, f"{NO_PERIOD}; harmonic fit"
        else:
            weight_kg = mean_kg
            reason = (f"{NO_PERIOD}; plain mean (harmonic fit {h.weight_kg:.1f} kg"
                      + (f", {h.reason}" if h.reason else "") + ")")
        # A force that swings by more than 1 % of the weight (gait oscillations are 2-10 %, a
        # standing cow's sway well under 1 %) without a whole period in the interval: the
        # interval is shorter than a step and no estimator can average the gait out.
        if status == STATUS_OK and np.std(p.force_kg) > 0.01 * abs(weight_kg):
            status = STATUS_LOW_CONFIDENCE
            reason += "; oscillating force without a whole gait period"
        return WeightEstimate(weight_kg, sigma, status, "cycles", reason)
    # What does not repeat with the period is left in the whole-cycle mean; d(P) = 2 var of it
    # (for white noise), so its standard error over the window is sqrt(d(P) / 2 / window).
    # First differences would not do: at 50 Hz they are dominated by the gait itself.
    window = fit.n_periods * fit.period_s * p.rate_hz
    sigma = float(np.hypot(fit.spread_kg, fit.aperiodic_sd_kg / np.sqrt(window)))
    status, reason = STATUS_OK, ""
    if sigma > 0.01 * abs(fit.weight_kg):
        status, reason = STATUS_LOW_CONFIDENCE, f"uncertainty {sigma:.1f} kg > 1%"
    return WeightEstimate(fit.weight_kg, sigma, status, "cycles", reason)
