"""Weigh one crossing: the bridge from a segmented crossing to a weight estimate.

Shared by the live estimate service and the offline ``walkweigh process``, so both give the
same weight for the same crossing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.estimate import fuzzy, mlp
from services.estimate._base import unweighable
from services.estimate.core import DEFAULT_METHOD, ESTIMATORS, WeightEstimate, estimate

#: In a crowd, a stretch whose ``cycles`` estimate has a 1-sigma uncertainty above this share
#: of the weight is not weighed (see :func:`weigh`).
CROWD_MAX_UNCERTAINTY_REL = 0.02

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


def weigh(samples_kg: np.ndarray, rate_hz: float, crossing_status: str, method: str,
          crowded: bool = False) -> WeightEstimate:
    """Weight of one crossing; an unweighable crossing gets no weight, never an invented one.

    In a crowd (``crowded``: another cow shared the platform during the crossing) a stretch
    whose ``cycles`` estimate is uncertain by more than ``CROWD_MAX_UNCERTAINTY_REL`` (2 %) of
    the weight is ``unweighable`` for every method, the figures kept in the reason. One cow
    alone on four legs loads the platform with a force that repeats with her gait, so
    whole-cycle means agree (``cycles``'s uncertainty is their spread and the residue that
    does not repeat); a stretch that also holds a neighbour's legs sums two gaits of different
    strides and does not repeat. On the development seeds the crowded weights within 1 % had
    uncertainties under 0.8 % (p90), most of those more than 2 % off were above 2 %. A lone
    pass keeps its weight (an uncertain one is ``low_confidence``): no other cow can be in it.
    The rule sits here, in the core, so the live service and ``walkweigh process`` agree.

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
    crowded : bool
        The segmenter's ``crowded`` flag of the crossing.

    """
    if crossing_status == "unweighable" or len(samples_kg) == 0:
        return WeightEstimate(weight_kg=None, uncertainty_kg=None, status="unweighable", method=method)
    x = np.asarray(samples_kg, dtype=np.float64)
    # A cow standing still: plain averaging is the right estimate (thesis §7.3, > 5 s).
    est = estimate(x, rate_hz, "mean" if crossing_status == "long" else method)
    if crowded and est.weight_kg is not None:
        # the stretch is judged by the whole-cycle test, whatever method weighs it: every
        # method weighs the same crossings (the baselines' own uncertainties measure other things)
        cyc = est if est.method == "cycles" else estimate(x, rate_hz, "cycles")
        if (cyc.weight_kg is not None and cyc.uncertainty_kg is not None
                and cyc.uncertainty_kg > CROWD_MAX_UNCERTAINTY_REL * abs(cyc.weight_kg)):
            return unweighable(est.method, (
                f"in a crowd, whole gait cycles give {cyc.weight_kg:.1f} +- "
                f"{cyc.uncertainty_kg:.1f} kg: uncertainty over {CROWD_MAX_UNCERTAINTY_REL:.0%} "
                "of the weight, the load does not repeat with one gait (another cow's legs in "
                "the stretch?)" + (f"; {cyc.reason}" if cyc.reason else "")))
    return est
