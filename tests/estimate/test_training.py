import numpy as np
import pytest

from services.estimate.core import ESTIMATORS
from services.estimate.fuzzy import load_fuzzy_database
from services.estimate.mlp import load_mlp
from services.estimate.training import evaluate_methods, train_models


def _crossings(n, seed):
    rng = np.random.default_rng(seed)
    xs, ws = [], []
    for _ in range(n):
        tc = rng.uniform(0.8, 2.0)
        t = np.arange(int(tc * 100)) / 100
        w = rng.uniform(500, 750)
        amp = rng.uniform(10, 40)
        xs.append((w + amp * np.sin(2 * np.pi * 1.7 * t + rng.uniform(0, 6)), 100.0))
        ws.append(w)
    return xs, ws


def test_train_models_writes_loadable_files(tmp_path):
    xs, ws = _crossings(20, 0)
    files = train_models(xs, ws, tmp_path)
    assert len(load_fuzzy_database(files["fuzzy"]).models) == 20
    assert load_mlp(files["mlp"]).features == ("mean_max_kg", "mean_min_kg")


def test_evaluate_methods_scores_and_groups():
    xs, ws = _crossings(30, 1)
    fast = np.arange(30) < 10
    table = evaluate_methods(
        xs, ws, {"mean": ESTIMATORS["mean"], "harmonic": ESTIMATORS["harmonic"]}, {"fast": fast}
    )
    s = table.get("mean")
    errs = [abs(np.mean(x) - w) / w * 100 for (x, _), w in zip(xs, ws, strict=True)]
    assert s.n == 30 and s.n_weighed == 30
    assert s.ape_pct == pytest.approx(np.mean(errs))
    assert s.mpe_pct == pytest.approx(np.max(errs))
    assert table.get("harmonic", "fast").n == 10
    assert "harmonic" in table.format()
    with pytest.raises(ValueError, match="group"):
        evaluate_methods(xs, ws, {"mean": ESTIMATORS["mean"]}, {"bad": [True]})
