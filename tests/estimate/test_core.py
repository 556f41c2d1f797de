import numpy as np
import pytest

from services.estimate.core import DEFAULT_METHOD, ESTIMATORS, WeightEstimate, estimate

RATE = 100.0


def _gait(weight=600.0, n=200, rate=RATE, amp=30.0, f=1.7, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    return weight + amp * np.sin(2 * np.pi * f * t) + rng.normal(0, 3, n)


def test_default_method_is_registered():
    assert DEFAULT_METHOD in ESTIMATORS


@pytest.mark.parametrize("method", sorted(ESTIMATORS))
@pytest.mark.parametrize(
    "samples",
    [np.array([]), np.full(300, np.nan), np.array([600.0, 601.0]), np.zeros(300)],
    ids=["empty", "all-nan", "too-short", "no-load"],
)
def test_bad_input_is_unweighable_not_raised(method, samples):
    est = estimate(samples, RATE, method)
    assert est.status == "unweighable"
    assert est.weight_kg is None
    assert est.method == method
    assert est.reason


@pytest.mark.parametrize("method", sorted(ESTIMATORS))
@pytest.mark.parametrize("rate", [0.0, -5.0, float("nan")])
def test_bad_rate_is_unweighable(method, rate):
    assert estimate(_gait(), rate, method).status == "unweighable"


@pytest.mark.parametrize("method", sorted(ESTIMATORS))
def test_few_nans_are_ignored(method):
    x = _gait()
    x[[3, 50, 120]] = np.nan
    est = estimate(x, RATE, method)
    assert est.status != "unweighable"
    assert np.isfinite(est.weight_kg)


@pytest.mark.parametrize("method", sorted(ESTIMATORS))
def test_many_nans_are_unweighable(method):
    x = _gait()
    x[::5] = np.nan
    assert estimate(x, RATE, method).status == "unweighable"


def test_unknown_method_is_unweighable_and_lists_methods():
    est = estimate(_gait(), RATE, "no-such")
    assert est.status == "unweighable"
    assert "mean" in est.reason


def test_mean_and_median_of_constant_load():
    x = np.full(150, 612.5)
    for m in ("mean", "median"):
        est = estimate(x, RATE, m)
        assert est.weight_kg == pytest.approx(612.5)
        assert est.status == "ok"


def test_weight_estimate_validates_status():
    with pytest.raises(ValueError, match="status must be one of"):
        WeightEstimate(600.0, 1.0, "fine", "mean")
    with pytest.raises(ValueError, match="weight_kg=None"):
        WeightEstimate(600.0, 1.0, "unweighable", "mean")
    with pytest.raises(ValueError, match="finite weight_kg"):
        WeightEstimate(None, 1.0, "ok", "mean")


def test_mean_uncertainty_accounts_for_autocorrelation():
    # A slow oscillation over 2 s: the naive std/sqrt(n) is far smaller than the real spread.
    x = _gait(amp=40.0, f=1.0, n=200)
    est = estimate(x, RATE, "mean")
    naive = np.std(x, ddof=1) / np.sqrt(x.size)
    assert est.uncertainty_kg > 2 * naive
