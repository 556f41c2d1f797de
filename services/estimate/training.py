"""Train the model-based estimators and score every estimator on crossings of known weight.

Thin helpers for ``walkweigh train`` and ``walkweigh evaluate``: the data come in as plain arrays
(each crossing the alone-full force samples and their rate, with the cow's static weight), so
this module depends on no other service; the caller gets them from recordings or the simulator.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.estimate._base import STATUS_OK, STATUS_UNWEIGHABLE, WeightEstimate, prepare
from services.estimate.fuzzy import build_fuzzy_database
from services.estimate.mlp import FEATURES_2, features_of, train_mlp

MODELS_DIR = Path(__file__).with_name("models")
Crossing = tuple[np.ndarray, float]


def train_models(
    crossings: Sequence[Crossing],
    static_weights: Sequence[float],
    out_dir: str | Path = MODELS_DIR,
    mlp_algorithm: str = "lm-br",
    mlp_features: tuple[str, ...] = FEATURES_2,
    seed: int = 0,
    source: str = "",
) -> dict[str, Path]:
    """Fit the fuzzy database and the MLP from crossings with known static weights.

    Parameters
    ----------
    crossings : sequence of (numpy.ndarray, float)
        Alone-full force samples (kg, shape (n,)) and sample rate (Hz) of each crossing.
    static_weights : sequence of float
        Static weight of each crossing's cow, kg.
    out_dir : str or pathlib.Path, optional
        Where to write ``fuzzy_trained.json`` and ``mlp_default.json``.
    mlp_algorithm : {"lm-br", "scg"}, optional
        MLP training algorithm.
    mlp_features : tuple of str, optional
        MLP inputs (default: mean maxima and mean minima, the thesis's choice).
    seed : int, optional
        Seed of the MLP initialisation.
    source : str, optional
        Provenance text stored in the fuzzy database.

    Returns
    -------
    dict of str to pathlib.Path
        ``{"fuzzy": path, "mlp": path}`` of the files written.

    Raises
    ------
    ValueError
        If the lengths differ or fewer than 3 crossings are usable.

    """
    if len(crossings) != len(static_weights):
        raise ValueError(f"{len(crossings)} crossings but {len(static_weights)} weights")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    db = build_fuzzy_database(crossings, static_weights, source=source or "train_models")
    fuzzy_path = out / "fuzzy_trained.json"
    fuzzy_path.write_text(db.to_json(), encoding="utf-8")
    feats, ys = [], []
    for (samples, rate), w in zip(crossings, static_weights, strict=True):
        p = prepare(samples, rate, "mlp")
        if isinstance(p, WeightEstimate):
            continue
        feats.append(features_of(p.force_kg, p.rate_hz, mlp_features))
        ys.append(float(w))
    if len(ys) < 3:
        raise ValueError(f"only {len(ys)} usable crossings for the MLP (need 3)")
    model = train_mlp(
        np.array(feats), np.array(ys), mlp_algorithm, seed=seed, features=mlp_features
    )
    mlp_path = out / "mlp_default.json"
    model.save(mlp_path)
    return {"fuzzy": fuzzy_path, "mlp": mlp_path}


@dataclass(frozen=True)
class MethodScore:
    """Scores of one method on one group of crossings.

    Attributes
    ----------
    method, group : str
        Method name and group label (``"all"``, ``"fast"``, ...).
    n : int
        Crossings in the group.
    n_weighed : int
        Crossings that got a weight (status not unweighable).
    n_ok : int
        Crossings with status ``"ok"``.
    ape_pct : float
        Mean absolute percentage error over the weighed crossings (NaN if none).
    mpe_pct : float
        Maximum absolute percentage error over the weighed crossings (NaN if none).
    ape_ok_pct, mpe_ok_pct : float
        The same over the ``"ok"`` crossings only.

    """

    method: str
    group: str
    n: int
    n_weighed: int
    n_ok: int
    ape_pct: float
    mpe_pct: float
    ape_ok_pct: float
    mpe_ok_pct: float


@dataclass(frozen=True)
class EvaluationTable:
    """Scores of every method on every group."""

    scores: tuple[MethodScore, ...]

    def get(self, method: str, group: str = "all") -> MethodScore:
        """Return the score of ``method`` on ``group``; KeyError if absent."""
        for s in self.scores:
            if s.method == method and s.group == group:
                return s
        raise KeyError((method, group))

    def format(self) -> str:
        """Render a fixed-width text table (APE/MPE in %, all weighed and status-ok only)."""
        head = (
            f"{'method':<18}{'group':<8}{'n':>6}{'weighed':>8}{'ok':>6}"
            f"{'APE%':>8}{'MPE%':>8}{'APEok%':>8}{'MPEok%':>8}"
        )
        lines = [head, "-" * len(head)]
        for s in self.scores:
            lines.append(
                f"{s.method:<18}{s.group:<8}{s.n:>6}{s.n_weighed:>8}{s.n_ok:>6}"
                f"{s.ape_pct:>8.3f}{s.mpe_pct:>8.3f}{s.ape_ok_pct:>8.3f}{s.mpe_ok_pct:>8.3f}"
            )
        return "\n".join(lines)


def _score(method: str, group: str, est: list[WeightEstimate], w: np.ndarray) -> MethodScore:
    weighed = np.array([e.status != STATUS_UNWEIGHABLE for e in est], dtype=bool)
    ok = np.array([e.status == STATUS_OK for e in est], dtype=bool)
    val = np.array([np.nan if e.weight_kg is None else e.weight_kg for e in est])
    err = np.abs(val - w) / w * 100.0

    def stats(mask: np.ndarray) -> tuple[float, float]:
        if not mask.any():
            return float("nan"), float("nan")
        return float(np.mean(err[mask])), float(np.max(err[mask]))

    ape, mpe = stats(weighed)
    ape_ok, mpe_ok = stats(ok)
    return MethodScore(
        method, group, len(est), int(weighed.sum()), int(ok.sum()), ape, mpe, ape_ok, mpe_ok
    )


def evaluate_methods(
    crossings: Sequence[Crossing],
    static_weights: Sequence[float],
    estimators: Mapping[str, Callable[[np.ndarray, float], WeightEstimate]],
    groups: Mapping[str, Sequence[bool]] | None = None,
) -> EvaluationTable:
    """Score estimators by MPE (max |error| %) and APE (mean |error| %), overall and per group.

    Parameters
    ----------
    crossings : sequence of (numpy.ndarray, float)
        Alone-full force samples (kg) and sample rate (Hz) of each crossing.
    static_weights : sequence of float
        True weight of each crossing's cow, kg.
    estimators : mapping of str to callable
        Methods to score, e.g. ``services.estimate.core.ESTIMATORS``.
    groups : mapping of str to sequence of bool, optional
        Extra groups (e.g. ``{"fast": [...], "slow": [...]}``), each a mask over the crossings.

    Returns
    -------
    EvaluationTable
        One score per method for ``"all"`` and for each extra group.

    Raises
    ------
    ValueError
        If the lengths of crossings, weights and group masks differ.

    """
    w = np.asarray(static_weights, dtype=float)
    if len(crossings) != w.size:
        raise ValueError(f"{len(crossings)} crossings but {w.size} weights")
    masks = {"all": np.ones(w.size, dtype=bool)}
    for name, m in (groups or {}).items():
        m = np.asarray(m, dtype=bool)
        if m.size != w.size:
            raise ValueError(f"group {name!r} has {m.size} entries, expected {w.size}")
        masks[name] = m
    scores = []
    for method, fn in estimators.items():
        est = [fn(x, r) for x, r in crossings]
        for g, m in masks.items():
            idx = np.flatnonzero(m)
            scores.append(_score(method, g, [est[i] for i in idx], w[idx]))
    return EvaluationTable(tuple(scores))
