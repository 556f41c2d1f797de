"""Public surface of the weight-estimation cores (thesis chapter 6 and beyond).

``estimate(samples_kg, rate_hz, method)`` turns the raw force of one chosen interval (one cow alone
on the platform with all four legs; crossing time ``Tc = len(samples_kg) / rate_hz``) into a
``WeightEstimate``. It never raises on bad input: empty, too short or mostly-NaN intervals come back
with status ``"unweighable"``; a few NaNs are ignored.

``ESTIMATORS`` maps each method name to a function ``(samples_kg, rate_hz) -> WeightEstimate``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from services.estimate._base import (
    STATUS_LOW_CONFIDENCE,
    STATUS_OK,
    STATUS_OUT_OF_RANGE,
    STATUS_UNWEIGHABLE,
    STATUSES,
    WeightEstimate,
    unweighable,
)
from services.estimate.baselines import (
    estimate_filby,
    estimate_mean,
    estimate_median,
    estimate_peiper,
    estimate_ren,
)
from services.estimate.fuzzy import estimate_fuzzy, estimate_fuzzy_trained
from services.estimate.harmonic import estimate_harmonic
from services.estimate.mlp import estimate_mlp_default
from services.estimate.pendulum import estimate_pendulum
from services.estimate.periodic import estimate_cycles

__all__ = [
    "DEFAULT_METHOD",
    "ESTIMATORS",
    "STATUSES",
    "STATUS_LOW_CONFIDENCE",
    "STATUS_OK",
    "STATUS_OUT_OF_RANGE",
    "STATUS_UNWEIGHABLE",
    "WeightEstimate",
    "estimate",
]

Estimator = Callable[[np.ndarray, float], WeightEstimate]

ESTIMATORS: dict[str, Estimator] = {
    "mean": estimate_mean,
    "median": estimate_median,
    "filby": estimate_filby,
    "ren": estimate_ren,
    "peiper": estimate_peiper,
    "fuzzy": estimate_fuzzy,
    "fuzzy_trained": estimate_fuzzy_trained,
    "pendulum": estimate_pendulum,
    "mlp": estimate_mlp_default,
    "harmonic": estimate_harmonic,
    "cycles": estimate_cycles,
}

#: Method used when none is asked for: "cycles" (mean over whole gait periods), chosen by
#: measurement. On the true alone-full intervals of 1181 crossings of held-out simulator seeds
#: 1000-1099 at 100 Hz (trained models fitted on seeds 0-99;
#: ``python benchmarks/estimators.py --test-seeds 1000:1100``), APE / MPE in %:
#:
#: ==============  ============  ============  ==================
#: method          all           fast cows     status "ok" only
#: ==============  ============  ============  ==================
#: cycles          0.035 / 1.89  0.069 / 0.76  0.008 / 0.56
#: harmonic        0.108 / 1.89  0.239 / 1.34  0.092 / 1.88
#: fuzzy_trained   0.175 / 2.22  0.311 / 1.76  0.168 / 1.95
#: mean            0.256 / 2.33  0.316 / 1.73  0.249 / 1.73
#: mlp             0.336 / 4.16  0.432 / 3.24  0.336 / 4.16
#: pendulum        1.225 / 4.42  2.352 / 4.42  1.220 / 4.42
#: fuzzy (T. 6.1)  1.432 / 10.5  1.089 / 10.4  2.125 / 10.5
#: ==============  ============  ============  ==================
#:
#: Its largest errors are intervals shorter than one step (0.3 s crowded windows), which it marks
#: ``"low_confidence"``. It needs no training and works at 50-200 Hz.
DEFAULT_METHOD: str = "cycles"


def estimate(
    samples_kg: np.ndarray, rate_hz: float, method: str = DEFAULT_METHOD
) -> WeightEstimate:
    """Estimate a cow's body weight from the force of one alone-full interval.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force in kg of the chosen interval, uniformly sampled.
    rate_hz : float
        Sample rate in Hz (> 0).
    method : str, optional
        A key of ``ESTIMATORS``; defaults to ``DEFAULT_METHOD``.

    Returns
    -------
    WeightEstimate
        Never raises for bad data; an unknown ``method`` also returns an unweighable estimate whose
        ``reason`` lists the known methods.

    """
    fn = ESTIMATORS.get(method)
    if fn is None:
        return unweighable(str(method), f"unknown method; known: {sorted(ESTIMATORS)}")
    return fn(samples_kg, rate_hz)
