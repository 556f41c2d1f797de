import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.acquire.clock import HostClock, RateEstimator


def test_host_clock_maps_monotonic_to_wall_with_fixed_offset():
    mono = iter([100, 102, 150, 10_000])
    clock = HostClock(monotonic_ns=lambda: next(mono), wall_ns=lambda: 1_000_000)
    # wall read between monotonic 100 and 102: midpoint 101
    assert clock.offset_ns == 1_000_000 - 101
    assert clock.now_ns() == 150 + clock.offset_ns
    assert clock.now_ns() == 10_000 + clock.offset_ns
    assert clock.to_wall_ns(0) == clock.offset_ns


def test_host_clock_real_functions_are_close_to_wall_time():
    import time

    clock = HostClock()
    assert abs(clock.now_ns() - time.time_ns()) < 1_000_000_000


def bursty_arrivals(rng, n, rate_hz, burst=8, base_delay_ns=2_000_000, jitter_ns=3_000_000):
    """True sample times and arrivals: samples are delivered in bursts after a random delay."""
    true = np.arange(n) * (1e9 / rate_hz) + 5e9
    arrivals = np.empty(n)
    for start in range(0, n, burst):
        end = min(n, start + burst)
        # the whole burst arrives once its last sample is taken, plus a positive delay
        arrivals[start:end] = true[end - 1] + base_delay_ns + rng.exponential(jitter_ns)
    return true, np.maximum.accumulate(arrivals).astype(np.int64)


def test_rate_and_timeline_from_bursty_arrivals():
    rng = np.random.default_rng(1)
    true, arr = bursty_arrivals(rng, 3000, rate_hz=100.3)
    est = RateEstimator(nominal_rate_hz=100.0)
    pub = np.array([est.update(int(a)) for a in arr])
    assert np.all(np.diff(pub) > 0)
    # never after arrival, but for the 1 ns steps that keep stamps of one burst increasing
    assert np.all(pub - arr < 8)
    assert np.mean(pub[1500:] > arr[1500:]) < 0.05
    assert est.rate_hz == pytest.approx(100.3, rel=2e-3)
    assert est.jitter_ns > 1e6
    assert not est.gaps
    # after convergence, spacing is close to the real period (not the burst pattern)...
    steady = np.diff(pub[1500:])
    assert np.std(steady) < 0.01 * np.mean(steady)
    # the spacing never leaves 1 +- max_slew periods once the rate is known (1 ns rounding)
    assert np.all(np.abs(steady - 1e9 / est.rate_hz) < 0.011 * 1e9 / est.rate_hz)
    # ...and the stamps track true time within the transport delay, much better than arrivals
    lag = (pub - true)[1500:]
    raw_err = np.std((arr - true)[1500:])
    assert np.std(lag) < raw_err / 3
    assert 0 < np.median(lag) < 20e6


def test_without_nominal_rate_it_learns_the_rate():
    rng = np.random.default_rng(2)
    _, arr = bursty_arrivals(rng, 2000, rate_hz=250.0, burst=4)
    est = RateEstimator()
    assert est.rate_hz is None
    pub = [est.update(int(a)) for a in arr]
    assert np.all(np.diff(pub) > 0)
    assert est.rate_hz == pytest.approx(250.0, rel=5e-3)
    assert est.count == 2000


def test_gap_is_detected_and_timeline_restarts():
    rng = np.random.default_rng(3)
    true, arr = bursty_arrivals(rng, 3000, rate_hz=100.0, burst=2, jitter_ns=1e6)
    keep = np.r_[0:1500, 1700:3000]  # 2 s of samples lost
    est = RateEstimator(nominal_rate_hz=100.0)
    pub = np.array([est.update(int(a)) for a in arr[keep]])
    assert len(est.gaps) == 1
    gap = est.gaps[0]
    assert gap.index == 1500
    assert gap.late_ns == pytest.approx(2e9, rel=0.05)
    assert np.all(np.diff(pub) > 0)
    # after the gap the stamps are near the true times again, not 2 s early
    assert np.all(np.abs(pub[1600:] - true[keep][1600:]) < 50e6)


def test_repeated_identical_arrivals_still_increase():
    est = RateEstimator(nominal_rate_hz=1000.0)
    pub = [est.update(1_000_000_000) for _ in range(100)]
    assert all(b > a for a, b in zip(pub, pub[1:], strict=False))


@settings(max_examples=100, deadline=None)
@given(
    steps=st.lists(st.integers(0, 200_000_000), min_size=1, max_size=300),
    nominal=st.one_of(st.none(), st.floats(1.0, 2000.0)),
)
def test_fuzz_never_backwards(steps, nominal):
    est = RateEstimator(nominal_rate_hz=nominal, min_span_s=0.1)
    t = 10**18
    prev = None
    for s in steps:
        t += s
        p = est.update(t)
        assert p <= t or (prev is not None and p == prev + 1)
        assert prev is None or p > prev
        prev = p


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"nominal_rate_hz": 0.0}, "nominal_rate_hz"),
        ({"window_s": 0.0}, "window_s"),
        ({"min_span_s": 20.0}, "min_span_s"),
        ({"max_slew": 0.0}, "max_slew"),
        ({"max_slew": 1.0}, "max_slew"),
        ({"gap_s": -1.0}, "gap_s"),
        ({"refit_s": 0.0}, "refit_s"),
    ],
)
def test_parameter_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RateEstimator(**kwargs)
