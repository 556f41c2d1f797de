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

#: Method used when none is asked for: "harmonic", chosen by measurement. On the true alone-full
#: intervals of 1181 crossings of held-out simulator seeds 1000-1099 at 100 Hz (models trained on
#: seeds 0-99; ``python benchmarks/estimators.py --test-seeds 1000:1100``) it scored, on walking
#: cows, APE 0.106 % / MPE 1.89 % (fast cows 0.24 % / 1.34 %), against 0.26 % / 2.33 % for the
#: plain mean, 0.18 % / 2.2 % for the best fuzzy database (trained, 5 nearest models),
#: 0.34 % / 4.3 % for the MLP and 1.25 % / 4.4 % for the pendulum model. It needs no training.
DEFAULT_METHOD: str = "harmonic"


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
