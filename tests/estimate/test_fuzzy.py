import json

import numpy as np
import pytest

from services.estimate.core import estimate
from services.estimate.fuzzy import (
    DEFAULT_DATABASE_PATH,
    FuzzyDatabase,
    FuzzyModel,
    build_fuzzy_database,
    estimate_fuzzy,
    evaluate,
    fit_rls,
    load_fuzzy_database,
    regressors,
    surface_match,
)

DB = load_fuzzy_database()


def _model(tc):
    return next(m for m in DB.models if m.crossing_time_s == tc)


def test_table61_shipped_with_nine_models():
    assert len(DB.models) == 9
    assert DB.time_range_s == (1.09, 2.10)
    assert json.loads(DEFAULT_DATABASE_PATH.read_text())["version"] == 1


def test_table61_1p81s_curve_mean_is_554kg():
    # Thesis check: the 1.81 s / 558 kg model averages 554 +- 2 kg over x in [0, 181] samples.
    y = evaluate(_model(1.81), np.arange(0, 182, dtype=float))
    assert np.mean(y) == pytest.approx(554.0, abs=2.0)


def test_rls_equals_ridge_regression_oracle():
    # RLS (65)-(67) started from P = 0, S = 10 I is exactly ridge regression with penalty 1/10.
    rng = np.random.default_rng(0)
    x = np.arange(150, dtype=float)
    y = 600 + 25 * np.sin(2 * np.pi * x / 60) + rng.normal(0, 3, x.size)
    p = fit_rls(x, y, 150.0)
    xs = regressors(x, 150.0)
    p_ridge = np.linalg.solve(xs.T @ xs + np.eye(4) / 10.0, xs.T @ y)
    assert p == pytest.approx(p_ridge, rel=1e-6, abs=1e-6)


def test_rls_curve_follows_the_force_on_average():
    # The S = 10 I prior shrinks r towards 0 (hence Table 6.1's small r2 with a large p2 x), but
    # the curve, which is what the method compares, still averages the force.
    rng = np.random.default_rng(5)
    x = np.arange(181, dtype=float)
    y = 620 + 30 * np.sin(2 * np.pi * x / 55) + rng.normal(0, 3, x.size)
    curve = regressors(x, 181.0) @ fit_rls(x, y, 181.0)
    assert np.mean(curve) == pytest.approx(np.mean(y), abs=3.0)


def test_thesis_1p85s_example_adds_143kg_to_the_558kg_model():
    # Build a 1.85 s crossing whose smooth part is the 1.81 s database curve raised by 143 kg
    # (the thesis's 700 kg cow), plus a zero-mean gait ripple and noise.
    rng = np.random.default_rng(1)
    n = 185
    u = np.arange(n) / n
    base = evaluate(_model(1.81), u * 181.0)
    x = base + 143.0 + 20 * np.sin(2 * np.pi * 3 * u) + rng.normal(0, 2, n)
    est = estimate_fuzzy(x, 100.0)
    params = fit_rls(np.arange(n, dtype=float), x, 185.0)
    match = surface_match(params, 1.85, DB)
    assert match.model.crossing_time_s == 1.81
    assert match.model.weight_kg == 558.0
    assert match.offset_kg == pytest.approx(143.0, abs=3.0)
    assert est.weight_kg == pytest.approx(701.0, abs=3.0)
    assert est.status == "ok"


def test_rate_independent_x_unit():
    rng = np.random.default_rng(2)
    t100 = np.arange(170) / 100.0
    t200 = np.arange(340) / 200.0

    def sig(t):
        return 640 + 30 * np.sin(2 * np.pi * 1.7 * t)

    a = estimate_fuzzy(sig(t100) + rng.normal(0, 1, t100.size), 100.0)
    b = estimate_fuzzy(sig(t200) + rng.normal(0, 1, t200.size), 200.0)
    assert a.weight_kg == pytest.approx(b.weight_kg, abs=2.0)


def test_long_crossing_is_plain_average():
    rng = np.random.default_rng(3)
    x = 650 + rng.normal(0, 3, 600)
    est = estimate(x, 100.0, "fuzzy")
    assert est.weight_kg == pytest.approx(np.mean(x))
    assert est.status == "ok"


def test_out_of_range_crossing_time_is_flagged():
    x = np.full(300, 600.0)  # 3 s: nearest model 2.10 s
    assert estimate(x, 100.0, "fuzzy").status == "out_of_training_range"


def test_build_database_and_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    crossings, weights = [], []
    for tc in (1.2, 1.5, 1.8):
        n = int(tc * 100)
        t = np.arange(n) / 100
        w = rng.uniform(550, 700)
        crossings.append((w + 30 * np.sin(2 * np.pi * 1.8 * t) + rng.normal(0, 2, n), 100.0))
        weights.append(w)
    db = build_fuzzy_database(crossings, weights)
    assert [m.crossing_time_s for m in db.models] == pytest.approx([1.2, 1.5, 1.8])
    path = tmp_path / "db.json"
    path.write_text(db.to_json())
    assert load_fuzzy_database(path) == db
    # a crossing of the training set is weighed back to its own weight exactly (zero offset)
    est = estimate_fuzzy(*crossings[1], db=db)
    assert est.weight_kg == pytest.approx(weights[1], abs=1e-6)


def test_database_validation():
    with pytest.raises(ValueError, match="at least one model"):
        FuzzyDatabase(())
    with pytest.raises(ValueError, match="crossing_time_s"):
        FuzzyModel(0.0, 600, 1, 1, 1, 1)
    with pytest.raises(ValueError, match="schema"):
        FuzzyDatabase.from_json('{"schema": "x", "version": 1, "models": []}')
    with pytest.raises(ValueError, match="2 crossings but 1 weights"):
        build_fuzzy_database([(np.ones(100), 100.0)] * 2, [600.0])
