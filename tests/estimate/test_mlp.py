import numpy as np
import pytest

from services.estimate.mlp import (
    FEATURES_2,
    MLPModel,
    estimate_mlp,
    load_mlp,
    peak_features,
    train_mlp,
)


def _smooth(n, seed, noise=0.0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, (n, 2))
    y = np.sin(x[:, 0]) + 0.5 * x[:, 1] ** 2 + rng.normal(0, noise, n)
    return x, y


@pytest.mark.parametrize("algorithm", ["lm-br", "scg"])
def test_fits_a_known_smooth_function(algorithm):
    x, y = _smooth(60, 0)
    xt, yt = _smooth(200, 1)
    m = train_mlp(x, y, algorithm)
    rmse = np.sqrt(np.mean((m.predict(xt) - yt) ** 2))
    assert rmse < 0.05 * np.std(yt)


def test_lm_br_effective_parameters_between_zero_and_n():
    x, y = _smooth(40, 2, noise=0.1)
    m = train_mlp(x, y, "lm-br")
    n_par = m.w1.size + m.b1.size + m.w2.size + 1
    assert 0.0 < m.gamma < n_par
    # with noisy data regularisation switches some parameters off
    assert m.gamma < n_par - 0.5


def test_lm_br_on_fewer_crossings_than_weights_does_not_collapse_to_a_constant():
    # 18 crossings, 21 weights (1-5-1 on two inputs): gamma starts at 21 > 18, and beta = (n -
    # gamma) / 2 E_D went to ~0, so alpha shrank every start but a few to the constant network
    # (gamma 0, predicting the mean weight) -- as `walkweigh train` did on 2 groups of 12 cows
    rng = np.random.default_rng(4)
    w = rng.uniform(520, 760, 18)
    x = np.c_[w * 1.04 + rng.normal(0, 3, 18), w * 0.95 + rng.normal(0, 3, 18)]
    for seed in range(10):
        m = train_mlp(x, w, "lm-br", seed=seed, restarts=1)
        assert m.gamma > 1.0, seed
        assert m.residual_sd < 0.2 * w.std(), seed


def test_save_load_round_trips_exactly(tmp_path):
    x, y = _smooth(30, 3)
    m = train_mlp(x, y, "lm-br", features=("a", "b"))
    path = tmp_path / "mlp.json"
    m.save(path)
    m2 = load_mlp(path)
    xt, _ = _smooth(50, 4)
    assert np.array_equal(m.predict(xt), m2.predict(xt))
    assert m2.features == ("a", "b")
    assert m2.gamma == m.gamma
    with pytest.raises(ValueError, match="schema"):
        MLPModel.from_json('{"schema": "nope"}')


def test_train_validates_input():
    with pytest.raises(ValueError, match="algorithm"):
        train_mlp(np.ones((5, 2)), np.ones(5), "adam")
    with pytest.raises(ValueError, match="shape"):
        train_mlp(np.ones((5, 2)), np.ones(4))
    with pytest.raises(ValueError, match="NaN"):
        train_mlp(np.full((5, 2), np.nan), np.ones(5))


def test_peak_features_of_a_sinusoid():
    t = np.arange(300) / 100.0
    x = 600 + 30 * np.sin(2 * np.pi * 1.5 * t)
    mx, mn = peak_features(x, 100.0)
    # the 1/8 s smoothing attenuates a 1.5 Hz ripple by sinc(1.5/8) ~ 0.94
    assert mx == pytest.approx(628.0, abs=2.5)
    assert mn == pytest.approx(572.0, abs=2.5)


def test_estimate_mlp_on_walking_signals_and_range_flag():
    rng = np.random.default_rng(5)

    def walk(w, amp):
        t = np.arange(160) / 100.0
        return w + amp * np.sin(2 * np.pi * 1.8 * t + rng.uniform(0, 6)) + rng.normal(0, 1, t.size)

    weights = rng.uniform(500, 750, 40)
    amps = rng.uniform(10, 50, 40)
    feats = np.array([peak_features(walk(w, a), 100.0) for w, a in zip(weights, amps, strict=True)])
    m = train_mlp(feats, weights, "lm-br", features=FEATURES_2)
    est = estimate_mlp(walk(620.0, 30.0), 100.0, m)
    assert est.status == "ok"
    assert est.weight_kg == pytest.approx(620.0, rel=0.01)
    assert estimate_mlp(walk(1100.0, 30.0), 100.0, m).status == "out_of_training_range"


def test_crossing_time_as_optional_third_input():
    from services.estimate.mlp import FEATURES_3, features_of

    rng = np.random.default_rng(6)
    feats, ws = [], []
    for _ in range(40):
        tc = rng.uniform(0.8, 2.0)
        w = rng.uniform(500, 750)
        t = np.arange(int(tc * 100)) / 100.0
        x = w + (60 / tc) * np.sin(2 * np.pi * 1.8 * t + rng.uniform(0, 6))
        feats.append(features_of(x, 100.0, FEATURES_3))
        ws.append(w)
    feats = np.array(feats)
    assert feats.shape == (40, 3)
    assert feats[:, 2] == pytest.approx(np.round(feats[:, 2] * 100) / 100)
    m = train_mlp(feats, np.array(ws), "scg", features=FEATURES_3)
    assert m.features == FEATURES_3
    assert np.mean(np.abs(m.predict(feats) - ws)) < 0.01 * np.mean(ws)
