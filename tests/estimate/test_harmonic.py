from dataclasses import replace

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


# --- The fast batched solver pinned to the direct computation ------------------------------------
# The reference below is the estimator as first written: one design matrix, Cholesky and solves
# per grid frequency, sines and cosines evaluated directly. The fast path (phasor products, one
# eigendecomposition per frequency, closed-form noise fixed point) must give the same fit; an
# "optimisation" that changes the numbers beyond rounding fails here.


def _reference_design(t, f_hz, k):
    w = 2.0 * np.pi * f_hz * t
    cols = [np.ones_like(t)]
    for h in range(1, k + 1):
        cols.append(np.cos(h * w))
        cols.append(np.sin(h * w))
    return np.column_stack(cols)


def _reference_solve(t, y, f_hz, k, prior_sd):
    phi = _reference_design(t, f_hz, k)
    n, p = phi.shape
    prior_prec = np.full(p, 1.0 / prior_sd**2)
    prior_prec[0] = 1.0 / (1e3 * prior_sd) ** 2
    gram = phi.T @ phi
    rhs = phi.T @ y
    sigma2 = max(float(np.var(y)) * 0.1, 1e-12)
    for _ in range(3):
        a = gram / sigma2 + np.diag(prior_prec)
        m = np.linalg.solve(a, rhs / sigma2)
        r = y - phi @ m
        gamma = p - float(np.sum(prior_prec * np.diag(np.linalg.inv(a))))
        sigma2 = max(float(r @ r) / max(n - gamma, 1.0), 1e-12)
    a = gram / sigma2 + np.diag(prior_prec)
    chol = np.linalg.cholesky(a)
    m = np.linalg.solve(a, rhs / sigma2)
    r = y - phi @ m
    rss = float(r @ r)
    log_ev = (
        -0.5 * rss / sigma2
        - 0.5 * float(np.sum(prior_prec * m**2))
        - float(np.sum(np.log(np.diag(chol))))
        + 0.5 * float(np.sum(np.log(prior_prec)))
        - 0.5 * n * np.log(sigma2)
    )
    return log_ev, m, np.linalg.inv(a), rss


def _reference_fit(t, y, params):
    """(weight, sigma, base_hz, amplitudes, residual_rms, log_evidence) the direct way."""
    n = y.size
    k = int(max(1, min(params.n_harmonics, (n // 3 - 1) // 2)))
    t0 = t - 0.5 * (t[0] + t[-1])
    prior_sd = params.amplitude_prior * abs(float(np.mean(y)))
    span = max(float(t[-1] - t[0]), 1e-6)
    df = 1.0 / (params.grid_oversampling * k * span)
    grid = np.arange(params.f_min_hz, params.f_max_hz + 0.5 * df, df)
    sols = [_reference_solve(t0, y, f, k, prior_sd) for f in grid]
    ev = np.array([s[0] for s in sols])
    i = int(np.argmax(ev))
    post = np.exp(ev - ev[i])
    post /= post.sum()
    w_f = np.array([s[1][0] for s in sols])
    v_f = np.array([s[2][0, 0] for s in sols])
    w = float(post @ w_f)
    sd = float(np.sqrt(post @ (v_f + (w_f - w) ** 2)))
    m = sols[i][1]
    return w, sd, float(grid[i]), np.hypot(m[1::2], m[2::2]), np.sqrt(sols[i][3] / n), float(ev[i])


def _pinning_cases():
    from services.acquire.simulator import SimParams, simulate_session

    cases = []
    for rate, seed in ((100.0, 11), (50.0, 12), (200.0, 13)):
        s = simulate_session(seed, 12, replace(SimParams(), rate_hz=rate))
        for c in s.cows[:6]:
            if c.alone_full_s:
                a, b = max(c.alone_full_s, key=lambda iv: iv[1] - iv[0])
                x = s.force_kg[int(np.ceil(a * rate)) : int(np.floor(b * rate)) + 1]
                cases.append((np.arange(x.size) / rate, x, f"sim {rate:g} Hz seed {seed}"))
    rng = np.random.default_rng(7)
    for tc in (0.12, 0.3, 0.7, 1.3, 2.9):  # from a tenth of a step to several strides
        x = _walk(100.0, tc, step_hz=rng.uniform(1.0, 2.5), noise=rng.uniform(0.2, 8.0), seed=int(tc * 10))
        cases.append((np.arange(x.size) / 100.0, x, f"walk {tc} s"))
    x = _walk(100.0, 1.6, seed=5)
    keep = np.ones(x.size, bool)
    keep[[3, 40, 41, 90]] = False  # non-uniform times, as after dropping NaN samples
    cases.append((np.arange(x.size)[keep] / 100.0, x[keep], "walk with gaps"))
    cases.append((np.arange(200) / 100.0, np.full(200, 612.5), "flat"))
    return cases


@pytest.mark.parametrize("n_harmonics", [1, 2, 3])
def test_fast_fit_equals_the_direct_computation(n_harmonics):
    params = HarmonicParams(n_harmonics=n_harmonics)
    for t, y, label in _pinning_cases():
        w, sd, f, amps, rms, ev = _reference_fit(t, y, params)
        fit = fit_harmonics(t, y, params)
        assert fit.weight_kg == pytest.approx(w, rel=1e-11, abs=1e-9), label
        assert fit.sigma_weight_kg == pytest.approx(sd, rel=1e-6, abs=1e-9), label
        assert fit.base_hz == pytest.approx(f, rel=1e-12), label
        assert fit.amplitudes_kg == pytest.approx(amps, rel=1e-6, abs=1e-6), label
        assert fit.residual_rms_kg == pytest.approx(rms, rel=1e-6, abs=1e-6), label
        assert fit.log_evidence == pytest.approx(ev, rel=1e-9, abs=1e-6), label


def test_long_interval_is_solved_in_chunks_with_the_same_result(monkeypatch):
    import services.estimate.harmonic as harmonic

    x = _walk(100.0, 2.2, seed=9)
    t = np.arange(x.size) / 100.0
    whole = fit_harmonics(t, x)
    monkeypatch.setattr(harmonic, "_BATCH_ELEMENTS", 7 * x.size * 5)  # 7 frequencies a chunk
    chunked = fit_harmonics(t, x)
    assert chunked.weight_kg == pytest.approx(whole.weight_kg, rel=1e-12)
    assert chunked.base_hz == pytest.approx(whole.base_hz, rel=1e-12)
