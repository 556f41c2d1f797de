"""Weigh one crossing: the bridge from a segmented crossing to a weight estimate.

Shared by the live estimate service and the offline ``walkweigh process``, so both give the
same weight for the same crossing.
"""

from __future__ import annotations

import numpy as np

from services.estimate.core import DEFAULT_METHOD, ESTIMATORS, WeightEstimate, estimate


def resolve_method(name: str) -> str:
    """The estimator a setting names (``default``: the one chosen by measurement).

    Raises
    ------
    ValueError
        The name is not a known estimator.

    """
    method = DEFAULT_METHOD if name == "default" else name
    if method not in ESTIMATORS:
        raise ValueError(f"unknown estimator {name!r}; known: default, {', '.join(sorted(ESTIMATORS))}")
    return method


def weigh(samples_kg: np.ndarray, rate_hz: float, crossing_status: str, method: str) -> WeightEstimate:
    """Weight of one crossing; an unweighable crossing gets no weight, never an invented one.

    Parameters
    ----------
    samples_kg : numpy.ndarray, shape (n,)
        Raw force of the chosen interval, kg.
    rate_hz : float
        Sample rate, Hz.
    crossing_status : str
        The segmenter's status (``ok``, ``long``, ``unweighable``).
    method : str
        A resolved estimator name (see :func:`resolve_method`).

    """
    if crossing_status == "unweighable" or len(samples_kg) == 0:
        return WeightEstimate(weight_kg=None, uncertainty_kg=None, status="unweighable", method=method)
    if crossing_status == "long":
        # A cow standing still: plain averaging is the right estimate (thesis §7.3, > 5 s).
        return estimate(np.asarray(samples_kg, dtype=np.float64), rate_hz, "mean")
    return estimate(np.asarray(samples_kg, dtype=np.float64), rate_hz, method)
