import numpy as np
import pytest

from services.estimate.baselines import estimate_filby, estimate_peiper, estimate_ren

RATE = 100.0


def _walk(weight=600.0, n=250, amp=30.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    return weight + amp * np.sin(2 * np.pi * 1.6 * t) + rng.normal(0, 2.0, n)


def test_filby_peak_of_running_mean_is_biased_high():
    x = _walk()
    est = estimate_filby(x, RATE)
    assert est.weight_kg >= np.mean(x)
    # a 1 s window over a 1.6 Hz oscillation leaves a residual ripple: the peak exceeds the mean
    assert est.weight_kg > 600.0


def test_filby_and_peiper_reject_far_from_reference():
    x = _walk()
    for fn in (estimate_filby, estimate_peiper):
        assert fn(x, RATE, reference_kg=640.0).status == "unweighable"
        assert "rejected" in fn(x, RATE, reference_kg=640.0).reason
        assert fn(x, RATE, reference_kg=605.0).status == "ok"


def test_ren_keeps_only_samples_near_reference():
    x = np.full(200, 600.0)
    x[:20] = 800.0  # a second cow's feet: outside 5 %
    est = estimate_ren(x, RATE)
    assert est.weight_kg == pytest.approx(600.0)
    assert estimate_ren(x, RATE, reference_kg=400.0).status == "unweighable"


def test_peiper_picks_flat_stretch():
    x = np.concatenate([np.linspace(500, 600, 100), np.full(200, 600.0)])
    est = estimate_peiper(x, RATE)
    assert est.weight_kg == pytest.approx(600.0, abs=0.5)
