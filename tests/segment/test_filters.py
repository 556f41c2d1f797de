"""Oracle tests of the §5.1 noise filter and the Fig. 5.4 transient detector."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.segment.detector import (
    MeanShiftDetector,
    SlidingDftMagnitude,
    find_transients,
    mean_shift_curve,
    swing_shift_curve,
    window_std,
)
from services.segment.filters import ZeroFrequencyFilter, window_samples


def _literal_filter(x, L):
    """Thesis §5.1 literally: FFT of each window, keep bin 0, inverse, first value."""
    out = np.empty(x.size)
    for n in range(x.size):
        w = x[max(0, n - L + 1) : n + 1]
        spec = np.fft.fft(w)
        spec[1:] = 0.0
        out[n] = np.fft.ifft(spec)[0].real
    return out


def _literal_detector(x, L, k=1):
    out = np.full(x.size, np.nan)
    for n in range(L - 1, x.size):
        out[n] = abs(np.fft.fft(x[n - L + 1 : n + 1])[k]) / L
    return out


def _signal(seed, n=3000):
    rng = np.random.default_rng(seed)
    # steps of cow-like size plus gait-like oscillation and noise, with a large offset
    steps = np.cumsum(rng.choice([0.0, 0.0, 0.0, 300.0, -300.0], size=n) * (rng.random(n) < 0.01))
    t = np.arange(n) / 100.0
    return 1.0e4 + steps + 40.0 * np.sin(2 * np.pi * 1.3 * t) + rng.normal(0, 5.0, n)


@pytest.mark.parametrize("L", [1, 2, 11, 51])
def test_filter_equals_literal_definition(L):
    x = _signal(1)
    y = ZeroFrequencyFilter(L).update(x)
    np.testing.assert_allclose(y, _literal_filter(x, L), rtol=0, atol=1e-9)


def test_filter_long_run_does_not_drift():
    # 1e6 samples around 1e4 kg: without resynchronisation a running sum loses ~1e-7 kg
    rng = np.random.default_rng(2)
    x = 1.0e4 + rng.normal(0, 300.0, 200_000)
    y = ZeroFrequencyFilter(11).update(x)
    tail = x[-11:]
    assert abs(y[-1] - tail.mean()) < 1e-9


@pytest.mark.parametrize("L,k", [(2, 1), (25, 1), (51, 1), (51, 3)])
def test_sliding_dft_equals_fft_per_window(L, k):
    x = _signal(3)
    d = SlidingDftMagnitude(L, k=k).update(x)
    ref = _literal_detector(x, L, k)
    assert np.array_equal(np.isnan(d), np.isnan(ref))
    ok = ~np.isnan(ref)
    np.testing.assert_allclose(d[ok], ref[ok], rtol=0, atol=1e-9)


def test_sliding_dft_resync_bounds_error_on_long_run():
    rng = np.random.default_rng(4)
    x = 1.0e4 + rng.normal(0, 300.0, 100_000)
    L = 51
    d = SlidingDftMagnitude(L).update(x)
    np.testing.assert_allclose(d[-5:], _literal_detector(x[-200:], L)[-5:], rtol=0, atol=1e-9)
    # without resync the recursion's error grows (this is why the resync exists)
    d_free = SlidingDftMagnitude(L, resync_every=10**9).update(x)
    assert abs(d_free[-1] - d[-1]) > 0


@settings(max_examples=30, deadline=None)
@given(cuts=st.lists(st.integers(0, 1200), max_size=12), seed=st.integers(0, 99))
def test_chunking_gives_identical_output(cuts, seed):
    x = _signal(seed, n=1200)
    whole_f = ZeroFrequencyFilter(11).update(x)
    whole_d = SlidingDftMagnitude(51).update(whole_f)
    f, d = ZeroFrequencyFilter(11), SlidingDftMagnitude(51)
    parts_f, parts_d = [], []
    for chunk in np.split(x, sorted(cuts)):
        yf = f.update(chunk)
        parts_f.append(yf)
        parts_d.append(d.update(yf))
    assert np.array_equal(np.concatenate(parts_f), whole_f)
    assert np.array_equal(np.concatenate(parts_d), whole_d, equal_nan=True)


def test_reset_restarts_warm_up():
    f, d = ZeroFrequencyFilter(5), SlidingDftMagnitude(7)
    x = _signal(5, n=50)
    f.update(x)
    d.update(x)
    f.reset()
    d.reset()
    np.testing.assert_allclose(f.update(x[:3]), np.cumsum(x[:3]) / np.arange(1, 4), atol=1e-9)
    assert np.isnan(d.update(x[:6])).all()


def test_detector_peaks_at_step_centre_with_expected_height():
    # step of h kg at sample 500: the window ending at 500 + (L-1)/2 is centred on it
    L, h = 51, 300.0
    x = np.where(np.arange(1000) >= 500, h, 0.0)
    d = SlidingDftMagnitude(L).update(x)
    peaks = find_transients(d, min_prominence=10.0)
    # the step lies between samples 499 and 500; windows centred on either tie (odd L)
    assert len(peaks) == 1 and peaks[0] - (L - 1) // 2 in (499, 500)
    expected = h / (L * np.sin(np.pi / L))  # |sum_{m=p}^{L-1} W^m| / L at p = L/2
    assert d[peaks[0]] == pytest.approx(expected, rel=0.02)


def test_find_transients_prominence_and_count():
    L = 25
    x = np.zeros(2000)
    x[300:900] = 600.0  # whole cow on/off
    x[1200:1400] = 30.0  # small disturbance: below the prominence rule
    x[1500:1800] = 300.0
    d = SlidingDftMagnitude(L).update(x)
    peaks = find_transients(d, min_prominence=0.1 * 600 / np.pi)
    c = (L - 1) // 2
    assert len(peaks) == 4
    assert np.all(np.abs(peaks - c - np.array([300, 900, 1500, 1800]) + 0.5) <= 0.5)
    top2 = find_transients(d, min_prominence=0.1 * 600 / np.pi, max_count=2)
    assert top2.tolist() == peaks[:2].tolist()


@pytest.mark.parametrize(
    "bad", [lambda: ZeroFrequencyFilter(0), lambda: SlidingDftMagnitude(1),
            lambda: SlidingDftMagnitude(10, k=10), lambda: find_transients(np.zeros(5), 0.0),
            lambda: window_samples(0.0, 1.0), lambda: window_samples(100.0, -1.0)]
)
def test_invalid_parameters_raise(bad):
    with pytest.raises(ValueError):
        bad()


def test_window_samples_is_odd_and_rate_relative():
    assert window_samples(100.0, 0.5) == 51
    assert window_samples(50.0, 0.5) == 25
    assert window_samples(200.0, 0.5) == 101
    assert window_samples(100.0, 0.001) == 1


def test_mean_shift_equals_direct_definition_and_is_chunk_exact():
    x = _signal(6, n=4000)
    L, h = 51, 25
    d = MeanShiftDetector(L).update(x)
    ref = np.full(x.size, np.nan)
    for n in range(L - 1, x.size):
        w = x[n - L + 1 : n + 1]
        ref[n] = abs(w[h + 1 :].mean() - w[:h].mean())
    assert np.array_equal(np.isnan(d), np.isnan(ref))
    ok = ~np.isnan(ref)
    np.testing.assert_allclose(d[ok], ref[ok], rtol=0, atol=1e-9)
    m = MeanShiftDetector(L)
    parts = [m.update(c) for c in np.split(x, [7, 300, 301, 2999])]
    assert np.array_equal(np.concatenate(parts), d, equal_nan=True)


def test_step_gains():
    L, s = 51, 300.0
    x = np.where(np.arange(600) >= 300, s, 0.0)
    for det in (SlidingDftMagnitude(L), MeanShiftDetector(L)):
        y = det.update(x)
        assert np.nanmax(y) == pytest.approx(s * det.step_gain, rel=0.02)
    with pytest.raises(ValueError):
        MeanShiftDetector(4)


@pytest.mark.parametrize("half", [1, 7, 50])
def test_mean_shift_curve_equals_direct_definition(half):
    x = _signal(3, n=400)
    x[123] = np.nan
    out = mean_shift_curve(x, half)
    for k in range(x.size):
        if half <= k <= x.size - half:
            w = x[k - half : k + half]
            want = abs(x[k : k + half].mean() - x[k - half : k].mean())
            if np.isfinite(w).all():
                assert out[k] == pytest.approx(want, rel=1e-9, abs=1e-9)
            else:
                assert np.isnan(out[k])
        else:
            assert np.isnan(out[k])
    # a step of h kg gives h at the step, less either side
    step = np.r_[np.zeros(100), np.full(100, 30.0)]
    ms = mean_shift_curve(step, 20)
    assert int(np.nanargmax(ms)) == 100 and ms[100] == pytest.approx(30.0)
    with pytest.raises(ValueError):
        mean_shift_curve(x, 0)


@pytest.mark.parametrize("half", [2, 9, 50])
def test_swing_shift_curve_equals_direct_definition(half):
    x = _signal(5, n=400)
    x[77] = np.nan
    floor = 0.3
    out = swing_shift_curve(x, half, floor)
    for k in range(x.size):
        if half <= k <= x.size - half and np.isfinite(x[k - half : k + half]).all():
            left = max(x[k - half : k].std(), floor)
            right = max(x[k : k + half].std(), floor)
            assert out[k] == pytest.approx(abs(np.log(right / left)), rel=1e-6, abs=1e-9)
        else:
            assert np.isnan(out[k])


def test_window_std_equals_numpy_on_every_window():
    x = 650.0 + _signal(6, n=300)
    for n in (1, 2, 37, 300):
        want = np.array([x[i : i + n].std() for i in range(x.size - n + 1)])
        np.testing.assert_allclose(window_std(x, n), want, rtol=1e-7, atol=1e-4)  # 0.1 g
    assert window_std(x, 301).size == 0
    with pytest.raises(ValueError):
        window_std(x, 0)


def test_swing_shift_curve_marks_where_a_swinging_load_turns_still():
    # 700 kg swinging by +-100 kg (a cow straddling an edge), then standing still at the
    # same mean: no mean shift, but the swing stops at sample 300
    rng = np.random.default_rng(4)
    n = np.arange(600)
    x = 700.0 + np.where(n < 300, 100.0 * np.sin(2 * np.pi * n / 50), 0.0) + rng.normal(0, 1, 600)
    sw = swing_shift_curve(x, 100, floor=7.0)
    assert abs(int(np.nanargmax(sw)) - 300) <= 5
    assert np.nanmax(sw) > np.log(5)
    assert np.nanmax(mean_shift_curve(x, 100)) < 0.2 * np.nanmax(np.abs(x - 700))
    # two still windows compare as equal: below the floor, noise is no change of stage
    still = 700.0 + rng.normal(0, 1, 600)
    assert np.nanmax(swing_shift_curve(still, 100, floor=7.0)) == 0.0
    with pytest.raises(ValueError):
        swing_shift_curve(x, 1, 1.0)
    with pytest.raises(ValueError):
        swing_shift_curve(x, 10, -1.0)
    with pytest.raises(ValueError):
        swing_shift_curve(x, 10, float("nan"))


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 400), levels=st.integers(2, 40),
       distance=st.integers(1, 30), prom=st.floats(0.01, 5.0))
def test_find_transients_is_scipy_find_peaks(seed, n, levels, distance, prom):
    """Our peak search (no scipy.signal import at start-up) picks exactly scipy's peaks."""
    from scipy.signal import find_peaks

    rng = np.random.default_rng(seed)
    # few levels: many flat tops and ties, the cases where peak rules differ
    if seed % 3:
        x = rng.integers(0, levels, n).astype(float) * rng.choice([0.1, 1.0, 3.0])
    else:  # a wandering detector-like curve
        x = np.abs(np.cumsum(rng.normal(0, 1, n)))
    x[rng.random(n) < 0.05] = np.nan
    want, props = find_peaks(np.where(np.isfinite(x), x, -1.0), prominence=prom, distance=distance)
    assert np.array_equal(find_transients(x, prom, distance), want)
    for k in (1, 3):
        got = find_transients(x, prom, distance, max_count=k)
        keep = np.sort(want[np.argsort(-props["prominences"], kind="stable")[:k]])
        assert np.array_equal(got, keep)
