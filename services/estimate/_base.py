"""Shared result type and input preparation for every weight estimator.

Interval convention: an estimator receives the raw force samples of one chosen interval (one
cow alone on the platform with all four legs), a 1-D array in kg of force, sampled uniformly at
``rate_hz``; sample ``k`` lies at ``t = k / rate_hz`` seconds from the start of the interval and the
crossing time is ``Tc = len(samples) / rate_hz``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATUS_OK = "ok"
STATUS_LOW_CONFIDENCE = "low_confidence"
STATUS_OUT_OF_RANGE = "out_of_training_range"
STATUS_UNWEIGHABLE = "unweighable"
STATUSES = (STATUS_OK, STATUS_LOW_CONFIDENCE, STATUS_OUT_OF_RANGE, STATUS_UNWEIGHABLE)

#: Largest fraction of NaN/inf samples that is ignored; more makes the interval unweighable.
MAX_BAD_FRACTION = 0.05
#: Fewest finite samples any estimator accepts.
MIN_SAMPLES = 5


@dataclass(frozen=True)
class WeightEstimate:
    """The body weight estimated from one interval.

    Attributes
    ----------
    weight_kg : float or None
        Estimated body weight in kg; None only when ``status == "unweighable"``.
    uncertainty_kg : float or None
        1-sigma standard uncertainty of ``weight_kg`` in kg (None when unweighable or unknown).
    status : str
        One of ``"ok"``, ``"low_confidence"``, ``"out_of_training_range"``, ``"unweighable"``.
    method : str
        Name of the estimator (a key of ``ESTIMATORS``).
    reason : str
        Short human-readable explanation when status is not ``"ok"`` (empty otherwise).

    """

    weight_kg: float | None
    uncertainty_kg: float | None
    status: str
    method: str
    reason: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")
        if self.status == STATUS_UNWEIGHABLE:
            if self.weight_kg is not None:
                raise ValueError("an unweighable estimate must have weight_kg=None")
        elif self.weight_kg is None or not np.isfinite(self.weight_kg):
            raise ValueError(
                f"status {self.status!r} needs a finite weight_kg, got {self.weight_kg}"
            )


def unweighable(method: str, reason: str) -> WeightEstimate:
    """Return the estimate for an interval that cannot be weighed.

    Parameters
    ----------
    method : str
        Estimator name.
    reason : str
        Why the interval cannot be weighed.

    Returns
    -------
    WeightEstimate
        With ``weight_kg=None`` and status ``"unweighable"``.

    """
    return WeightEstimate(None, None, STATUS_UNWEIGHABLE, method, reason)


@dataclass(frozen=True)
class Prepared:
    """Finite samples of an interval with their times.

    Attributes
    ----------
    t_s : numpy.ndarray, shape (n,)
        Time of each kept sample in s from the interval start.
    force_kg : numpy.ndarray, shape (n,)
        Kept force samples in kg.
    rate_hz : float
        Sample rate in Hz.
    duration_s : float
        Crossing time ``Tc = n_total / rate_hz`` in s (NaN samples included).
    n_dropped : int
        Number of non-finite samples ignored.

    """

    t_s: np.ndarray
    force_kg: np.ndarray
    rate_hz: float
    duration_s: float
    n_dropped: int


def prepare(samples_kg: object, rate_hz: float, method: str) -> Prepared | WeightEstimate:
    """Validate an interval and drop its few non-finite samples.

    Never raises: anything unusable comes back as an ``"unweighable"`` estimate.

    Parameters
    ----------
    samples_kg : array_like, shape (n,)
        Raw force of the interval in kg.
    rate_hz : float
        Sample rate in Hz, > 0.
    method : str
        Estimator name used in a returned unweighable estimate.

    Returns
    -------
    Prepared or WeightEstimate
        The cleaned interval, or an unweighable estimate saying why.

    """
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        return unweighable(method, f"rate_hz is not a number: {rate_hz!r}")
    if not np.isfinite(rate) or rate <= 0.0:
        return unweighable(method, f"rate_hz must be finite and > 0, got {rate_hz!r}")
    try:
        x = np.asarray(samples_kg, dtype=float)
    except (TypeError, ValueError):
        return unweighable(method, "samples_kg is not numeric")
    if x.ndim != 1:
        x = x.reshape(-1) if x.size else x.reshape(0)
    n_total = x.size
    if n_total == 0:
        return unweighable(method, "empty interval")
    good = np.isfinite(x)
    n_bad = int(n_total - good.sum())
    if n_bad > MAX_BAD_FRACTION * n_total:
        return unweighable(method, f"{n_bad} of {n_total} samples are NaN/inf")
    if good.sum() < MIN_SAMPLES:
        return unweighable(method, f"only {int(good.sum())} finite samples (< {MIN_SAMPLES})")
    t = np.arange(n_total, dtype=float)[good] / rate
    f = x[good]
    if np.mean(f) <= 0.0:
        return unweighable(method, "no load on the platform (mean force <= 0 kg)")
    return Prepared(t, f, rate, n_total / rate, n_bad)


def effective_sample_count(x: np.ndarray) -> float:
    """Estimate the number of independent samples in a correlated series.

    Uses Geyer's initial positive sequence on the sample autocorrelation,
    ``n_eff = n / (1 + 2 * sum(rho_k))``, so the standard error of a mean over a slowly oscillating
    gait signal is not understated by the raw sample count.

    Parameters
    ----------
    x : numpy.ndarray, shape (n,)
        Series (any unit).

    Returns
    -------
    float
        Effective sample count in ``[1, n]``.

    """
    n = x.size
    if n < 3:
        return float(max(n, 1))
    d = x - x.mean()
    var = float(d @ d)
    if var <= 0.0:
        return float(n)
    spec = np.fft.rfft(d, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[:n] / var
    tau = 1.0
    # Sum adjacent pairs while their sum stays positive (Geyer 1992): truncates the noisy tail.
    for k in range(1, n - 1, 2):
        pair = acf[k] + acf[k + 1]
        if pair <= 0.0:
            break
        tau += 2.0 * pair
    return float(np.clip(n / tau, 1.0, n))
