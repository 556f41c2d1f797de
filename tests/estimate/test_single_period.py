"""cycles with one whole gait period only: cross-checked with the harmonic fit, never trusted blindly."""

import numpy as np

from services.estimate.core import estimate


def _gait(weight, period_s, n_s, rate, harmonics):
    t = np.arange(int(n_s * rate)) / rate
    x = np.full_like(t, weight)
    for k, (amp, phase) in enumerate(harmonics, start=1):
        x += amp * weight * np.sin(2 * np.pi * k * t / period_s + phase)
    return x


def test_one_period_intervals_stay_close_to_the_weight_and_say_when_doubtful():
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(200):
        period = rng.uniform(0.45, 0.8)
        n_s = period * rng.uniform(1.05, 1.9)  # a single whole period fits, not two
        harmonics = [(rng.uniform(0.02, 0.2), rng.uniform(0, 2 * np.pi)),
                     (rng.uniform(0.0, 0.08), rng.uniform(0, 2 * np.pi))]
        x = _gait(650.0, period, n_s, 100.0, harmonics) + rng.normal(0, 2.0, int(n_s * 100))
        est = estimate(x, 100.0, "cycles")
        err = abs(est.weight_kg / 650.0 - 1)
        if est.status == "ok":
            worst = max(worst, err)
        assert err < 0.05, (period, n_s, harmonics, est)
    assert worst < 0.02
