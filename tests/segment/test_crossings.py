"""Behaviour of the streaming chapter-5 segmenter on synthetic passes with known truth."""

import json
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.segment.crossings import (
    LEARNED_STATE_VERSION,
    Segmenter,
    SegmenterParams,
    Subsection,
    WholeCowCost,
    check_learned_state,
)

T0 = 1_700_000_000 * 10**9
PLATFORM_M, SPACING_M, FRONT = 2.3, 1.4, 0.55


def _on(x):
    """Share of a leg pair's load on the platform at hoof position x (m), 8 cm ramps."""
    return np.clip(x / 0.08, 0, 1) * np.clip((PLATFORM_M - x) / 0.08, 0, 1)


class Scene:
    """Cows moving along piecewise-linear paths; the force, the tags and the truth."""

    def __init__(self, duration_s, rate_hz=100.0, seed=0, noise_kg=1.0, gait=0.05):
        self.rate = rate_hz
        self.t = np.arange(int(duration_s * rate_hz)) / rate_hz
        self.rng = np.random.default_rng(seed)
        self.noise, self.gait = noise_kg, gait
        self.cows = []  # (tag, kg, front_share_on, hind_share_on)
        self.tags = []  # (t_s, tag)

    def add(self, tag, kg, knots, read_after_s=0.8, read=True):
        """knots: [(t_s, front hoof position m), ...]; position is interpolated."""
        ts, xs = zip(*knots, strict=True)
        x = np.interp(self.t, ts, xs, left=xs[0], right=xs[-1])
        front, hind = _on(x), _on(x - SPACING_M)
        self.cows.append((tag, kg, front, hind))
        if read:
            first_on = self.t[np.argmax(front > 0)]
            self.tags.append((first_on + read_after_s, tag))
        return self

    def walk(self, tag, kg, t_on, v, **kw):
        end = t_on + (PLATFORM_M + SPACING_M + 0.5) / v
        return self.add(tag, kg, [(t_on, 0.0), (end, v * (end - t_on))], **kw)

    def force(self):
        f = np.zeros_like(self.t)
        for _, kg, front, hind in self.cows:
            f += kg * (FRONT * front + (1 - FRONT) * hind)
        phase = self.rng.uniform(0, 2 * np.pi)
        f *= 1 + self.gait * np.sin(2 * np.pi * 1.6 * self.t + phase)
        return f + self.rng.normal(0, self.noise, f.size)

    def alone(self, i):
        _, _, front, hind = self.cows[i]
        others = sum(c[2] + c[3] for n, c in enumerate(self.cows) if n != i)
        return (front == 1) & (hind == 1) & (np.asarray(others) == 0)

    def t_ns(self):
        return T0 + np.round(self.t * 1e9).astype(np.int64)

    def tag_ns(self):
        return [(T0 + int(round(t * 1e9)), tag) for t, tag in self.tags]


def run(scene, force=None, refs=None, params=None, t_ns=None):
    refs = refs if refs is not None else {c[0]: c[1] for c in scene.cows}
    params = params or SegmenterParams(rate_hz=scene.rate)
    seg = Segmenter(params, lambda tag: refs.get(tag))
    out = []
    for t, tag in scene.tag_ns():
        out += seg.add_tag(t, tag)
    out += seg.add_samples(scene.t_ns() if t_ns is None else t_ns,
                           scene.force() if force is None else force)
    out += seg.flush()
    return out, seg


def inside(c, mask):
    return c.end > c.start and bool(mask[c.start : c.end].all())


@pytest.mark.parametrize("rate", [50.0, 100.0, 200.0])
def test_single_cow_interval_inside_alone_and_weight(rate):
    sc = Scene(14, rate_hz=rate, seed=1).walk("A", 620.0, 3.0, 0.4)
    out, _ = run(sc)
    assert len(out) == 1
    c = out[0]
    assert (c.tag, c.tag_source, c.status, c.crowded) == ("A", "read", "ok", False)
    assert inside(c, sc.alone(0))
    assert (c.end - c.start) / rate >= 0.6 * sc.alone(0).sum() / rate
    assert abs(c.samples_kg.mean() - 620.0) < 0.02 * 620.0
    assert c.samples_kg.size == c.end - c.start and c.rate_hz == rate
    assert "2" in c.stages
    assert c.t_start_ns == T0 + round(c.start / rate * 1e9)


@pytest.mark.parametrize("search", ["dft", "meanshift"])
def test_crowded_pair_each_cow_gets_her_own_plateau(search):
    sc = Scene(20, seed=2)
    sc.walk("A", 600.0, 2.0, 0.45)
    # B steps on while A's hind legs are still on: "2" - "1" - "1+1" - "1" - "2"
    t_b = 2.0 + (PLATFORM_M + 0.3) / 0.45
    sc.walk("B", 640.0, t_b, 0.45)
    out, _ = run(sc, params=SegmenterParams(search=search))
    assert [c.tag for c in out] == ["A", "B"]
    for i, c in enumerate(out):
        assert c.status == "ok", c.reason
        assert inside(c, sc.alone(i)), (c.start, c.end)
        assert c.crowded
    assert "1+1" in out[0].stages + out[1].stages


def test_late_read_of_next_cow_does_not_give_her_overlap_to_the_first():
    # equal weights: the "1+1" stage (A's hind + B's front) weighs like A and lies before
    # B's late read; the thesis' rightmost rule alone would pick it for A
    sc = Scene(30, seed=16)
    sc.walk("A", 620.0, 2.0, 0.35, read_after_s=0.5)
    sc.walk("B", 620.0, 2.0 + (PLATFORM_M + 0.3) / 0.35, 0.35, read_after_s=2.5)
    out, _ = run(sc)
    assert [c.tag for c in out] == ["A", "B"]
    for i, c in enumerate(out):
        assert c.status == "ok" and inside(c, sc.alone(i)), (i, c.reason)
    # the step-on cut is what saves A: with it disabled, A's interval leaves her alone stage
    out, _ = run(sc, params=SegmenterParams(step_on_rel=0.99))
    assert not inside(out[0], sc.alone(0))


def test_crowded_cow_without_reference_is_not_guessed():
    sc = Scene(20, seed=17)
    sc.walk("A", 600.0, 2.0, 0.45)
    sc.walk("B", 680.0, 2.0 + (PLATFORM_M + 0.3) / 0.45, 0.45)
    out, _ = run(sc, refs={"A": 600.0})
    assert out[0].status == "ok" and inside(out[0], sc.alone(0))
    assert out[1].tag == "B" and out[1].status == "unweighable"
    assert "no reference" in out[1].reason and out[1].samples_kg.size == 0


def test_two_cows_never_alone_are_unweighable_not_invented():
    sc = Scene(16, seed=3)
    sc.walk("A", 600.0, 2.0, 0.5)
    # B's front hooves come on before A's hind hooves: A is never alone with four legs
    sc.walk("B", 700.0, 2.0 + (SPACING_M - 0.2) / 0.5, 0.5)
    out, _ = run(sc)
    a = [c for c in out if c.tag == "A"]
    assert len(a) == 1 and a[0].status == "unweighable"
    assert a[0].start == a[0].end and a[0].samples_kg.size == 0
    assert "600" in a[0].reason


def test_missed_read_still_finds_crossing_without_tag():
    sc = Scene(14, seed=4).walk("A", 620.0, 3.0, 0.4, read=False)
    out, _ = run(sc)
    assert len(out) == 1
    c = out[0]
    assert c.tag is None and c.tag_source == "none" and "no tag" in c.reason
    assert c.status == "ok" and inside(c, sc.alone(0))


def test_repeated_reads_give_one_crossing():
    sc = Scene(14, seed=5).walk("A", 620.0, 3.0, 0.4)
    sc.tags += [(sc.tags[0][0] + 0.3, "A"), (sc.tags[0][0] + 0.9, "A")]
    out, _ = run(sc)
    assert len(out) == 1 and out[0].tag == "A" and out[0].status == "ok"


def test_cow_standing_still_is_long_and_keeps_the_plateau():
    sc = Scene(30, seed=6)
    # walks on, stands 10 s with all four legs on, walks off
    sc.add("A", 650.0, [(2.0, 0.0), (6.0, 1.8), (16.0, 1.8), (20.0, 3.8), (22.0, 4.5)])
    out, _ = run(sc)
    assert len(out) == 1
    c = out[0]
    assert c.status == "long" and inside(c, sc.alone(0))
    assert (c.end - c.start) / sc.rate > 8.0


def test_cow_standing_still_in_a_crowd_is_long_and_inside():
    sc = Scene(40, seed=18)
    sc.walk("A", 600.0, 2.0, 0.45)
    t_b = 2.0 + (PLATFORM_M + 0.3) / 0.45  # B follows onto A's hind legs, then stands 9 s
    sc.add("B", 650.0, [(t_b, 0.0), (t_b + 4.0, 1.8), (t_b + 13.0, 1.8), (t_b + 17.0, 3.8),
                        (t_b + 19.0, 4.5)])
    out, _ = run(sc)
    assert [(c.tag, c.status) for c in out] == [("A", "ok"), ("B", "long")]
    assert all(c.crowded and inside(c, sc.alone(i)) for i, c in enumerate(out))


def test_cow_backing_off_then_crossing():
    sc = Scene(30, seed=7)
    # front legs on to 0.6 m, backs off, waits, then walks over (tag read both times)
    sc.add("A", 610.0, [(2.0, -0.1), (4.0, 0.6), (6.0, -0.4), (10.0, -0.4), (20.0, 4.2)],
           read_after_s=1.0)
    sc.tags.append((12.0, "A"))
    out, _ = run(sc)
    assert [c.tag for c in out] == ["A", "A"]
    assert out[0].status == "unweighable" and out[0].samples_kg.size == 0
    assert out[1].status == "ok" and inside(out[1], sc.alone(0))


def test_no_reference_weight_uses_plateau_statistics():
    sc = Scene(14, seed=8).walk("NEW", 580.0, 3.0, 0.4)
    out, _ = run(sc, refs={})
    c = out[0]
    assert c.status == "ok" and inside(c, sc.alone(0)) and "no reference" in c.reason
    assert abs(c.samples_kg.mean() - 580.0) < 0.02 * 580.0


def test_reference_mismatch_is_not_weighed():
    # the tag says a 900 kg cow, the platform carried a 600 kg one: never a wrong-cow weight
    sc = Scene(14, seed=9).walk("A", 600.0, 3.0, 0.4)
    out, _ = run(sc, refs={"A": 900.0})
    assert out[0].status == "unweighable" and "900" in out[0].reason


def test_zero_drift_is_tracked_while_empty():
    sc = Scene(120, seed=10)
    for k, t_on in enumerate([5.0, 40.0, 80.0]):
        sc.walk(f"C{k}", 600.0 + 20 * k, t_on, 0.5)
    f = sc.force() + 40.0 * sc.t / sc.t[-1]  # 40 kg of zero drift over the session
    out, _ = run(sc, force=f)
    assert len(out) == 3
    for k, c in enumerate(out):
        assert c.status == "ok" and inside(c, sc.alone(k))
        assert abs(c.samples_kg.mean() - (600.0 + 20 * k)) < 8.0


def test_the_zero_starts_at_the_steady_level_the_recording_begins_with():
    # an indicator not zeroed, or a platform's dead weight: 300 kg from the first sample
    sc = Scene(120, seed=12)
    for k, t_on in enumerate([5.0, 40.0, 80.0]):
        sc.walk(f"C{k}", 600.0 + 20 * k, t_on, 0.5)
    f = sc.force() + 300.0
    out, _ = run(sc, force=f)
    assert len(out) == 3
    for k, c in enumerate(out):
        assert c.status == "ok" and inside(c, sc.alone(k))
        assert abs(c.samples_kg.mean() - (600.0 + 20 * k)) < 8.0
    # the first second is waited for, so a stream of short batches gives the same
    chunked = _run_chunked(sc, f, list(range(7, f.size, 7)), [0.5])
    assert [_key(c) for c in chunked] == [_key(c) for c in out]
    # starting from 0 kg, the platform looks occupied for good: no cow is weighed right (one
    # was weighed on a pair of legs plus the offset)
    old, _ = run(sc, force=f, params=SegmenterParams(rate_hz=sc.rate, start_zero_s=0.0))
    kg = {f"C{k}": 600.0 + 20 * k for k in range(3)}
    assert not any(c.status == "ok" and abs(c.samples_kg.mean() - kg[c.tag]) < 8.0 for c in old)


def test_a_cow_standing_still_at_the_start_is_forgotten_as_zero_after_she_leaves():
    sc = Scene(90, seed=13, gait=0.0)
    sc.add("S", 640.0, [(0.0, 1.8), (4.0, 1.8), (9.0, 4.3)], read=False)  # steady, then off
    sc.walk("C0", 600.0, 20.0, 0.5)
    sc.walk("C1", 660.0, 50.0, 0.5)
    out, _ = run(sc)
    weighed = {c.tag: c for c in out if c.status == "ok"}
    assert set(weighed) == {"C0", "C1"}
    for k, tag in enumerate(("C0", "C1")):
        assert inside(weighed[tag], sc.alone(k + 1))
        assert abs(weighed[tag].samples_kg.mean() - sc.cows[k + 1][1]) < 8.0


def test_gap_in_timestamps_closes_section_and_is_counted():
    sc = Scene(40, seed=11)
    sc.walk("A", 600.0, 3.0, 0.4)
    sc.walk("B", 650.0, 20.0, 0.4)
    t_ns = sc.t_ns().copy()
    alone_a = np.flatnonzero(sc.alone(0))
    mid = alone_a[alone_a.size // 2]
    t_ns[mid:] += 3 * 10**9  # the link dropped for 3 s in the middle of A's plateau
    sc.tags = [(t + (3.0 if t > sc.t[mid] else 0.0), tag) for t, tag in sc.tags]
    out, seg = run(sc, t_ns=t_ns)
    assert seg.n_gaps == 1
    for c in out:
        assert not (c.start < mid <= c.end - 1), "an interval spans the gap"
    b = [c for c in out if c.tag == "B"]
    assert len(b) == 1 and b[0].status == "ok" and inside(b[0], sc.alone(1))


def test_nonfinite_samples_are_counted_and_never_propagate():
    sc = Scene(30, seed=12)
    sc.walk("A", 600.0, 3.0, 0.4)
    sc.walk("B", 650.0, 16.0, 0.4)
    f = sc.force()
    f[100] = np.nan
    f[np.flatnonzero(sc.alone(0))[10]] = np.inf
    out, seg = run(sc, force=f)
    assert seg.n_nonfinite == 2
    assert all(np.isfinite(c.samples_kg).all() for c in out)
    b = [c for c in out if c.tag == "B"]
    assert b and b[0].status == "ok" and inside(b[0], sc.alone(1))
    _, filt, det = seg.drain_trace()
    assert filt.size > 0 and det.size == filt.size


def _session(seed):
    sc = Scene(60, seed=seed)
    rng = np.random.default_rng(seed)
    t = 2.0
    for k in range(5):
        v = rng.uniform(0.35, 0.8)
        sc.walk(f"C{k}", rng.uniform(500, 750), t, v, read_after_s=rng.uniform(0.3, 1.2))
        # sometimes crowd the next cow onto this one's hind legs
        t += (PLATFORM_M + (0.3 if rng.random() < 0.5 else 2.0)) / v
    return sc


def _run_chunked(sc, f, cuts, lags, params=None, t=None):
    refs = {c[0]: c[1] for c in sc.cows}
    seg = Segmenter(params or SegmenterParams(rate_hz=sc.rate), refs.get)
    t = sc.t_ns() if t is None else t
    pending = sorted(sc.tag_ns())
    out = []
    if not lags:  # every tag before any sample (allowed: tags may come early)
        for p in pending:
            out += seg.add_tag(*p)
        pending = []
    bounds = [0, *sorted(cuts), t.size]
    for n, (a, b) in enumerate(zip(bounds, bounds[1:], strict=False)):
        if b > a and lags:
            # tags due by this chunk's end arrive before it: a tag is then never later than
            # tag_lateness_s (lag <= 1.95 s) behind the newest sample, and up to 1.5 s early
            due = t[b - 1] - int(lags[n % len(lags)] * 1e9)
            ready = [p for p in pending if p[0] <= due]
            for p in ready:
                pending.remove(p)
                out += seg.add_tag(*p)
        out += seg.add_samples(t[a:b], f[a:b])
    for p in pending:
        out += seg.add_tag(*p)
    return out + seg.flush()


def _key(c):
    return (c.index, c.tag, c.tag_source, c.t_on_ns, c.t_off_ns, c.start, c.end, c.stages,
            c.crowded, c.status, c.reason, c.samples_kg.tobytes())


_SC = _session(13)
_F = _SC.force()
_WHOLE = [_key(c) for c in _run_chunked(_SC, _F, [], [])]


def test_session_fixture_is_meaningful():
    # the invariance test below is only worth something if the session has crossings
    assert len(_WHOLE) == 5 and sum(k[9] == "ok" for k in _WHOLE) >= 3


@settings(max_examples=15, deadline=None)
@given(cuts=st.lists(st.integers(0, _F.size), max_size=40),
       lags=st.lists(st.floats(-1.5, 1.95), min_size=1, max_size=5))
def test_chunking_and_tag_arrival_do_not_change_results(cuts, lags):
    assert [_key(c) for c in _run_chunked(_SC, _F, cuts, lags)] == _WHOLE


def _holed(sc, f):
    """``sc``'s samples with holes: missing samples, NaN runs, both, and one 0.3 s gap."""
    t, f = sc.t_ns(), f.copy()
    f[[300, 301, 302, 1500, 2700, 2701, 2702, 2703]] = np.nan
    f[4000:4012] = np.nan  # longer than max_bridge_s: stays a gap
    keep = np.ones(t.size, bool)
    keep[[900, 901, 902, 903, 904, 2704, 2705, 3300]] = False  # missing (2704: after NaN)
    keep[5000:5030] = False  # a 0.3 s hole
    return t[keep], f[keep]


_HT, _HF = _holed(_SC, _F)
_HOLED = [_key(c) for c in _run_chunked(_SC, _HF, [], [], t=_HT)]


@settings(max_examples=15, deadline=None)
@given(cuts=st.lists(st.integers(0, _HF.size), max_size=40),
       lags=st.lists(st.floats(-1.5, 1.95), min_size=1, max_size=5))
def test_bridged_holes_do_not_depend_on_chunking(cuts, lags):
    assert [_key(c) for c in _run_chunked(_SC, _HF, cuts, lags, t=_HT)] == _HOLED


def test_bridged_holes_cut_at_every_edge_give_the_same_crossings():
    # a cut inside a NaN run or at a missing stretch's edge (batches of one sample there)
    edges = np.flatnonzero(~np.isfinite(_HF) | (np.diff(_HT, append=_HT[-1] + 10**7) > 2 * 10**7))
    cuts = sorted({int(k) + d for k in edges for d in (-1, 0, 1, 2) if 0 < k + d < _HF.size})
    assert [_key(c) for c in _run_chunked(_SC, _HF, cuts, [0.5], t=_HT)] == _HOLED
    assert sum(k[9] == "ok" for k in _HOLED) >= 3


def test_short_holes_are_bridged_so_the_cow_is_still_weighed():
    """A dropped frame or two, or a short NaN burst, inside a cow's plateau: still weighed."""
    sc = Scene(40, seed=11)
    sc.walk("A", 600.0, 3.0, 0.4)
    sc.walk("B", 650.0, 20.0, 0.4)
    f, t = sc.force(), sc.t_ns()
    clean, _ = run(sc, force=f)
    mid_a = np.flatnonzero(sc.alone(0))[sc.alone(0).sum() // 2]
    mid_b = np.flatnonzero(sc.alone(1))[sc.alone(1).sum() // 2]
    holed = f.copy()
    holed[mid_b : mid_b + 6] = np.nan
    keep = np.ones(t.size, bool)
    keep[mid_a : mid_a + 8] = False
    out, seg = run(sc, force=holed[keep], t_ns=t[keep])
    assert (seg.n_gaps, seg.n_nonfinite, seg.n_bridged) == (0, 6, 14)
    assert [(c.tag, c.status) for c in out] == [(c.tag, c.status) for c in clean]
    for c, c0 in zip(out, clean, strict=True):
        if c.status == "ok":
            assert np.isfinite(c.samples_kg).all()
            assert abs(c.samples_kg.mean() - c0.samples_kg.mean()) < 0.01 * c0.samples_kg.mean()
    assert {c.tag for c in out if c.status == "ok"} == {"A", "B"}
    # without bridging each hole ends the section: neither cow is weighed
    off = SegmenterParams(rate_hz=sc.rate, max_bridge_s=0.0)
    out0, seg0 = run(sc, force=holed[keep], t_ns=t[keep], params=off)
    assert seg0.n_bridged == 0 and not [c for c in out0 if c.status == "ok"]


def test_a_hole_longer_than_max_bridge_is_a_gap_and_a_trailing_one_is_not_filled():
    sc = Scene(40, seed=11)
    sc.walk("A", 600.0, 3.0, 0.4)
    f, t = sc.force(), sc.t_ns()
    mid = np.flatnonzero(sc.alone(0))[sc.alone(0).sum() // 2]
    keep = np.ones(t.size, bool)
    keep[mid : mid + 11] = False  # 0.12 s > max_bridge_s
    f[-3:] = np.nan  # the input ends in a hole: nothing after it to bridge to
    out, seg = run(sc, force=f[keep], t_ns=t[keep])
    assert (seg.n_gaps, seg.n_bridged, seg.n_nonfinite) == (1, 0, 3)
    t_hole = t[mid]
    assert all(not (c.t_start_ns < t_hole < c.t_end_ns) for c in out)


def test_simulator_session_chunk_invariance_and_quality():
    from services.acquire import simulator as sim
    s = sim.simulate_session(5, n_cows=6)
    refs = {c.tag: c.weight_kg for c in s.cows}
    t = s.t_ns
    tags = [(s.t0_ns + int(round(x * 1e9)), tag) for x, tag in zip(s.tag_t_s, s.tag_ids,
                                                                   strict=True)]

    def go(cuts):
        seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz), refs.get)
        out = []
        for tt, tag in tags:
            out += seg.add_tag(tt, tag)
        for a, b in zip([0, *cuts], [*cuts, t.size], strict=False):
            out += seg.add_samples(t[a:b], s.force_kg[a:b])
        return out + seg.flush()

    whole = go([])
    rng = np.random.default_rng(0)
    assert [_key(c) for c in go(sorted(rng.integers(0, t.size, 25).tolist()))] == [
        _key(c) for c in whole]
    assert whole


def test_detector_on_demand_gives_the_crossings_of_the_full_trace(monkeypatch):
    """Without the trace the detector jumps over the empty platform: the same values, so the same crossings."""
    from services.acquire import simulator as sim
    from services.segment import detector

    rate, rng = 100.0, np.random.default_rng(3)
    force, tags, off = [], [], 0
    for k in range(3):  # three milkings with a minute of empty platform between them
        s = sim.simulate_session(40 + k, n_cows=5)
        gap = rng.normal(0.0, 0.3, int(60 * rate))
        force += [gap, s.force_kg]
        off += gap.size
        tags += [(T0 + int(round((off / rate + x) * 1e9)), tag) for x, tag in zip(s.tag_t_s, s.tag_ids,
                                                                               strict=True)]
        off += s.force_kg.size
    f = np.concatenate(force)
    t = T0 + np.round(np.arange(f.size) * 1e7).astype(np.int64)
    jumps = []
    real_jump = detector.SlidingDftMagnitude.jump
    monkeypatch.setattr(detector.SlidingDftMagnitude, "jump",
                        lambda self, count: (jumps.append(count), real_jump(self, count))[1])

    def go(trace, cuts):
        seg = Segmenter(SegmenterParams(rate_hz=rate, trace_max_s=1e6), lambda tag: 650.0, trace=trace)
        out = [c for tt, tag in tags for c in seg.add_tag(tt, tag)]
        for a, b in zip([0, *cuts], [*cuts, t.size], strict=False):
            out += seg.add_samples(t[a:b], f[a:b])
        return [_key(c) for c in out + seg.flush()], seg

    full, seq = go(True, [])
    assert not jumps and len(full) >= 12
    on_demand, lazy = go(False, sorted(rng.integers(0, t.size, 30).tolist()))
    assert jumps, "the detector never skipped the empty platform"
    assert on_demand == full
    # any stretch asked for afterwards has exactly the values the detector gave in sequence
    _, _, d_seq = seq.drain_trace()
    j0 = seq._n - d_seq.size  # the trace's first aligned sample
    for lo in sorted(rng.integers(lazy._base + 600, lazy._n - 2000, 25).tolist()):
        hi = lo + int(rng.integers(1, 1500))
        lazy._detect(lo, hi)
        got = lazy._d[lo - lazy._base : hi - lazy._base]
        assert np.array_equal(got, d_seq[lo - j0 : hi - j0], equal_nan=True), (lo, hi)


def test_memory_is_bounded_on_a_long_stream():
    sc = Scene(1200, seed=14)
    for k in range(40):
        sc.walk(f"C{k}", 600.0, 5.0 + 29.0 * k, 0.5)
    refs = {c[0]: c[1] for c in sc.cows}
    seg = Segmenter(SegmenterParams(rate_hz=sc.rate), refs.get)
    t, f = sc.t_ns(), sc.force()
    tags = sorted(sc.tag_ns())
    out, most = [], 0
    for a in range(0, t.size, 500):
        while tags and tags[0][0] <= t[min(a + 499, t.size - 1)]:
            out += seg.add_tag(*tags.pop(0))
        out += seg.add_samples(t[a : a + 500], f[a : a + 500])
        most = max(most, len(seg._t))
        seg.drain_trace()
    out += seg.flush()
    assert len(out) == 40 and sum(c.status == "ok" for c in out) == 40
    assert most < 60 * sc.rate  # a minute of samples at most, not the 20-minute stream


def test_trace_and_transients_are_aligned_with_the_steps():
    sc = Scene(14, seed=15).walk("A", 620.0, 3.0, 0.4)
    out, seg = run(sc)
    t, filt, det = seg.drain_trace()
    assert t.size == filt.size == det.size and t.size > 0.9 * sc.t.size
    tr = (seg.drain_transients() - T0) / 1e9
    # hind-on and front-off of A bound her alone stretch; both are among the transients
    alone_t = sc.t[sc.alone(0)]
    for edge in (alone_t[0], alone_t[-1]):
        assert np.min(np.abs(tr - edge)) < 0.3
    assert seg.drain_transients().size == 0


def test_whole_cow_cost_rules():
    p = SegmenterParams()
    cost = WholeCowCost(p)
    good = Subsection(0, 150, "peak", "peak", 600.0, 20.0, 15, 135)
    assert cost.judge(good, 610.0)[0] and cost.judge(good, None)[0]
    assert not cost.judge(good, 700.0)[0]
    assert not cost.judge(Subsection(0, 90, "peak", "peak", 600.0, 20.0, 10, 80), 600.0)[0]
    assert not cost.judge(Subsection(0, 150, "gap", "peak", 600.0, 20.0, 15, 135), 600.0)[0]


@pytest.mark.parametrize("kw", [
    {"rate_hz": 0.0}, {"min_alone_s": -1.0}, {"detector_window_s": 2.0},
    {"filter_window_s": 0.6}, {"weight_tol_rel": 1.5}, {"section_timeout_s": 4.0},
    {"edge_guard_s": 0.6}, {"rate_hz": 2.0}, {"search": "pelt"},
    {"next_read_margin_rel": 1.5}, {"plateau_split_rel": 0.0}, {"slow_detector_s": 0.2},
    {"slow_detector_s": -1.0}, {"crowd_tol_rel": 0.0}, {"crowd_tol_rel": 1.5},
])
def test_invalid_params_raise(kw):
    with pytest.raises(ValueError):
        SegmenterParams(**kw)


def test_mismatched_arrays_raise():
    seg = Segmenter(SegmenterParams())
    with pytest.raises(ValueError):
        seg.add_samples(np.zeros(3, np.int64), np.zeros(2))


def test_unmarked_end_of_alone_stage_is_weighed_from_her_hind_on():
    # B's front legs come on just as A's leave (§5.2 case 3 with "1" of zero length,
    # Fig. 5.15) and B's front pair weighs like A's: "2" runs on into "1+1" with no
    # transient and no net rise, so only A's hind-on bounds her alone stage. Both tags are
    # read 2 s after the step-on, at one antenna past mid-platform (read phase 0.54: with
    # reads at the step-on, B's read would mark B's step-on instead).
    v = 0.35
    sc = Scene(30, seed=21)
    sc.walk("A", 620.0, 2.0, v, read_after_s=2.0)
    t_b = 2.0 + PLATFORM_M / v  # A's front hooves leave the platform
    sc.walk("B", 620.0, t_b, v, read_after_s=2.0)  # same weight: "1+1" = A's hind + A's front
    out, _ = run(sc)
    assert [c.tag for c in out] == ["A", "B"]
    a = out[0]
    assert a.status == "ok" and a.crowded, a.reason
    assert "hind-on" in a.reason
    assert inside(a, sc.alone(0)), (a.start, a.end)
    assert abs(a.samples_kg.mean() - 620.0) < 0.02 * 620.0
    # the kept stretch is the leftmost part of her alone stage, min_alone_s long less guards
    first = int(np.argmax(sc.alone(0)))
    assert a.start - first < 0.6 * sc.rate
    assert (a.end - a.start) / sc.rate == pytest.approx(0.8, abs=0.02)


def test_alone_stage_shorter_than_min_alone_is_not_weighed_from_her_hind_on():
    # as above, but B's front legs come on 0.5 s after A's hind legs: A is alone with four
    # legs for 0.5 s only, then "2+1", and the step-on of B is a rise that must cut her
    v = 0.35
    sc = Scene(30, seed=22)
    sc.walk("A", 620.0, 2.0, v, read_after_s=0.8)
    sc.walk("B", 620.0, 2.0 + SPACING_M / v + 0.5, v, read_after_s=2.0)
    out, _ = run(sc)
    assert out[0].tag == "A"
    assert out[0].status == "unweighable" or inside(out[0], sc.alone(0)), out[0].reason


def test_level_change_inside_a_plateau_is_not_weighed():
    # a 7 % step in the middle of her alone stage: under the transient prominence and the
    # merge threshold, so the detector sees one plateau; its mean would be 3.5 % off
    sc = Scene(14, seed=31).walk("A", 620.0, 3.0, 0.4)
    alone = sc.alone(0)
    idx = np.flatnonzero(alone)
    f = sc.force()
    f[(idx[0] + idx[-1]) // 2:] *= 1.07
    out, _ = run(sc, force=f)
    assert len(out) == 1 and out[0].status == "unweighable", out[0].reason
    assert "not one plateau" in out[0].reason and out[0].samples_kg.size == 0
    # the halves check is what refuses it: without it, a contaminated weight is published
    out, _ = run(sc, force=f, params=SegmenterParams(plateau_split_rel=1.0))
    assert out[0].status == "ok"
    assert abs(out[0].samples_kg.mean() - 620.0) > 0.02 * 620.0
    # and an unbroken plateau still passes it
    out, _ = run(sc)
    assert out[0].status == "ok" and inside(out[0], alone), out[0].reason


def test_interval_ending_close_to_the_next_read_is_not_weighed():
    # B is read only 0.2 s after she steps on, while A took 2.4 s from step-on to read:
    # A's stretch ends so close to B's read that B may already be on; refused, not guessed
    v = 0.45
    sc = Scene(20, seed=32)
    sc.walk("A", 600.0, 2.0, v, read_after_s=2.4)
    sc.walk("B", 640.0, 2.0 + (PLATFORM_M + 0.3) / v, v, read_after_s=0.2)
    out, _ = run(sc)
    assert out[0].tag == "A" and out[0].status == "unweighable", out[0].reason
    assert "next cow's read" in out[0].reason
    out, _ = run(sc, params=SegmenterParams(next_read_margin_rel=0.0))
    assert out[0].status == "ok" and inside(out[0], sc.alone(0))


@pytest.mark.parametrize("seed", [6, 14, 21, 35, 53, 57])
def test_missed_step_off_in_a_crowd_gives_no_contaminated_weight(seed):
    # development sessions of the simulator in which a slow cow's gradual step-off (or a
    # step-on hidden by it) was missed and the crowded rightmost-min_alone_s rule used to
    # weigh her on "1+1", 10-18 % off (segmenter of commit cda43a1); now every weighed
    # tagged crossing is within 3 %
    from services.acquire import simulator as sim
    s = sim.simulate_session(seed, n_cows=12)
    rng = np.random.default_rng(10_000 + seed)  # the benchmark's reference weights
    refs = {c.tag: c.weight_kg * (1 + rng.normal(0, 0.02)) for c in s.cows
            if rng.random() >= 0.1}
    seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz), refs.get)
    out = []
    for x, tag in sorted(zip(s.tag_t_s, s.tag_ids, strict=True)):
        out += seg.add_tag(s.t0_ns + int(round(x * 1e9)), tag)
    out += seg.add_samples(s.t_ns, s.force_kg) + seg.flush()
    true = {c.tag: c.weight_kg for c in s.cows}
    weighed = [c for c in out if c.status in ("ok", "long") and c.tag in true]
    assert len(weighed) >= 6
    errs = [abs(c.samples_kg.mean() - true[c.tag]) / true[c.tag] for c in weighed]
    assert max(errs) < 0.03, sorted(errs)[-3:]


def test_lone_cow_without_reference_is_not_weighed_on_one_pair_of_legs():
    # she trots on (1.6 m/s) and slows to 0.5 m/s as her front legs leave: four legs on
    # for 0.56 s only, then her hind pair alone for 2.8 s, the one long plateau of the pass
    # (under half of her); without a reference it must not be published as her weight
    sc = Scene(12, seed=33)
    t_off = 2.0 + 2.3 / 1.6
    sc.add("A", 610.0, [(2.0, 0.0), (t_off, 2.3), (t_off + 3.0 / 0.5, 5.3)])
    out, _ = run(sc, refs={})
    assert len(out) == 1 and out[0].tag == "A"
    assert out[0].status == "unweighable", (out[0].reason, out[0].samples_kg.mean())
    assert "pair of legs" in out[0].reason
    # slower, her "2" lasts long enough and is weighed without a reference
    sc = Scene(14, seed=33).walk("A", 610.0, 2.0, 0.5)
    out, _ = run(sc, refs={})
    assert out[0].status == "ok" and inside(out[0], sc.alone(0)), out[0].reason


@pytest.mark.parametrize("seed,tag", [(0, "982000813270237"), (20, "982000241569546"),
                                      (21, "982000630714413")])
def test_slow_cow_gradual_step_off_is_found_by_the_slow_search(seed, tag):
    # development sessions: a lone cow at about 0.2 m/s lifts her front legs one by one
    # over a stride, too gradually for the 0.5 s detector, so "2" merged with "1" (no
    # subsection matched her reference); the longer mean-shift search finds the step-off
    from services.acquire import simulator as sim
    s = sim.simulate_session(seed, n_cows=12)
    cow = next(c for c in s.cows if c.tag == tag)
    assert cow.kind == "single" and cow.speed_m_s < 0.25

    def weigh(**kw):
        seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz, **kw),
                        {c.tag: c.weight_kg for c in s.cows}.get)
        out = []
        for x, tag in sorted(zip(s.tag_t_s, s.tag_ids, strict=True)):
            out += seg.add_tag(s.t0_ns + int(round(x * 1e9)), tag)
        out += seg.add_samples(s.t_ns, s.force_kg) + seg.flush()
        return next(c for c in out if c.tag == cow.tag)

    c = weigh()
    assert c.status == "ok", c.reason
    a, b = (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9
    tol = 1.0 / s.rate_hz  # the true interval starts between two samples
    assert any(lo - tol <= a and b <= hi + tol for lo, hi in cow.alone_full_s), (a, b)
    assert abs(c.samples_kg.mean() - cow.weight_kg) < 0.01 * cow.weight_kg
    assert weigh(slow_detector_s=0.0).status == "unweighable"


def test_missed_read_of_the_next_cow_does_not_give_her_plateau_to_the_first():
    # "2" - "1" - "1+1" - "1" - "2" under A's one read (B's tag was not read): B's "2"
    # is the rightmost plateau within 10 % of A's reference; it used to be published as
    # A's weight (633 kg for a 600 kg cow). A lone cow has one "2": A is not weighed, and B,
    # who followed A onto an empty platform, is weighed without a tag (weigh_unread).
    sc = Scene(24, seed=34)
    sc.walk("A", 600.0, 2.0, 0.45)
    sc.walk("B", 660.0, 2.0 + (PLATFORM_M + 0.3) / 0.45, 0.45, read=False)
    out, _ = run(sc)
    assert [c.tag for c in out] == ["A", None]
    assert out[0].status == "unweighable" and "two full-weight plateaus" in out[0].reason
    assert out[0].samples_kg.size == 0
    assert out[1].status == "ok" and inside(out[1], sc.alone(1)), out[1].reason
    assert abs(out[1].samples_kg.mean() - 660.0) < 0.01 * 660.0
    out, _ = run(sc, params=SegmenterParams(rate_hz=sc.rate, weigh_unread=False))
    assert [c.tag for c in out] == ["A"]
    # with both reads, each cow gets her own plateau
    sc = Scene(24, seed=34)
    sc.walk("A", 600.0, 2.0, 0.45)
    sc.walk("B", 660.0, 2.0 + (PLATFORM_M + 0.3) / 0.45, 0.45)
    out, _ = run(sc)
    assert [c.status for c in out] == ["ok", "ok"], [c.reason for c in out]
    assert all(inside(c, sc.alone(i)) for i, c in enumerate(out))



def _sim_crossings(seed, herd_seed, group, params=None, ref_scale=1.0, **segmenter):
    """A seeded simulator session of six cows of a herd (the walkweigh evaluate layout),
    segmented with the true weights times ``ref_scale`` as references (``segmenter``:
    SegmenterParams fields)."""
    from services.acquire.simulator import SimParams, make_herd, simulate_session

    herd = make_herd(herd_seed, 54)[6 * group : 6 * group + 6]
    s = simulate_session(seed, n_cows=6, params=params or SimParams(), herd=herd)
    refs = {tag: kg * ref_scale for tag, kg in herd}
    seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz, **segmenter), refs.get)
    return s, _feed(seg, s) + seg.flush()


def _feed(seg, s):
    """Crossings of simulated session ``s`` through ``seg``: its tag reads, then its samples."""
    out = []
    for t, tag in sorted((s.t0_ns + int(round(x * 1e9)), tag)
                         for x, tag in zip(s.tag_t_s, s.tag_ids, strict=True)):
        out += seg.add_tag(t, tag)
    return out + seg.add_samples(s.t_ns, s.force_kg)


def test_missed_read_of_the_first_cow_does_not_give_her_plateau_to_the_next():
    # Development session 3042: cow 3's read is missed, so cow 4's read is the first of the
    # episode and her section starts where cow 3 stepped on; cow 3's long "2" (703 kg)
    # lies within 10 % of cow 4's weight (768 kg) and was published as hers (-8.9 %).
    # No cow stands alone with four legs before her own read (antenna mid-platform, hind
    # hooves a body length behind the ear), in the first section of an episode too.
    s, out = _sim_crossings(3042, 3, 4)
    cow3, cow4 = s.cows[3], s.cows[4]
    assert not cow3.tag_read_times_s and cow4.tag_read_times_s  # the situation
    mine = [c for c in out if c.tag == cow4.tag]
    assert len(mine) == 1
    c = mine[0]
    if c.status != "unweighable":
        assert (c.t_start_ns - s.t0_ns) / 1e9 > cow4.tag_read_times_s[0]
        assert abs(c.samples_kg.mean() - cow4.weight_kg) < 0.02 * cow4.weight_kg


def test_a_read_at_her_step_on_does_not_cut_her_alone_stage_at_her_own_hind_on():
    # Development session 3032 with the antenna where the ear is as the front hooves step on
    # (thesis §4.1). After her read come her front legs with the previous cow's hind legs
    # ("1+1", which weighs like one cow), then her front legs alone, then her hind-on. That
    # rise was taken for the next cow's step-on, with the "1+1" as the plateau before it:
    # her "2" was cut off and the "1+1" weighed as her, 7.7 % light. The stretch after the
    # rise weighs like her and swings far less than the "1+1": she stands alone there.
    from services.acquire.simulator import SimParams

    s, out = _sim_crossings(3032, 3, 3, SimParams(antenna_x_m=SimParams().head_offset_m))
    _assert_weighed_in_her_alone_stage(s, out, s.cows[3])
    truth = {x.tag: x.weight_kg for x in s.cows}
    for c in out:
        if c.tag and c.status in ("ok", "long"):
            assert abs(c.samples_kg.mean() / truth[c.tag] - 1) < 0.02, (c.tag, c.reason)


def test_pieces_are_judged_unmerged_when_the_merged_stretch_does_not_weigh_like_her():
    # Development session 3070, cow 3 (628 kg, slow, alone 43.1-47.6 s): her "2" and the
    # "1+1" stages around it weigh within merge_rel of each other, so §5.2's merge made one
    # stretch that weighs unlike her and she was not weighed. Judged apart, her "2" is the
    # piece between two transients that weighs like her; it is kept only if flat throughout.
    s, out = _sim_crossings(3070, 3, 7)
    _assert_weighed_in_her_alone_stage(s, out, s.cows[3], rel=0.015)


def test_unseen_step_on_of_the_next_cow_is_bounded_by_her_read_at_the_same_pace():
    # Development session 2042 (alt physics), cow 3: a fast leader (0.96 m/s) alone for
    # only 0.49 s; the next cow's step-on hides in the gait swings, so the stretch kept
    # after her hind-on ran 0.46 s into the next stage (-4.7 %). In a crowd the next cow
    # walks at about her pace: she was on for about this cow's own step-on-to-read time
    # before her read, and the stretch must end before that.
    from services.acquire.simulator import SimParams
    from services.evaluation import ALT_PHYSICS

    s, out = _sim_crossings(2042, 2, 4, SimParams(**ALT_PHYSICS))
    cow = s.cows[3]
    assert max(b - a for a, b in cow.alone_full_s) < 0.6  # the situation
    (c,) = [c for c in out if c.tag == cow.tag]
    assert c.status == "unweighable" or abs(
        c.samples_kg.mean() - cow.weight_kg) < 0.015 * cow.weight_kg, c.reason


def test_crowd_overlap_one_stage_before_her_alone_stage_is_not_a_missed_read():
    # Development session 2011, cow 5 (slow, behind cow 4): "1+1" (cow 4's hind pair and
    # her front pair) weighs like her, then "1+2" (her hind pair on), then her "2" (cow 4's
    # hind pair off). The heavy stage between the two plateaus is one leg-pair change each
    # way, not a change of cow, so this is no missed read: §5.2's rightmost plateau is hers.
    s, out = _sim_crossings(2011, 2, 1)
    _assert_weighed_in_her_alone_stage(s, out, s.cows[5], rel=0.015)


def test_plateau_ending_long_before_its_transient_is_not_trusted_at_its_right_end():
    # Gradual leg-pair changes that cancel: A's front pair leaves as B's comes on, A's
    # hind pair leaves as B's comes on, so no transient separates A's "2" (730 kg), the
    # "1+1" (661 kg, within 10 % of B's 615 kg reference) and B's short "2" (606 kg). The
    # one subsection's core is the "1+1"; the crowd rule trusts its right end and kept the
    # end of the hind-pair exchange for B (+3 %). A core that stops more than min_alone_s
    # before the transient bounding it leaves a stage unmarked there: not weighed.
    rate = 100.0
    t = np.arange(int(30 * rate)) / rate

    def pair(t0, t1, kg):  # a pair of legs loading (kg > 0) or unloading (< 0) gradually
        return kg * np.clip((t - t0) / (t1 - t0), 0, 1)

    wa, wb = 730.0, 606.0
    f = (pair(2, 3, 0.55 * wa) + pair(6, 7, 0.45 * wa)
         + pair(10, 11.5, -0.55 * wa) + pair(10, 11.5, 0.55 * wb)
         + pair(18, 19.5, -0.45 * wa) + pair(18, 19.5, 0.45 * wb)
         + pair(21, 22, -0.55 * wb) + pair(24, 25, -0.45 * wb))
    rng = np.random.default_rng(37)
    f = f * (1 + 0.02 * np.sin(2 * np.pi * 1.2 * t)) + rng.normal(0, 1.0, t.size)
    refs = {"A": 730.0, "B": 615.0}
    seg = Segmenter(SegmenterParams(rate_hz=rate), refs.get)
    out = seg.add_tag(T0 + 3 * 10**9, "A") + seg.add_tag(T0 + 11 * 10**9, "B")
    out += seg.add_samples(T0 + np.round(t * 1e9).astype(np.int64), f) + seg.flush()
    (b,) = [c for c in out if c.tag == "B"]
    assert b.status == "unweighable" or abs(b.samples_kg.mean() - wb) < 0.01 * wb, b.reason
    if b.status == "unweighable":
        assert "before the transient that bounds it" in b.reason


@pytest.mark.parametrize("seed, herd_seed, group", [(9001, 9, 0), (8081, 8, 8), (18022, 18, 2), (19070, 19, 7)])
def test_next_cow_with_a_missed_read_does_not_lend_her_stretch_to_the_cow_before(seed, herd_seed, group):
    # Development sessions where the read of the cow behind a tagged one was missed: the tagged
    # cow's section ran on over the unread cow's pass, and the rightmost stretch weighing like her
    # was the unread cow's alone stage, published under the tagged cow's tag. In a crowd the next
    # read comes about one read-to-read gap after hers; a stretch starting later is not hers.
    from services.evaluation import _owner

    s, out = _sim_crossings(seed, herd_seed, group)
    unread = [c.tag for c in s.cows if not c.tag_read_times_s]
    assert unread, "the situation: a read was missed"
    refused = [c for c in out if "the next cow's read was due" in c.reason]
    assert refused and all(c.status == "unweighable" and c.samples_kg.size == 0 for c in refused)
    for c in out:
        if c.status != "unweighable" and c.tag is not None:
            k = _owner(s.cows, (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9)
            assert k is None or s.cows[k].tag == c.tag, f"{c.tag} weighed on {s.cows[k].tag}'s stretch"


@pytest.mark.parametrize("antenna_x_m, near", [(None, False), (0.6, True), (0.45, True)])
def test_where_the_antenna_reads_is_learned_from_the_episode_leaders(antenna_x_m, near):
    # The simulator's antenna at mid-platform (the ear passes it about halfway between the
    # front and the hind hooves' step-on), where the ear is as the front hooves step on
    # (thesis §4.1), and 0.15 m before that (read before she steps on: phase 0).
    from services.acquire.simulator import SimParams, make_herd, simulate_session

    params = SimParams() if antenna_x_m is None else SimParams(antenna_x_m=antenna_x_m)
    herd = make_herd(5, 54)[:12]
    s = simulate_session(5012, n_cows=12, params=params, herd=herd)
    seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz), dict(herd).get)
    assert seg.read_phase() is None
    _feed(seg, s)
    seg.flush()
    truth = [max(0.0, (c.tag_read_times_s[0] - c.t_on_s) / (c.alone_full_s[0][0] - c.t_on_s))
             for c in s.cows if c.kind == "single" and c.tag_read_times_s and c.alone_full_s]
    assert len(seg._phases) >= 3 and truth  # leaders measured, lone cows to compare with
    assert abs(seg.read_phase() - float(np.median(truth))) < 0.1, (seg.read_phase(), truth)
    assert seg._read_near_step_on() is near


def test_with_the_antenna_at_her_step_on_the_next_read_marks_the_step_on_no_rise_shows():
    # Development session 1010, antenna where the ear is as the front hooves step on: the
    # leader (0.88 m/s, alone 6.55-7.6 s) leaves with her front legs as the next cow steps on,
    # "1+1" weighs like her and no rise marks the step-on; her "2" merged with it into a
    # stretch running past the next read, and she was refused. This antenna reads a tag as
    # its cow steps on (learned from the leaders), so the next read marks the step-on.
    from services.acquire.simulator import SimParams

    geo = SimParams(antenna_x_m=SimParams().head_offset_m)
    s, out = _sim_crossings(1010, 1, 1, geo)
    _assert_weighed_in_her_alone_stage(s, out, s.cows[0])
    # (the slow-mean look and the gait-swing rule, off here, also weigh her when the read
    # does not mark the step-on)
    _, off = _sim_crossings(1010, 1, 1, geo, read_near_step_on=0.0, level_cut=False,
                            swing_smooth_s=0.0)
    (c,) = [c for c in off if c.tag == s.cows[0].tag]
    assert c.status == "unweighable"


@pytest.mark.parametrize("session, cow_index", [(1031, 1), (7000, 3)])
def test_with_the_antenna_at_her_step_on_her_stretch_starts_later_after_her_read(session,
                                                                                    cow_index,
                                                                                    monkeypatch):
    # Development sessions 1031 (0.26 m/s) and 7000 (0.42 m/s), antenna at the step-on: her
    # read comes as she steps on, not halfway to her hind-on, so her crowd-clipped stretch
    # starts up to a step-on-to-hind-on time later after her read than with the simulator's
    # mid-platform antenna: 6.99 s after it, against 6.43 s from the previous read to hers.
    # One read-to-read gap refused her; a missed next cow stands a gap plus her whole
    # step-on-to-hind-on time after the read, and 1.3 gaps leaves both antennas room.
    from services.acquire.simulator import SimParams

    geo = SimParams(antenna_x_m=SimParams().head_offset_m)
    args = (session, session // 1000, (session % 1000) // 10, geo)
    s, out = _sim_crossings(*args)
    _assert_weighed_in_her_alone_stage(s, out, s.cows[cow_index])
    # (the still-stage look, which keeps the middle of her "2", not its right end, weighs
    # the cow of 1031 anyway; without it, the rule alone decides)
    monkeypatch.setattr(Segmenter, "_still_stage", lambda *args: None)
    _, one = _sim_crossings(*args, expected_read_gap_near_rel=1.0)
    (c,) = [c for c in one if c.tag == s.cows[cow_index].tag]
    assert c.status == "unweighable" and "the next cow's read was due" in c.reason


def test_with_the_antenna_at_her_step_on_a_tight_followers_gap_does_not_bound_her_stretch():
    # Development session 5021, antenna at the step-on: cow 4 (713 kg) never stands alone;
    # cow 5 (566 kg), read 6.14 s after her, stands alone 45.56-46.76 s, 1.62 of those gaps
    # after her own read. Read as her front hooves step on, she reaches her hind-on her whole
    # step-on-to-hind-on time later, which the short gap behind a tight leader does not
    # bound: expected_read_gap_tight_rel is for an antenna at mid-platform.
    from services.acquire.simulator import SimParams

    s, out = _sim_crossings(5021, 5, 2, SimParams(antenna_x_m=SimParams().head_offset_m))
    prev, cow = s.cows[4], s.cows[5]
    assert not prev.alone_full_s  # the situation
    gap = cow.tag_read_times_s[0] - prev.tag_read_times_s[0]
    assert cow.alone_full_s[0][0] - cow.tag_read_times_s[0] > 1.5 * gap
    _assert_weighed_in_her_alone_stage(s, out, cow)


@pytest.mark.parametrize("field, value", [("read_phase_n", 0), ("read_phase_n", 2.5),
                                          ("read_near_step_on", float("nan")),
                                          ("read_step_on_margin_s", -0.1),
                                          ("expected_read_gap_near_rel", 0.5),
                                          ("expected_read_gap_tight_rel", 1.2),
                                          ("expected_read_gap_tight_rel", -1.0),
                                          ("expected_read_gap_tight_rel", float("inf")),
                                          ("expected_read_gap_tight_rel", float("nan"))])
def test_antenna_learning_settings_are_checked(field, value):
    with pytest.raises(ValueError, match=field):
        SegmenterParams(**{field: value})


@pytest.mark.parametrize("session, cow_index", [(1052, 1), (4020, 4)])
def test_a_herd_that_swings_more_alone_is_judged_by_its_own_lone_passes(session, cow_index):
    # Development sessions 1052 (cow 1, 0.34 m/s) and 4020 (cow 4, 0.34 m/s) with 60 % of the
    # weight on the front legs (ours: 55 %): a lone cow's alone stage swings about twice as
    # much, and these crowded cows' true alone stretches failed the one-plateau checks set
    # for our herd (halves 5 % apart, or the load leaving 5 % of its median). The lone
    # passes before them showed how much this herd swings alone.
    from services.acquire.simulator import SimParams

    geo = SimParams(front_share=0.6)
    args = (session, session // 1000, (session % 1000) // 10, geo)
    s, out = _sim_crossings(*args)
    _assert_weighed_in_her_alone_stage(s, out, s.cows[cow_index])
    # (without the learning, the between-reads last look weighs cow 4 of 4020, inside her
    # alone stage; off here, so that the learning alone decides)
    _, off = _sim_crossings(*args, swing_learn_n=0, mid_read_phase_tol=0)
    (c,) = [c for c in off if c.tag == s.cows[cow_index].tag]
    assert c.status == "unweighable" and "5%" in c.reason, c.reason


@pytest.mark.parametrize("front_share, wider", [(None, False), (0.6, True)])
def test_the_plateau_tolerances_follow_the_lone_passes_swing(front_share, wider):
    # Our herd's lone passes swing as the tolerances were set for: they stay as set. With
    # 60 % on the front legs their halves differ about twice as much: that tolerance widens,
    # up to the cap (in this session their departure from the median does not grow, so the
    # flatness bar stays; it is never tightened).
    from services.acquire.simulator import SimParams, make_herd, simulate_session

    params = SimParams() if front_share is None else SimParams(front_share=front_share)
    herd = make_herd(5, 54)[:12]
    s = simulate_session(5012, n_cows=12, params=params, herd=herd)
    p = SegmenterParams(rate_hz=s.rate_hz)
    seg = Segmenter(p, dict(herd).get)
    assert seg.plateau_tolerances() == (p.plateau_split_rel, p.plateau_tol_rel)
    _feed(seg, s)
    seg.flush()
    assert len(seg._lone_swing) >= 3  # alone stages measured
    split, flat = seg.plateau_tolerances()
    if wider:
        assert p.plateau_split_rel * p.swing_scale_min < split
        assert split <= p.swing_scale_max * p.plateau_split_rel
        assert flat == p.plateau_tol_rel
    else:
        assert (split, flat) == (p.plateau_split_rel, p.plateau_tol_rel)


def test_what_was_learned_is_told_before_and_after_the_first_cows():
    from services.acquire.simulator import SimParams, make_herd, simulate_session
    from services.segment.crossings import describe_learned

    herd = make_herd(5, 54)[:12]
    s = simulate_session(5012, n_cows=12, params=SimParams(front_share=0.6), herd=herd)
    seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz), dict(herd).get)
    before = seg.learned()
    assert before == {"read_phase": None, "leaders": 0, "read_at_step_on": False,
                      "plateau_split_rel": 0.05, "plateau_tol_rel": 0.05, "swing_passes": 0}
    assert describe_learned(before).startswith("antenna place not learned yet")
    _feed(seg, s)
    seg.flush()
    after = seg.learned()
    assert after["leaders"] == len(seg._phases) > 0 and after["swing_passes"] > 0
    assert after["plateau_split_rel"] == seg.plateau_tolerances()[0] > 0.05
    text = describe_learned(after)
    assert "antenna reads after her step-on" in text
    assert f"{after['plateau_split_rel']:.1%} (halves)" in text


def _learned_on_5012(front_share=0.6):
    """A segmenter fed the 12 cows of development session 5012, and the session."""
    from services.acquire.simulator import SimParams, make_herd, simulate_session

    herd = make_herd(5, 54)[:12]
    s = simulate_session(5012, n_cows=12, params=SimParams(front_share=front_share), herd=herd)
    seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz), dict(herd).get)
    _feed(seg, s)
    seg.flush()
    return seg, s


def test_what_was_learned_carries_over_to_a_new_segmenter():
    # The state survives JSON (the segment service keeps it in a file) and gives a new
    # segmenter the same view of the scale; only the newest read_phase_n entries are kept.
    seg, _ = _learned_on_5012()
    state = json.loads(json.dumps(seg.learned_state()))
    assert state["version"] == LEARNED_STATE_VERSION
    assert len(state["read_phases"]) == len(seg._phases) > 0 and state["lone_swing"]
    fresh = Segmenter(SegmenterParams(rate_hz=100.0), lambda tag: None)
    fresh.restore_learned(state)
    assert fresh.learned() == seg.learned() and fresh.learned_state() == seg.learned_state()
    few = Segmenter(SegmenterParams(rate_hz=100.0, read_phase_n=2), lambda tag: None)
    few.restore_learned(state)
    assert list(few._phases) == state["read_phases"][-2:]


def test_a_segmenter_that_learned_the_herd_weighs_the_first_cow_a_new_one_refuses():
    # Development session 1001 with 60 % of the weight on the front legs: its first cow
    # (crowded, 0.36 m/s) comes before any lone pass of the session, so a new segmenter
    # judges her halves by our herd's 5 % and refuses her. One that weighed session 5012 of
    # the same herd knows how much it swings alone, as a segment service that restarted.
    from services.acquire.simulator import SimParams, make_herd, simulate_session

    geo = SimParams(front_share=0.6)
    # (the between-reads last look weighs her in her alone stage even so; off here, so that
    # what was learned alone decides)
    s, cold = _sim_crossings(1001, 1, 0, geo, mid_read_phase_tol=0)
    cow = s.cows[0]
    (c,) = [c for c in cold if c.tag == cow.tag]
    assert c.status == "unweighable" and "halves" in c.reason, c.reason
    learned, _ = _learned_on_5012()
    herd = make_herd(1, 54)[:6]
    s = simulate_session(1001, n_cows=6, params=geo, herd=herd)
    seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz), dict(herd).get)
    seg.restore_learned(learned.learned_state())
    _assert_weighed_in_her_alone_stage(s, _feed(seg, s) + seg.flush(), cow)


@pytest.mark.parametrize("state, what", [
    ([], "JSON object"), ({"version": 2}, "version 2"),
    ({"version": 1, "read_phases": [0.4, 2.0]}, "read_phases holds 2.0"),
    ({"version": 1, "read_phases": [float("nan")]}, "read_phases holds nan"),
    ({"version": 1, "read_phases": [True]}, "read_phases holds True"),
    ({"version": 1, "read_phases": "0.4"}, "read_phases must be a list"),
    ({"version": 1, "lone_swing": [[0.03]]}, "lone_swing holds"),
    ({"version": 1, "lone_swing": [[0.03, -0.1]]}, "lone_swing holds"),
    ({"version": 1, "lone_below_kg": {"DE01": -5}}, "lone_below_kg"),
])
def test_a_bad_learned_state_is_refused_with_what_is_wrong(state, what):
    with pytest.raises(ValueError, match=re.escape(what)):
        check_learned_state(state)
    with pytest.raises(ValueError, match=re.escape(what)):
        Segmenter(SegmenterParams(), lambda tag: None).restore_learned(state)


@pytest.mark.parametrize("fields", [{"swing_learn_n": -1}, {"swing_learn_n": 2.5},
                                    {"lone_split_ref": 0.0}, {"lone_flat_ref": float("nan")},
                                    {"swing_scale_min": 0.9},
                                    {"swing_scale_min": 1.5, "swing_scale_max": 1.2},
                                    {"swing_scale_max": float("inf")}])
def test_swing_learning_settings_are_checked(fields):
    with pytest.raises(ValueError, match=next(iter(fields))):
        SegmenterParams(**fields)


def test_expected_read_gap_must_be_positive():
    with pytest.raises(ValueError, match="expected_read_gap_rel"):
        SegmenterParams(expected_read_gap_rel=0.0)


def _assert_weighed_in_her_alone_stage(s, out, cow, why="", rel=0.01):
    """Her one crossing is weighed (for the reason ``why``) inside her true alone stage,
    within ``rel`` of her weight."""
    (c,) = [c for c in out if c.tag == cow.tag]
    assert c.status in ("ok", "long") and why in c.reason, c.reason
    a, b = (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9
    tol = 1.0 / s.rate_hz
    assert any(lo - tol <= a and b <= hi + tol for lo, hi in cow.alone_full_s), (a, b)
    assert abs(c.samples_kg.mean() - cow.weight_kg) < rel * cow.weight_kg


@pytest.mark.parametrize("session, cow_index", [(13040, 3), (2032, 0), (15022, 1)])
def test_slow_crowd_alone_stage_is_found_where_the_swing_stops(session, cow_index):
    # Development sessions 13040 (cow 3, 0.24 m/s, alone 43.6-46.6 s), 2032 (cow 0,
    # 0.30 m/s, alone 9.3-12.0 s) and 15022 (cow 1, 0.34 m/s, alone 15.0-17.75 s, where a
    # still stage follows hers and the swing changes only 0.5 s after her "2" ends, so the
    # middle of the still stretch is kept, not its right end): the legs of her and her
    # neighbours step on and off one by
    # one, the stages around her "2" weigh like it and neither detector marks its ends, so
    # she was refused (no subsection matched, or one ran from her "2" into the next stage).
    # Her "2" is where the load stops swinging.
    s, out = _sim_crossings(session, session // 1000, (session % 1000) // 10)
    cow = s.cows[cow_index]
    _assert_weighed_in_her_alone_stage(s, out, cow, "swing")
    # without the swing search the same pass is refused (the rule is what weighs her; the
    # between-reads last look, off here, weighs cow 1 of 15022 in her alone stage too)
    _, off = _sim_crossings(session, session // 1000, (session % 1000) // 10, swing_ratio=0,
                            mid_read_phase_tol=0)
    (c0,) = [c for c in off if c.tag == cow.tag]
    assert c0.status == "unweighable", c0.reason


def test_of_two_stretches_that_weigh_like_her_the_still_one_is_her_alone_stage():
    # Development session 4071, cow 1 (0.37 m/s, alone 14.9-16.75 s): between swing changes
    # two stretches weigh within 5 % of her; one is a "1+1" whose straddling legs swing, the
    # other her "2", where the stillest second swings far less.
    s, out = _sim_crossings(4071, 4, 7)
    _assert_weighed_in_her_alone_stage(s, out, s.cows[1], "swings >=")


def test_swing_search_parameters_are_checked():
    for bad in (dict(swing_ratio=1.0), dict(swing_ratio=-2.0), dict(swing_floor_rel=-0.1),
                dict(swing_unique_rel=0.0), dict(swing_unique_rel=1.0),
                dict(swing_ratio=float("nan"))):
        with pytest.raises(ValueError, match="swing"):
            SegmenterParams(**bad)
    assert SegmenterParams(swing_ratio=0).swing_ratio == 0


@pytest.mark.parametrize("session, tag_end", [(11060, "2381"), (14002, "7122"), (14011, "8413"),
                                              (19050, "5385")])
def test_a_crowded_stretch_far_from_her_reference_is_not_weighed(session, tag_end):
    # Development sessions where a crowded cow's published stretch matched her reference
    # within weight_tol_rel (10 %) and still lay 9-13 % off her weight: a stage of two cows'
    # legs, or a stretch running into one. Another cow on the platform: within crowd_tol_rel.
    herd_seed, group = session // 1000, (session % 1000) // 10
    s, loose = _sim_crossings(session, herd_seed, group, crowd_tol_rel=1.0)
    (cow,) = [c for c in s.cows if c.tag.endswith(tag_end)]
    (before,) = [c for c in loose if c.tag == cow.tag]
    assert before.status != "unweighable" and before.crowded  # the situation
    assert abs(before.samples_kg.mean() / cow.weight_kg - 1) > 0.09
    # (the between-reads last look, off here, weighs the cow of 11060 inside her alone stage,
    # and the slow-mean look, off too, those of 14002 and 19050 within 1 %)
    _, out = _sim_crossings(session, herd_seed, group, mid_read_phase_tol=0, level_cut=False)
    (c,) = [c for c in out if c.tag == cow.tag]
    assert c.status == "unweighable" and "from her reference" in c.reason, c.reason
    _, out = _sim_crossings(session, herd_seed, group)
    (c,) = [c for c in out if c.tag == cow.tag]
    assert c.status == "unweighable" or abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.01



@pytest.mark.parametrize("session, alt, tag_end", [(25021, False, "3189"), (37052, True, "6678")])
def test_one_read_and_two_plateaus_that_weigh_like_her_the_second_is_not_hers(session, alt, tag_end):
    # Development sessions 25021 and 37052 (alt physics): her read is the only one of the
    # episode, the next cow's was missed, and both cows' plateaus weigh within 10 % of her
    # reference without being merged. The rightmost, the unread cow's alone stage, was
    # published as hers (-7.9 %, -7.5 %). The first is hers, with some of the overlap that
    # follows (-> within 2 %), or, not being one plateau, is not weighed.
    from services.acquire.simulator import SimParams
    from services.evaluation import ALT_PHYSICS

    params = SimParams(**ALT_PHYSICS) if alt else None
    s, out = _sim_crossings(session, session // 1000, (session % 1000) // 10, params=params)
    (cow,) = [x for x in s.cows if x.tag.endswith(tag_end)]
    unread = [x for x in s.cows if not x.tag_read_times_s and x.alone_full_s]
    assert cow.tag_read_times_s and unread  # the situation
    (c,) = [c for c in out if c.tag == cow.tag]
    # a lone pass as far as the reads go; crowded once the unread cow is found in it
    assert not c.crowded or "an unread cow followed her" in c.reason
    if c.status == "unweighable":
        return
    a, b = (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9
    assert not any(lo < b and a < hi for x in unread for lo, hi in x.alone_full_s), (a, b)
    assert abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.02
    assert "first of 2" in c.reason


def test_segment_settings_reach_the_segmenter():
    from services.segment.stream import SegmentStream
    from shared.config import Settings, load_settings, parse_overrides

    # the defaults of [segment] are the core's
    seg = Settings().segment
    assert (seg.weight_tol_rel, seg.crowd_tol_rel, seg.max_bridge_s) == (
        SegmenterParams.weight_tol_rel, SegmenterParams.crowd_tol_rel, SegmenterParams.max_bridge_s)
    seg = load_settings(None, {}, parse_overrides(["segment.crowd_tol_rel=1.0",
                                                   "segment.weight_tol_rel=0.2",
                                                   "segment.max_bridge_s=0.25"])).segment
    stream = SegmentStream.from_settings(seg, {}.get)
    stream.samples(np.array([0, 10_000_000], dtype=np.int64), np.zeros(2), 100.0)
    p = stream.segmenter.params
    assert (p.weight_tol_rel, p.crowd_tol_rel, p.max_bridge_s) == (0.2, 1.0, 0.25)
    with pytest.raises(ValueError, match="max_bridge_s"):
        load_settings(None, {}, parse_overrides(["segment.max_bridge_s=-1"]))


@pytest.mark.parametrize("session", [3010, 3030])
def test_a_lone_pass_far_above_a_low_reference_is_weighed_one_far_below_is_not(session):
    # Development sessions 3010, 3030: four lone cows each. With references 25 % low (her front
    # legs once weighed as her, a typing error in the herd file) no plateau matches within 10 %,
    # and each was refused, for good: her reference, the median of her good weighings, could never
    # mend. A pair of legs never weighs more than the cow, so a plateau far above a reference is
    # her; far below, it may be her front legs (a cow that backs off): still refused.
    s, low = _sim_crossings(session, session // 1000, (session % 1000) // 10, ref_scale=0.75)
    _, high = _sim_crossings(session, session // 1000, (session % 1000) // 10, ref_scale=1.25)
    lone = [c for c in s.cows if c.kind == "single" and c.tag_read_times_s
            and any(b - a >= 1.0 for a, b in c.alone_full_s)]
    assert len(lone) >= 3  # the situation
    for cow in lone:
        (c,) = [c for c in low if c.tag == cow.tag]
        assert c.status != "unweighable", c.reason
        assert "a low reference" in c.reason and not c.crowded, c.reason
        assert abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.01
        (c,) = [c for c in high if c.tag == cow.tag]
        assert c.status == "unweighable" and "no subsection" in c.reason, c.reason
    assert not any("a low reference" in c.reason for c in high)


def _milkings(herd, refs, n, seed0):
    """``n`` simulated milkings of ``herd`` through one segmenter, a minute apart."""
    from services.acquire.simulator import SimParams, simulate_session

    seg = Segmenter(SegmenterParams(rate_hz=100.0), lambda tag: refs.get(tag))
    t0 = 10**18
    for rep in range(n):
        s = simulate_session(seed0 + rep, n_cows=6, params=SimParams(), herd=herd, t0_ns=t0)
        yield s, _feed(seg, s) + (seg.flush() if rep == n - 1 else [])
        t0 = int(s.t_ns[-1]) + 60 * 10**9


def test_two_lone_passes_in_a_row_far_below_her_reference_are_her_loss():
    # Development seed 4, group 5, three milkings through one segmenter, references 15 % high
    # (she lost weight, as at calving, and her reference is the median of earlier weighings):
    # no plateau matches within 10 %. Before, she was refused on every pass, for good. Her first
    # lone pass so is remembered, not weighed (once could be her front legs before she backed
    # off); the next lone pass that weighs as it did is published.
    from services.acquire.simulator import make_herd

    herd = make_herd(4, 54)[30:36]
    milkings = list(_milkings(herd, {tag: kg * 1.15 for tag, kg in herd}, 3, 4050))
    true_kg = dict(herd)
    for tag_end in ("7630", "3657"):
        (tag,) = [t for t in true_kg if t.endswith(tag_end)]
        passes = [next(c for c in out if c.tag == tag) for _, out in milkings]
        first, *later = passes
        assert first.status == "unweighable" and first.reason.startswith("no subsection"), first.reason
        for c in later:
            assert c.status != "unweighable" and "she lost weight" in c.reason, c.reason
            assert abs(c.samples_kg.mean() / true_kg[tag] - 1) < 0.01
    # one milking alone never confirms a loss
    assert not any("she lost weight" in c.reason for c in milkings[0][1])


def test_a_weighing_that_matches_her_reference_forgets_a_lone_pass_far_below_it():
    # As above, but the second milking's reference is right: she is weighed as usual, so the
    # first milking's light plateau (it could have been her front legs) confirms nothing, and
    # the third milking, with the high reference again, is refused once more.
    from services.acquire.simulator import make_herd

    herd = make_herd(4, 54)[30:36]
    (tag,) = [t for t, _ in herd if t.endswith("7630")]
    refs = {t: kg * 1.15 for t, kg in herd}
    passes = []
    for k, (_, out) in enumerate(_milkings(herd, refs, 3, 4050)):
        passes.append(next(c for c in out if c.tag == tag))
        refs[tag] = dict(herd)[tag] * (1.0 if k == 0 else 1.15)  # the next milking's reference
    first, right, third = passes
    assert first.status == "unweighable" and right.status != "unweighable", (first.reason, right.reason)
    assert "she lost weight" not in right.reason
    assert third.status == "unweighable" and third.reason.startswith("no subsection"), third.reason
