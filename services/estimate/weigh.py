"""Weigh one crossing: the bridge from a segmented crossing to a weight estimate.

Shared by the live estimate service and the offline ``walkweigh process``, so both give the
same weight for the same crossing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.estimate import fuzzy, mlp
from services.estimate.core import DEFAULT_METHOD, ESTIMATORS, WeightEstimate, estimate

_SHIPPED_MLP = mlp.DEFAULT_MODEL_PATH
_SHIPPED_FUZZY = fuzzy.TRAINED_DATABASE_PATH


def use_models(models_dir: str) -> None:
    """Weigh with the model files of a folder (``walkweigh train --out``); ``""``: the shipped ones.

    Called once at start-up from the settings (``estimate.models_dir``), by the service and by
    ``process`` alike.

    Raises
    ------
    ValueError
        The folder has neither ``mlp_default.json`` nor ``fuzzy_trained.json``.
    """
    mlp_file, fuzzy_file = _SHIPPED_MLP, _SHIPPED_FUZZY
    if models_dir:
        folder = Path(models_dir)
        mlp_file, fuzzy_file = folder / "mlp_default.json", folder / "fuzzy_trained.json"
        if not mlp_file.is_file() and not fuzzy_file.is_file():
            raise ValueError(f"{folder} holds no trained model (mlp_default.json, fuzzy_trained.json)")
        mlp_file = mlp_file if mlp_file.is_file() else _SHIPPED_MLP
        fuzzy_file = fuzzy_file if fuzzy_file.is_file() else _SHIPPED_FUZZY
    if mlp.DEFAULT_MODEL_PATH != mlp_file:
        mlp.DEFAULT_MODEL_PATH = mlp_file
        mlp._default_model.cache_clear()
    if fuzzy.TRAINED_DATABASE_PATH != fuzzy_file:
        fuzzy.TRAINED_DATABASE_PATH = fuzzy_file
        fuzzy._trained_db.cache_clear()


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
