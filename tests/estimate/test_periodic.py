import numpy as np
import pytest

from services.estimate.core import ESTIMATORS, estimate
from services.estimate.periodic import CycleParams, _difference_function, _sliding_means, fit_cycles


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


def test_flat_or_aperiodic_signal_falls_back_to_the_confident_harmonic_fit():
    rng = np.random.default_rng(2)
    x = 700.0 + rng.normal(0, 2.0, 300)
    est, harm = estimate(x, 100.0, "cycles"), estimate(x, 100.0, "harmonic")
    assert est.method == "cycles"
    assert harm.status == "ok" and "no clear gait period; harmonic fit" in est.reason
    assert est.weight_kg == harm.weight_kg == pytest.approx(700.0, abs=0.5)


def test_without_a_whole_period_nor_a_confident_fit_the_weight_is_the_mean():
    x = _pulses(100.0, 0.5, period=0.9, noise=0.5, seed=4)  # half a step
    est, mean, harm = (estimate(x, 100.0, m) for m in ("cycles", "mean", "harmonic"))
    assert harm.status != "ok" and "plain mean" in est.reason
    assert est.weight_kg == mean.weight_kg
    assert est.uncertainty_kg >= abs(mean.weight_kg - harm.weight_kg) > 0
    assert est.status == "low_confidence"


@pytest.mark.parametrize("physics", [{}, dict(heel_strike_frac=0.0, shape_q_at_rest=0.0,
                                              shape_q_per_m_s=0.0)])
def test_on_short_simulated_stretches_cycles_beats_the_harmonic_fit(physics):
    # 0.8 s inside simulated alone stages (what a crowd leaves to weigh), two gait waveforms:
    # with the harmonic fit as its only fallback, cycles was worse than the fit itself (RMS
    # 0.43 % against 0.40 %, default waveform); with the plain mean when the fit is not
    # confident, better (0.38 %)
    from services.acquire.simulator import SimParams, simulate_session

    rng = np.random.default_rng(1)
    err = {"cycles": [], "harmonic": []}
    for seed in range(1, 9):
        s = simulate_session(seed, n_cows=12, params=SimParams(**physics))
        for c in s.cows:
            for lo, hi in c.alone_full_s:
                for a in rng.uniform(lo, hi - 0.8, 3) if hi - lo >= 1.0 else ():
                    x = np.asarray(s.force_kg[int(a * s.rate_hz):][:80], dtype=float)
                    for m in err:
                        err[m].append(estimate(x, s.rate_hz, m).weight_kg / c.weight_kg - 1)
    rms = {m: float(np.sqrt(np.mean(np.square(v)))) for m, v in err.items()}
    assert len(err["cycles"]) > 150
    assert rms["cycles"] < rms["harmonic"], rms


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


# --- The fast difference function pinned to the direct sums --------------------------------------
# The reference is YIN's d(tau) as first written, one pass over the interval per lag, and the
# whole-cycle fit built on it. The fast path (energies and one FFT autocorrelation) must give the
# same period and weight; an "optimisation" that changes them beyond rounding fails here.


def _reference_fit_cycles(x, rate_hz, params):
    """(period_s, n_periods, weight_kg, spread_kg, dip_ratio, aperiodic_sd_kg) or None."""
    n = x.size
    lag_min = max(2, int(np.floor(params.period_min_s * rate_hz)))
    lag_max = min(int(np.ceil(params.period_max_s * rate_hz)), int(np.floor(n / (1.0 + params.min_overlap))))
    if lag_max < lag_min + 2:
        return None
    lags = np.arange(lag_min - 1, lag_max + 2)
    lags = lags[(lags >= 1) & (lags < n - 1)]
    d = np.array([np.mean((x[lag:] - x[:-lag]) ** 2) for lag in lags])
    inner = (lags >= lag_min) & (lags <= lag_max)
    ref = float(np.mean(d[inner]))
    if ref <= 0.0:
        return None
    cand = np.flatnonzero(inner)
    i = int(cand[np.argmin(d[cand])])
    if d[i] / ref > params.max_dip_ratio:
        return None
    lag = float(lags[i])
    if 0 < i < lags.size - 1:
        y0, y1, y2 = d[i - 1], d[i], d[i + 1]
        den = y0 - 2.0 * y1 + y2
        if den > 0.0:
            lag += float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))
    k = max(1, int(np.floor(n / (lag * (1.0 + params.min_overlap)))))
    w = k * lag
    means = [(x[s : s + int(w)].sum() + (w - int(w)) * x[s + int(w)]) / w if s + int(w) < n
             else x[s : s + int(w)].sum() / w for s in range(int(np.floor(n - w)) + 1)]
    return lag / rate_hz, k, float(np.mean(means)), float(np.std(means)), float(d[i] / ref), float(np.sqrt(d[i] / 2))


def _pinning_cases():
    from dataclasses import replace

    from services.acquire.simulator import SimParams, simulate_session

    cases = []
    for rate, seed in ((100.0, 21), (50.0, 22), (200.0, 23)):
        s = simulate_session(seed, 12, replace(SimParams(), rate_hz=rate))
        for c in s.cows:
            if c.alone_full_s:
                a, b = max(c.alone_full_s, key=lambda iv: iv[1] - iv[0])
                x = s.force_kg[int(np.ceil(a * rate)) : int(np.floor(b * rate)) + 1]
                cases.append((x, rate, f"sim {rate:g} Hz seed {seed}"))
    for seed, (tc, period, noise) in enumerate([(1.45, 0.61, 0.5), (3.2, 0.74, 0.05), (0.9, 0.41, 3.0),
                                                (4.8, 1.3, 1.0), (2.0, 0.5, 0.0)]):
        cases.append((_pulses(100.0, tc, period=period, noise=noise, seed=seed), 100.0, f"pulses {tc} s"))
    cases.append((np.tile([650.0, 700.0, 640.0, 600.0, 610.0], 40), 20.0, "exactly periodic"))
    return cases


def test_fast_fit_equals_the_direct_computation():
    n_fit = 0
    for x, rate, label in _pinning_cases():
        ref = _reference_fit_cycles(x, rate, CycleParams())
        fit = fit_cycles(x, rate)
        assert (fit is None) == (ref is None), label
        if ref is None:
            continue
        n_fit += 1
        period, k, weight, spread, dip, aperiodic = ref
        assert fit.period_s == pytest.approx(period, rel=1e-9), label
        assert fit.n_periods == k, label
        assert fit.weight_kg == pytest.approx(weight, rel=1e-12), label
        assert fit.spread_kg == pytest.approx(spread, rel=1e-6, abs=1e-9), label
        assert fit.dip_ratio == pytest.approx(dip, rel=1e-6, abs=1e-12), label
        assert fit.aperiodic_sd_kg == pytest.approx(aperiodic, rel=1e-5, abs=1e-6), label
    assert n_fit >= 15  # most cases have a period: the comparison is not vacuous


def test_difference_function_is_the_mean_squared_lag_difference():
    rng = np.random.default_rng(4)
    for n in (12, 101, 640):
        x = 500.0 + 40.0 * np.sin(np.arange(n) / 7.3) + rng.normal(0, 0.3, n)
        lags = np.arange(1, n - 1)
        direct = np.array([np.mean((x[lag:] - x[:-lag]) ** 2) for lag in lags])
        # Absolute accuracy is what the dip needs: ~1e-12 of the oscillation's energy.
        assert _difference_function(x, lags) == pytest.approx(direct, rel=1e-9, abs=1e-9 * np.var(x))
