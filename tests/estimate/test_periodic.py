import numpy as np
import pytest

from services.estimate.core import ESTIMATORS, estimate
from services.estimate.periodic import CycleParams, _sliding_means, fit_cycles


def _pulses(rate, tc, period=0.61, weight=640.0, noise=0.5, seed=0):
    """A sharp, non-sinusoidal periodic force (stance peaks) whose period-average is weight."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(tc * rate))) / rate
    ph = (t / period + rng.uniform()) % 1.0
    shape = np.exp(-(((ph - 0.5) / 0.08) ** 2))
    # subtract the exact period-average of the pulse so the whole-cycle mean is the weight
    u = np.linspace(0, 1, 200001)
    mean_shape = np.mean(np.exp(-(((u - 0.5) / 0.08) ** 2)))
    return weight + 120.0 * (shape - mean_shape) + rng.normal(0, noise, t.size)


def test_registered():
    assert "cycles" in ESTIMATORS


def test_sliding_means_oracle_for_fractional_window():
    rng = np.random.default_rng(1)
    x = rng.normal(size=50)
    w = 7.4
    got = _sliding_means(x, w)
    # slow, obvious version: integrate the piecewise-constant samples over [s, s + w)
    ref = [(x[s : s + 7].sum() + 0.4 * x[s + 7]) / w for s in range(got.size)]
    assert got == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize("rate", [50.0, 100.0, 200.0])
def test_whole_cycle_mean_is_exact_for_a_sharp_waveform(rate):
    errs = {"cycles": [], "harmonic": [], "mean": []}
    for seed in range(5):
        x = _pulses(rate, 1.45, seed=seed)  # 2.38 cycles of a sharp waveform
        for m in errs:
            errs[m].append(abs(estimate(x, rate, m).weight_kg - 640.0))
    assert max(errs["cycles"]) < 0.3
    assert np.mean(errs["cycles"]) < 0.5 * np.mean(errs["harmonic"])
    assert np.mean(errs["cycles"]) < 0.2 * np.mean(errs["mean"])


def test_recovers_fractional_period():
    x = _pulses(100.0, 1.6, period=0.537, noise=0.2)
    fit = fit_cycles(x, 100.0)
    assert fit is not None
    assert fit.period_s == pytest.approx(0.537, rel=0.005)
    assert fit.n_periods == 2


def test_flat_or_aperiodic_signal_falls_back_to_harmonic_fit():
    rng = np.random.default_rng(2)
    x = 700.0 + rng.normal(0, 2.0, 300)
    est = estimate(x, 100.0, "cycles")
    assert est.method == "cycles"
    assert "no clear gait period" in est.reason
    assert est.weight_kg == pytest.approx(700.0, abs=0.5)


def test_few_nans_are_interpolated():
    x = _pulses(100.0, 1.5)
    x[[10, 77]] = np.nan
    est = estimate(x, 100.0, "cycles")
    assert est.weight_kg == pytest.approx(640.0, abs=1.0)


def test_uncertainty_covers_noise():
    z = []
    for seed in range(20):
        x = _pulses(100.0, 1.5, noise=8.0, seed=seed)
        e = estimate(x, 100.0, "cycles")
        z.append((e.weight_kg - 640.0) / e.uncertainty_kg)
    assert 0.3 < np.std(z) < 3.0


def test_params_validated():
    with pytest.raises(ValueError, match="period_min_s < period_max_s"):
        CycleParams(period_min_s=1.0, period_max_s=0.5)
    with pytest.raises(ValueError, match="max_dip_ratio"):
        CycleParams(max_dip_ratio=1.0)


def test_sub_period_interval_is_low_confidence():
    # 0.35 s of a 0.9 s step: an oscillation the interval cannot average out
    x = _pulses(100.0, 0.35, period=0.9, noise=0.5, seed=3)
    est = estimate(x, 100.0, "cycles")
    assert est.status == "low_confidence"
    assert "no clear gait period" in est.reason
