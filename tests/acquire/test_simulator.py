"""Tests of the crossing simulator: determinism, physics against thesis §2.2/§4.3, and its truth."""

import collections
import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.acquire.simulator import (
    CROWDED_SEQUENCES,
    SimParams,
    SimSession,
    make_herd,
    simulate_crossing,
    simulate_session,
    stride_period_s,
)

# One big crowded session shared by the traffic tests (about 0.5 s to generate).
_CROWD = SimParams(p_crowded=0.7, p_unweighable=0.1, p_stop=0.05, p_backoff=0.05)


@pytest.fixture(scope="module")
def crowd() -> SimSession:
    return simulate_session(11, n_cows=480, params=_CROWD)


def _idx(s: SimSession, t: float) -> int:
    """Index of the first sample at or after ``t`` seconds."""
    return min(max(int(np.ceil(t * s.rate_hz - 1e-9)), 0), s.force_kg.size)


def _window(s: SimSession, a: float, b: float) -> np.ndarray:
    """Samples with ``a <= t < b``."""
    return s.force_kg[_idx(s, a):_idx(s, b)]


def _empty_mask(s: SimSession, settle_s: float = 1.0) -> np.ndarray:
    """Samples with no cow on the platform, ``settle_s`` away from any cow (ringing decays)."""
    busy = np.zeros(s.force_kg.size, dtype=bool)
    for c in s.cows:
        busy[_idx(s, c.t_on_s - settle_s):_idx(s, c.t_off_s + settle_s)] = True
    return ~busy


# ------------------------------------------------------------------ determinism and API


def test_same_seed_same_output_and_different_seed_differs():
    a = simulate_session(3)
    b = simulate_session(3)
    np.testing.assert_array_equal(a.force_kg, b.force_kg)
    np.testing.assert_array_equal(a.tag_t_s, b.tag_t_s)
    assert a.tag_ids == b.tag_ids
    assert a.cows == b.cows
    c = simulate_session(4)
    assert c.force_kg.size != a.force_kg.size or not np.array_equal(c.force_kg, a.force_kg)
    assert c.cows != a.cows


def test_session_shapes_and_time_base():
    s = simulate_session(0, n_cows=12, t0_ns=1_000 * 10**9)
    assert s.force_kg.dtype == np.float64 and s.force_kg.ndim == 1
    assert s.t_ns.dtype == np.int64 and s.t_ns.shape == s.force_kg.shape
    assert s.t_ns[0] == 1_000 * 10**9
    assert np.all(np.diff(s.t_ns) == 10_000_000)  # 100 Hz
    assert len(s.cows) == 12
    assert s.tag_t_s.shape == (len(s.tag_ids),)
    assert np.all(np.diff(s.tag_t_s) >= 0)
    reads = sorted((t, c.tag) for c in s.cows for t in c.tag_read_times_s)
    assert [r[1] for r in reads] == list(s.tag_ids)
    np.testing.assert_allclose([r[0] for r in reads], s.tag_t_s)
    ons = [c.t_on_s for c in s.cows]
    assert ons == sorted(ons)  # crossing order
    assert s.force_kg.size / s.rate_hz > s.cows[-1].t_off_s


def test_make_herd_tags_and_weights():
    herd = make_herd(7, 300)
    tags = [t for t, _ in herd]
    assert len(set(tags)) == 300
    assert all(len(t) == 15 and t.isdigit() and t.startswith("982") for t in tags)
    w = np.array([w for _, w in herd])
    assert w.min() >= 450 and w.max() <= 800
    assert 600 < np.median(w) < 700
    assert make_herd(7, 300) == herd


def test_given_herd_is_cycled_and_weights_are_truth():
    herd = [("982000000000011", 555.0), ("982000000000022", 777.0)]
    s = simulate_session(2, n_cows=6, herd=herd)
    assert collections.Counter(c.tag for c in s.cows) == {herd[0][0]: 3, herd[1][0]: 3}
    assert all(c.weight_kg == dict(herd)[c.tag] for c in s.cows)


# ------------------------------------------------------------------ physics of one cow


@pytest.mark.parametrize("speed", [0.2, 0.35, 0.5, 0.9, 1.0])
def test_whole_stride_average_while_alone_equals_weight(speed):
    # Alexander's model: the vertical force averaged over a whole stride is the body weight
    # (thesis §2.2).  Default noise, drift, heel strikes and ringing stay in.
    checked = 0
    for seed in range(16):
        s = simulate_crossing(seed, 700.0, speed)
        ((a, b),) = s.cows[0].alone_full_s
        period = s.cows[0].stride_period_s
        n = int((b - a) // period)
        if n == 0:
            continue
        mean = _window(s, a, a + n * period).mean()
        assert abs(mean - 700.0) < 0.01 * 700.0, (seed, mean)
        checked += 1
    assert checked >= 3


def test_stride_period_truth_follows_the_gait_law():
    p = SimParams(stride_length_sd_frac=0.0)
    for speed in (0.2, 0.6, 1.0):
        s = simulate_crossing(0, 650.0, speed, p)
        assert s.cows[0].stride_period_s == pytest.approx(stride_period_s(speed, p))
    # a whole-stride mean is exact only with the right period: a wrong one (x 0.8) is off
    s = simulate_crossing(4, 700.0, 0.25, SimParams(noise_kg=0.0))
    ((a, b),) = s.cows[0].alone_full_s
    period = s.cows[0].stride_period_s
    exact = _window(s, a, a + period).mean()
    wrong = _window(s, a, a + 0.8 * period).mean()
    assert abs(exact - 700.0) < 0.002 * 700.0
    assert abs(wrong - 700.0) > abs(exact - 700.0)


def test_force_oscillation_grows_with_speed_as_in_thesis_fig_4_8():
    # thesis §4.3: a 762 kg cow reads 725-775 kg slow and 630-865 kg fast
    sd = []
    spans = []
    for speed in (0.2, 0.4, 0.6, 0.8, 1.0):
        sds, lo, hi = [], [], []
        for seed in range(6):
            s = simulate_crossing(seed, 762.0, speed)
            for a, b in s.cows[0].alone_full_s:
                x = _window(s, a, b)
                sds.append(x.std())
                lo.append(x.min())
                hi.append(x.max())
        sd.append(np.median(sds))
        spans.append((np.median(lo), np.median(hi)))
    assert all(x < y for x, y in zip(sd, sd[1:], strict=False)), sd
    slow, fast = spans[0], spans[3]
    assert 715 < slow[0] and slow[1] < 790, slow
    assert fast[0] < 680 and fast[1] > 840, fast


def test_alone_four_legs_durations_span_slow_walk_to_run():
    durations = collections.defaultdict(list)
    p = SimParams()
    for speed in (p.speed_min_m_s, 0.5, p.speed_max_m_s):
        for seed in range(20):
            s = simulate_crossing(seed, 650.0, speed)
            durations[speed].append(sum(b - a for a, b in s.cows[0].alone_full_s))
    slow = np.array(durations[p.speed_min_m_s])
    fast = np.array(durations[p.speed_max_m_s])
    assert np.median(slow) > 3.5 and slow.max() > 4.5 and slow.max() < 6.0
    assert np.median(fast) < 1.0 and fast.min() > 0.4
    assert np.median(durations[0.5]) > np.median(fast)
    assert np.median(durations[0.5]) < np.median(slow)


def test_single_crossing_stages_half_full_half():
    # thesis §4.2, Figure 4.5: front legs (~half), all four (whole weight), hind legs (~half)
    p = SimParams(noise_kg=0.0)
    s = simulate_crossing(5, 600.0, 0.3, p)
    c = s.cows[0]
    ((a, b),) = c.alone_full_s
    assert c.t_on_s < a < b < c.t_off_s
    before = _window(s, c.t_on_s + 0.3, a - 0.3).mean()
    after = _window(s, b + 0.3, c.t_off_s - 0.3).mean()
    assert 0.3 * 600 < before < 0.75 * 600
    assert 0.3 * 600 < after < 0.75 * 600
    assert before > after  # the front legs carry 55 %


def test_empty_platform_reads_noise_and_drift_only():
    p = SimParams(noise_kg=0.5, drift_kg_per_h=2.0)
    s = simulate_session(9, n_cows=60, params=p)
    m = _empty_mask(s)
    assert m.sum() > 10_000
    x, t = s.force_kg[m], s.t_s[m]
    slope, icpt = np.polyfit(t, x, 1)
    assert abs(abs(slope) * 3600 - 2.0) < 0.2  # kg/h, sign drawn at random
    assert abs(icpt) < 0.1
    resid = x - (slope * t + icpt)
    assert abs(resid.std() - 0.5) < 0.05
    assert abs(resid.mean()) < 0.02


def test_platform_rings_at_its_natural_frequency():
    for f in (15.0, 22.0):
        s = simulate_crossing(1, 700.0, 0.9, SimParams(noise_kg=0.0, ringing_hz=f))
        c = s.cows[0]
        y = _window(s, c.t_on_s, c.t_off_s)
        r = y - np.convolve(y, np.ones(7) / 7, mode="same")  # strip the gait, keep the ringing
        spec = np.abs(np.fft.rfft(r * np.hanning(r.size), n=4096))
        fr = np.fft.rfftfreq(4096, 1 / s.rate_hz)
        sel = fr > 5.0
        assert abs(fr[sel][np.argmax(spec[sel])] - f) < 1.5


@pytest.mark.parametrize("speed", [0.3, 0.6, 0.9])
def test_stop_on_platform_is_a_long_quiet_whole_weight_interval(speed):
    for seed in range(6):
        s = simulate_crossing(seed, 680.0, speed, kind="stop", stop_s=4.0)
        c = s.cows[0]
        assert c.kind == "stop"
        ((a, b),) = c.alone_full_s
        assert b - a > 4.0
        # the quietest 3 s inside the alone window is the cow standing on all four legs
        x = _window(s, a, b)
        w = int(3 * s.rate_hz)
        sds = [x[i:i + w].std() for i in range(0, x.size - w, 10)]
        i = int(np.argmin(sds))
        assert sds[i] < 0.02 * 680
        assert abs(x[10 * i:10 * i + w].mean() - 680.0) < 0.01 * 680


def test_backoff_steps_on_leaves_then_crosses():
    p = SimParams(p_missed_read=0.0, p_repeated_read=0.0)
    read_on_first_approach = 0
    for seed in range(8):
        s = simulate_crossing(seed, 640.0, 0.5, p, kind="backoff")
        c = s.cows[0]
        assert c.kind == "backoff"
        ((a, _),) = c.alone_full_s
        x = _window(s, c.t_on_s, a)
        t = s.t_s[_idx(s, c.t_on_s):_idx(s, a)]
        # she first loads the platform with her front legs, then it is empty again before she
        # crosses
        loaded = np.flatnonzero(x > 0.3 * 640)
        assert loaded.size > 0
        empty = np.flatnonzero(np.abs(x[loaded[0]:]) < 5.0) + loaded[0]
        assert empty.size > 0.5 * s.rate_hz
        t_back, t_again = t[empty[0]], t[empty[-1]]
        assert t_again < a
        assert x[empty[-1]:].max() > 0.3 * 640  # and loads it again to cross
        reads = np.array(c.tag_read_times_s)
        assert np.sum(reads > t_again) == 1  # read once as she crosses
        read_on_first_approach += int(np.sum(reads < t_back))
    # backing off after the tag passed the antenna gives a second read of the same cow
    assert 0 < read_on_first_approach < 8


def _brute_full_and_touching(g, warp, dt=1e-4):
    """Slow oracle: hoof by hoof on a fine grid, which stances stand on or off the platform."""
    from services.acquire.simulator import _IS_FRONT, _PHASES

    t = np.arange(warp.t[0], warp.t[-1], dt)
    tau = warp(t)
    on_any = np.zeros(t.size, dtype=bool)
    off_any = np.zeros(t.size, dtype=bool)
    for j in range(4):
        ph = _PHASES[j] + g.phi0
        k = np.floor(tau / g.period - ph)
        stance = tau - g.period * (k + ph) < g.beta * g.period
        hoof_x = g.v * g.period * (k + ph + g.beta / 2) - (0.0 if _IS_FRONT[j] else g.spacing)
        on = (hoof_x >= 0) & (hoof_x <= 2.3)
        on_any |= stance & on
        off_any |= stance & ~on
    return t, on_any & ~off_any, on_any


def _runs(t, mask):
    d = np.diff(mask.astype(np.int8), prepend=0, append=0)
    return list(zip(t[np.flatnonzero(d == 1)], t[np.flatnonzero(d == -1) - 1], strict=True))


@pytest.mark.parametrize("speed", [0.2, 0.5, 1.0])
@pytest.mark.parametrize("kind", ["single", "stop", "backoff"])
def test_exact_intervals_match_a_hoof_by_hoof_oracle(speed, kind):
    from services.acquire import simulator as sim

    p = SimParams()
    for seed in range(3):
        rng = np.random.default_rng(seed)
        g = sim._sample_gait(650.0, speed, p, rng)
        if kind == "stop":
            warp = sim._stop_warp(g, 3.0, rng)
        elif kind == "backoff":
            warp = sim._backoff_warp(g, p, rng)
        else:
            warp = sim._plain_warp(g)
        t, full, touching = _brute_full_and_touching(g, warp)
        exact_full = warp.preimage(*g.full)
        exact_touch = warp.preimage(*g.touching)
        for exact, brute in ((exact_full, _runs(t, full)), (exact_touch, _runs(t, touching))):
            assert len(exact) == len(brute)
            np.testing.assert_allclose(np.ravel(exact), np.ravel(brute), atol=2e-4)


# ------------------------------------------------------------------ traffic and truth


def test_at_most_two_cows_touch_the_platform(crowd):
    events = sorted([(c.t_on_s, 1) for c in crowd.cows] + [(c.t_off_s, -1) for c in crowd.cows])
    on, most = 0, 0
    for _, d in events:
        on += d
        most = max(most, on)
    assert most == 2
    for i, c in enumerate(crowd.cows[:-2]):
        assert crowd.cows[i + 2].t_on_s > c.t_off_s


def test_alone_intervals_are_alone_and_inside_the_crossing(crowd):
    cows = crowd.cows
    for i, c in enumerate(cows):
        for a, b in c.alone_full_s:
            assert c.t_on_s < a < b < c.t_off_s
            for o in cows[max(i - 2, 0):i + 3]:
                if o is not c:
                    assert b <= o.t_on_s or a >= o.t_off_s


def test_alone_signal_matches_weight_and_empty_gaps_read_zero(crowd):
    errs = []
    for c in crowd.cows:
        for a, b in c.alone_full_s:
            if b - a > 1.0:
                errs.append(_window(crowd, a, b).mean() / c.weight_kg - 1)
    assert len(errs) > 50
    assert np.median(np.abs(errs)) < 0.02
    assert np.max(np.abs(errs)) < 0.12
    # default drift is 0.5 kg/h over this ~11 h session
    assert np.abs(crowd.force_kg[_empty_mask(crowd)]).max() < 10.0


def test_all_four_crowded_sequences_occur_and_match_the_truth(crowd):
    by_tag_order = list(crowd.cows)
    seen = collections.Counter()
    for lead, foll in zip(by_tag_order, by_tag_order[1:], strict=False):
        seq = foll.sequence
        if seq is None:
            continue
        if lead.kind == "unweighable":
            # the follower tailgated her: she stepped on before the leader had her whole weight on
            assert seq.startswith("1-1+1-2+1")
            continue
        assert seq in CROWDED_SEQUENCES
        seen[seq] += 1
        lead_end = lead.alone_full_s[-1][1]
        assert foll.t_on_s < lead.t_off_s  # stepped on before the leader left
        if seq.startswith("2-2+1"):
            # she stepped on while the leader was alone on four legs: that ended the leader's window
            assert foll.t_on_s == pytest.approx(lead_end)
        else:
            assert foll.t_on_s > lead_end
        if not foll.alone_full_s:
            continue  # the next cow tailgated her
        foll_start = foll.alone_full_s[0][0]
        if seq.endswith("1+2-2"):
            # she carried her whole weight before the leader left: her window starts at the exit
            assert foll_start == pytest.approx(lead.t_off_s)
        else:
            assert foll_start > lead.t_off_s
    assert set(seen) == set(CROWDED_SEQUENCES), seen
    assert min(seen.values()) >= 10


def test_crowding_occurs_at_the_configured_rate():
    for p_c in (0.0, 0.5):
        s = simulate_session(5, n_cows=240, params=SimParams(p_crowded=p_c, p_unweighable=0.0))
        followers = sum(c.sequence is not None for c in s.cows)
        if p_c == 0.0:
            assert followers == 0
            assert all(a.t_off_s < b.t_on_s for a, b in zip(s.cows, s.cows[1:], strict=False))
        else:
            # not the first of each group, and not after a stop/backoff or infeasible placements
            assert 0.3 * 240 < followers < 0.5 * 240


def test_unweighable_pairs_have_no_alone_time(crowd):
    unweighable = [c for c in crowd.cows if c.kind == "unweighable"]
    assert len(unweighable) >= 10
    assert all(c.alone_full_s == () for c in unweighable)
    assert all(c.alone_full_s for c in crowd.cows if c.kind != "unweighable")
    cows = list(crowd.cows)
    for i, c in enumerate(cows[:-1]):
        if c.kind == "unweighable":
            # she was never alone because the next cow tailgated her onto the platform
            assert cows[i + 1].t_on_s < c.t_off_s


def test_first_and_last_hoof_times_match_the_signal():
    p = SimParams(noise_kg=0.0, drift_kg_per_h=0.0)
    s = simulate_session(6, n_cows=12, params=p)
    for c in s.cows:
        if c.sequence is not None:
            continue  # stepped on while the leader was still on the platform
        i_on = _idx(s, c.t_on_s)
        assert np.abs(s.force_kg[i_on - 20:i_on]).max() < 0.5  # empty but for a ringing tail
        assert np.abs(s.force_kg[i_on:i_on + 30]).max() > 5.0
    last = s.cows[-1]
    i_off = _idx(s, last.t_off_s)
    assert np.abs(s.force_kg[i_off - 30:i_off]).max() > 5.0
    assert np.abs(s.force_kg[i_off + 100:]).max() < 0.5  # only the ringing tail, decayed in 1 s


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31),
    p_crowded=st.floats(0.0, 0.9),
    p_unweighable=st.floats(0.0, 0.1),
    p_stop=st.floats(0.0, 0.3),
    p_backoff=st.floats(0.0, 0.3),
    rate_hz=st.sampled_from([50.0, 100.0, 200.0]),
)
def test_truth_invariants_hold_for_any_traffic(seed, p_crowded, p_unweighable, p_stop, p_backoff,
                                               rate_hz):
    p = SimParams(p_crowded=p_crowded, p_unweighable=p_unweighable, p_stop=p_stop,
                  p_backoff=p_backoff, rate_hz=rate_hz, group_size=8, group_interval_s=120.0)
    s = simulate_session(seed, n_cows=20, params=p)
    cows = s.cows
    assert np.all(np.isfinite(s.force_kg))
    for i, c in enumerate(cows):
        assert c.kind in {"single", "crowded", "unweighable", "stop", "backoff"}
        assert (c.kind == "unweighable") == (c.alone_full_s == ())
        assert c.t_on_s < c.t_off_s
        ivs = [x for iv in c.alone_full_s for x in iv]
        assert ivs == sorted(ivs)
        for a, b in c.alone_full_s:
            assert c.t_on_s < a < b < c.t_off_s
        if i + 2 < len(cows):
            assert cows[i + 2].t_on_s > c.t_off_s  # never three cows
        if i + 1 < len(cows):
            nxt = cows[i + 1]
            assert nxt.t_on_s > c.t_on_s
            for a, b in c.alone_full_s:
                assert b <= nxt.t_on_s or a >= c.t_off_s
        for t in c.tag_read_times_s:
            assert c.t_on_s < t < c.t_off_s + 3.0


def test_kinds_reflect_the_truth(crowd):
    kinds = collections.Counter(c.kind for c in crowd.cows)
    assert set(kinds) == {"single", "crowded", "unweighable", "stop", "backoff"}
    cows = list(crowd.cows)
    for i, c in enumerate(cows):
        near = cows[max(i - 1, 0):i] + cows[i + 1:i + 2]
        shared = any(o.t_on_s < c.t_off_s and c.t_on_s < o.t_off_s for o in near)
        if c.kind == "single":
            assert not shared
        if c.kind == "crowded":
            assert shared


def test_missed_and_repeated_reads_at_configured_rates():
    p = SimParams(p_missed_read=0.2, p_repeated_read=0.3, p_backoff=0.0)
    s = simulate_session(21, n_cows=600, params=p)
    n = np.array([len(c.tag_read_times_s) for c in s.cows])
    missed = np.mean(n == 0)
    repeated = np.mean(n >= 2)
    assert abs(missed - 0.2) < 4 * np.sqrt(0.2 * 0.8 / 600)
    exp_rep = 0.8 * 0.3  # a missed read is not repeated
    assert abs(repeated - exp_rep) < 4 * np.sqrt(exp_rep * (1 - exp_rep) / 600)
    for c in s.cows:
        r = np.array(c.tag_read_times_s)
        if r.size:
            # read while she is on the platform, roughly when her front legs are on
            assert c.t_on_s < r[0] < c.t_off_s
            assert r[0] < c.alone_full_s[0][1] if c.alone_full_s else True
        if r.size > 1:
            d = np.diff(r)
            assert np.all((d >= 0.1) & (d <= 1.0))


def test_no_misses_no_repeats_gives_one_read_per_cow():
    p = SimParams(p_missed_read=0.0, p_repeated_read=0.0, p_backoff=0.0)
    s = simulate_session(8, n_cows=24, params=p)
    assert all(len(c.tag_read_times_s) == 1 for c in s.cows)
    assert len(s.tag_ids) == 24


def test_day_long_session_has_the_expected_shape():
    p = SimParams(group_size=12, group_interval_s=600.0)
    s = simulate_session(1, n_cows=144, params=p)  # 12 groups, about 2 h
    assert s.force_kg.size / s.rate_hz == pytest.approx(11 * 600 + 5, rel=0.05)
    starts = [s.cows[i].t_on_s for i in range(0, 144, 12)]
    assert np.all(np.diff(starts) >= 600.0)


# ------------------------------------------------------------------ validation and purity


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("rate_hz", 0.0, "rate_hz must be > 0"),
        ("p_crowded", 1.5, r"p_crowded must be in \[0, 1\]"),
        ("ringing_hz", 60.0, "Nyquist"),
        ("ringing_damping", 1.0, "ringing_damping"),
        ("leg_spacing_m", 2.4, "no cow fits"),
        ("speed_min_m_s", 2.0, "speed_min_m_s .* must be <= speed_max_m_s"),
        ("duty_min", 0.4, "duty_min"),
        ("noise_kg", -1.0, "noise_kg must be >= 0"),
        ("noise_kg", float("nan"), "noise_kg must be a finite number"),
        ("group_size", 0, "group_size"),
        ("antenna_x_m", 3.0, "antenna_x_m"),
        ("shape_q_per_m_s", 5.0, "shape factor"),
    ],
)
def test_params_are_validated(field, value, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(SimParams(), **{field: value})


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="n_cows"):
        simulate_session(0, n_cows=0)
    with pytest.raises(ValueError, match="weight_kg"):
        simulate_crossing(0, -5.0, 0.5)
    with pytest.raises(ValueError, match="speed_m_s"):
        simulate_crossing(0, 600.0, 0.0)
    with pytest.raises(ValueError, match="kind"):
        simulate_crossing(0, 600.0, 0.5, kind="crowded")
    with pytest.raises(ValueError, match="herd"):
        simulate_session(0, herd=[])


def test_core_imports_without_io_libraries():
    code = (
        "import sys\n"
        "for m in ('zenoh', 'mcap', 'rerun', 'serial'):\n"
        "    sys.modules[m] = None\n"
        "import services.acquire.simulator as s\n"
        "s.simulate_crossing(0, 600.0, 0.5)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
