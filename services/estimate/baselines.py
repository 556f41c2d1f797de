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


# --- Historical rules (thesis section 2.1 and chapter 8) -------------------------------------
#
# The thesis describes each rule in a sentence or two; the readings below are ours and are meant
# as faithful, simple baselines, not reconstructions of the original firmware.

#: Filby et al. (1979) and Peiper et al. (1993): reject a weight more than 30 kg from the reference.
REFERENCE_TOLERANCE_KG = 30.0
#: Ren et al. (1992): keep only samples within 5 % of the reference weight.
REN_TOLERANCE = 0.05
#: Running-average window of the historical rules in s. Their indicators sampled at 5-20 Hz and
#: averaged over about a second; one second also spans about one step cycle of a walking cow.
HISTORICAL_WINDOW_S = 1.0


def _running_means(f: np.ndarray, n_win: int) -> np.ndarray:
    c = np.concatenate(([0.0], np.cumsum(f)))
    return (c[n_win:] - c[:-n_win]) / n_win


def _check_reference(
    w: float, reference_kg: float | None, tolerance_kg: float, method: str
) -> WeightEstimate | None:
    if reference_kg is not None and abs(w - reference_kg) > tolerance_kg:
        return WeightEstimate(
            None,
            None,
            "unweighable",
            method,
            f"rejected: {w:.1f} kg is more than {tolerance_kg:.0f} kg from reference "
            f"{reference_kg:.1f} kg",
        )
    return None


def estimate_filby(
    samples_kg: np.ndarray,
    rate_hz: float,
    reference_kg: float | None = None,
    window_s: float = HISTORICAL_WINDOW_S,
) -> WeightEstimate:
    """Filby et al. (1979): the peak of the running average, checked against the reference.

    Our reading of "the measured force ... was averaged and the peak of the signal was recorded as
    new measured body mass ... rejected if [it differed by more than] +/- 30 kilograms" (thesis
    sections 2.1 and 8): a running mean over ``window_s`` (or the whole interval if shorter), its
    maximum is the weight. The peak of a running mean is biased upwards by the residual gait
    oscillation, which is why the rule did badly for fast cows.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.
    reference_kg : float or None, optional
        Previous weight of the cow in kg; if given, a result more than 30 kg away is unweighable.
    window_s : float, optional
        Running-average window in s.

    Returns
    -------
    WeightEstimate
        The weight; uncertainty is the spread (std) of the running means.

    """
    p = prepare(samples_kg, rate_hz, "filby")
    if isinstance(p, WeightEstimate):
        return p
    n_win = int(np.clip(round(window_s * p.rate_hz), 1, p.force_kg.size))
    rm = _running_means(p.force_kg, n_win)
    w = float(np.max(rm))
    rej = _check_reference(w, reference_kg, REFERENCE_TOLERANCE_KG, "filby")
    if rej is not None:
        return rej
    status, reason = _status(p)
    return WeightEstimate(w, float(np.std(rm)) if rm.size > 1 else None, status, "filby", reason)


def estimate_ren(
    samples_kg: np.ndarray,
    rate_hz: float,
    reference_kg: float | None = None,
    tolerance: float = REN_TOLERANCE,
) -> WeightEstimate:
    """Ren et al. (1992): average the samples that lie within 5 % of the reference weight.

    Our reading of "if the measured data points were within the 5 % of reference value, they were
    recorded and averaged" (thesis sections 2.1 and 8). Without a reference (e.g. a new cow) the
    median of the interval stands in for it, which turns the rule into a trimmed mean.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.
    reference_kg : float or None, optional
        Reference weight of the cow for this milking in kg; the interval median if None.
    tolerance : float, optional
        Accepted relative deviation from the reference.

    Returns
    -------
    WeightEstimate
        Unweighable when fewer than 5 samples fall inside the band.

    """
    p = prepare(samples_kg, rate_hz, "ren")
    if isinstance(p, WeightEstimate):
        return p
    ref = float(np.median(p.force_kg)) if reference_kg is None else float(reference_kg)
    keep = p.force_kg[np.abs(p.force_kg - ref) <= tolerance * abs(ref)]
    if keep.size < 5:
        return WeightEstimate(
            None, None, "unweighable", "ren", f"only {keep.size} samples within {tolerance:.0%}"
        )
    sem = float(np.std(keep, ddof=1) / np.sqrt(effective_sample_count(keep)))
    status, reason = _status(p)
    return WeightEstimate(float(np.mean(keep)), sem, status, "ren", reason)


def estimate_peiper(
    samples_kg: np.ndarray,
    rate_hz: float,
    reference_kg: float | None = None,
    window_s: float = HISTORICAL_WINDOW_S,
) -> WeightEstimate:
    """Peiper et al. (1993): pick the steadiest value from a vector of running averages.

    Our reading of "averaging of incoming force signal and then a special algorithm recognised the
    relevant body weight from a vector of averaged data ... validated comparing to the reference
    value with allowed error margin of 30 kilograms" (thesis sections 2.1 and 8): running means
    over ``window_s`` form the vector; the selected value is the running mean at the point where
    the vector changes least (smallest absolute slope, i.e. the flattest stretch of the averaged
    signal), then checked against the reference.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz.
    reference_kg : float or None, optional
        Previous weight of the cow in kg; if given, a result more than 30 kg away is unweighable.
    window_s : float, optional
        Running-average window in s.

    Returns
    -------
    WeightEstimate
        The weight; uncertainty is the spread (std) of the running means.

    """
    p = prepare(samples_kg, rate_hz, "peiper")
    if isinstance(p, WeightEstimate):
        return p
    n_win = int(np.clip(round(window_s * p.rate_hz), 1, p.force_kg.size))
    rm = _running_means(p.force_kg, n_win)
    if rm.size >= 3:
        slope = np.abs(np.gradient(rm))
        w = float(rm[int(np.argmin(slope))])
    else:
        w = float(np.mean(rm))
    rej = _check_reference(w, reference_kg, REFERENCE_TOLERANCE_KG, "peiper")
    if rej is not None:
        return rej
    status, reason = _status(p)
    return WeightEstimate(w, float(np.std(rm)) if rm.size > 1 else None, status, "peiper", reason)
