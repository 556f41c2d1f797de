import numpy as np
import pytest

from services.estimate.core import ESTIMATORS, estimate
from services.estimate.harmonic import HarmonicParams, fit_harmonics


def _walk(rate, tc, weight=620.0, step_hz=1.8, amp=40.0, noise=3.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(tc * rate))) / rate
    ph = rng.uniform(0, 2 * np.pi, 2)
    x = (
        weight
        + amp * np.cos(2 * np.pi * step_hz * t + ph[0])
        + 0.3 * amp * np.cos(2 * np.pi * 2 * step_hz * t + ph[1])
        + rng.normal(0, noise, t.size)
    )
    return x


def test_registered():
    assert "harmonic" in ESTIMATORS


@pytest.mark.parametrize("rate", [50.0, 100.0, 200.0])
@pytest.mark.parametrize("noise", [1.0, 10.0])
def test_recovers_weight_at_any_rate_and_noise(rate, noise):
    errs = []
    for seed in range(5):
        x = _walk(rate, 1.7, noise=noise, seed=seed)
        est = estimate(x, rate, "harmonic")
        errs.append(abs(est.weight_kg - 620.0))
    assert max(errs) < 0.005 * 620.0


def test_beats_plain_mean_on_fractional_cycles():
    # 1.4 s at 1.8 Hz = 2.52 cycles: the plain mean keeps half a cycle's bias.
    h, m = [], []
    for seed in range(20):
        x = _walk(100.0, 1.4, amp=50.0, seed=seed)
        h.append(abs(estimate(x, 100.0, "harmonic").weight_kg - 620.0))
        m.append(abs(estimate(x, 100.0, "mean").weight_kg - 620.0))
    assert np.mean(h) < 0.5 * np.mean(m)


def test_finds_step_frequency():
    x = _walk(100.0, 2.5, step_hz=2.1, noise=2.0)
    fit = fit_harmonics(np.arange(x.size) / 100.0, x)
    # the fundamental or, equivalently, half of it with the step as second harmonic
    assert fit.base_hz == pytest.approx(2.1, rel=0.02) or fit.base_hz == pytest.approx(
        1.05, rel=0.02
    )


def test_uncertainty_is_reasonable():
    z = []
    for seed in range(30):
        x = _walk(100.0, 1.5, noise=5.0, seed=seed)
        est = estimate(x, 100.0, "harmonic")
        assert est.uncertainty_kg > 0
        z.append((est.weight_kg - 620.0) / est.uncertainty_kg)
    # not wildly over- or under-confident
    assert 0.3 < np.std(z) < 3.0


def test_sub_cycle_interval_is_low_confidence():
    x = _walk(100.0, 0.35, amp=60.0, step_hz=1.2, noise=1.0)
    est = estimate(x, 100.0, "harmonic")
    assert est.status == "low_confidence"
    assert est.reason


def test_standing_cow_is_plain_average():
    rng = np.random.default_rng(3)
    x = 700.0 + rng.normal(0, 2.0, 800)
    est = estimate(x, 100.0, "harmonic")
    assert est.weight_kg == pytest.approx(700.0, abs=0.5)
    assert est.status == "ok"


def test_params_validated():
    with pytest.raises(ValueError, match="f_min_hz < f_max_hz"):
        HarmonicParams(f_min_hz=3.0, f_max_hz=1.0)
    with pytest.raises(ValueError, match="n_harmonics"):
        HarmonicParams(n_harmonics=0)
    with pytest.raises(ValueError, match="amplitude_prior"):
        HarmonicParams(amplitude_prior=0.0)
