"""Baseline weight estimators: plain mean and median of the chosen interval.

These are the references every other method must beat. The rules of Filby (1979), Ren (1992)
and Peiper (1993) (thesis section 2.1 and chapter 8) are added beside them.
"""

from __future__ import annotations

import numpy as np

from services.estimate._base import (
    STATUS_LOW_CONFIDENCE,
    STATUS_OK,
    Prepared,
    WeightEstimate,
    effective_sample_count,
    prepare,
)

#: Below this crossing time (s) a plain average covers less than one gait cycle of a walking cow.
SHORT_INTERVAL_S = 0.5


def _status(p: Prepared) -> tuple[str, str]:
    if p.duration_s < SHORT_INTERVAL_S:
        return STATUS_LOW_CONFIDENCE, f"interval {p.duration_s:.2f} s < {SHORT_INTERVAL_S} s"
    return STATUS_OK, ""


def estimate_mean(samples_kg: np.ndarray, rate_hz: float) -> WeightEstimate:
    """Estimate the weight as the plain mean of the interval.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.

    Returns
    -------
    WeightEstimate
        Mean in kg; uncertainty is the standard error with the sample count corrected for
        autocorrelation (see ``effective_sample_count``).

    """
    p = prepare(samples_kg, rate_hz, "mean")
    if isinstance(p, WeightEstimate):
        return p
    f = p.force_kg
    sem = float(np.std(f, ddof=1) / np.sqrt(effective_sample_count(f))) if f.size > 1 else None
    status, reason = _status(p)
    return WeightEstimate(float(np.mean(f)), sem, status, "mean", reason)


def estimate_median(samples_kg: np.ndarray, rate_hz: float) -> WeightEstimate:
    """Estimate the weight as the median of the interval.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.

    Returns
    -------
    WeightEstimate
        Median in kg; uncertainty is ``1.2533`` (the asymptotic median/mean efficiency ratio for
        Gaussian data) times the autocorrelation-corrected standard error of the mean.

    """
    p = prepare(samples_kg, rate_hz, "median")
    if isinstance(p, WeightEstimate):
        return p
    f = p.force_kg
    sem = (
        float(1.2533 * np.std(f, ddof=1) / np.sqrt(effective_sample_count(f)))
        if f.size > 1
        else None
    )
    status, reason = _status(p)
    return WeightEstimate(float(np.median(f)), sem, status, "median", reason)
