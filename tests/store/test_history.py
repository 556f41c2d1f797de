import csv
import datetime as dt
import subprocess
import sys

import numpy as np
import pytest
from conftest import KFINO  # noqa: E402
from hypothesis import given, settings
from hypothesis import strategies as st

from services.store.history import (
    Alert,
    DailyWeight,
    HistoryParams,
    daily_weights,
    filter_history,
    trend_kg_per_day,
    update_history,
    weight_loss_alerts,
)

DAY = 86400.0
T0 = 1.7e9  # 2023-11-14, seconds since the epoch


def _load_kfino(name):
    """Per-tag (t_s, weight_kg) from a kfino file, read with the csv module only."""
    out = {}
    with open(KFINO / f"{name}.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            when = dt.datetime.strptime(row["Day"], "%Y-%m-%d %H:%M:%S").replace(tzinfo=dt.UTC)
            out.setdefault(row["IDE"], []).append((when.timestamp(), float(row["Poids"])))
    return {tag: (np.array(v)[:, 0], np.array(v)[:, 1]) for tag, v in out.items()}


KFINO_SERIES = [
    (name, tag) for name in ("spring1", "merinos1", "merinos2", "lambs") for tag in _load_kfino(name)
]


def _running_median(t, w, half_window_s=3 * DAY):
    """Median of the animal's positive passes within +-3 days of each pass."""
    pos = w > 0
    return np.array([np.median(w[pos & (np.abs(t - ti) <= half_window_s)]) for ti in t])


@pytest.fixture(scope="module")
def kfino_results():
    series = {name: _load_kfino(name) for name in ("spring1", "merinos1", "merinos2", "lambs")}
    return {
        (name, tag): (t, w, filter_history(t, w))
        for name, by_tag in series.items()
        for tag, (t, w) in by_tag.items()
    }


@pytest.mark.parametrize("name, tag", KFINO_SERIES, ids=[f"{n}-{t[-4:]}" for n, t in KFINO_SERIES])
class TestKfinoRealPasses:
    def test_all_zeros_are_flagged(self, kfino_results, name, tag):
        t, w, res = kfino_results[(name, tag)]
        zeros = w == 0
        assert zeros.any()
        assert np.all(res.is_outlier[zeros])
        assert np.all(res.outlier_prob[zeros] == 1.0)

    def test_double_weights_are_flagged(self, kfino_results, name, tag):
        # A shepherd's rule, independent of the filter: more than 1.6x the animal's running
        # median is two animals on the scale.
        t, w, res = kfino_results[(name, tag)]
        doubles = w > 1.6 * _running_median(t, w)
        assert doubles.any()
        assert np.all(res.is_outlier[doubles]), w[doubles & ~res.is_outlier]

    def test_trajectory_is_plausible_and_smooth(self, kfino_results, name, tag):
        t, w, res = kfino_results[(name, tag)]
        s = res.smoothed_kg
        assert np.all(np.isfinite(s))
        lo, hi = (30.0, 75.0) if name == "spring1" else (15.0, 120.0)  # README: ewe 30-75 kg
        assert lo <= s.min() and s.max() <= hi
        # Never more than a few kg per day: 0.5 kg plus 2 kg per elapsed day between passes.
        order = np.argsort(t, kind="stable")
        steps = np.abs(np.diff(s[order]))
        assert np.all(steps <= 0.5 + 2.0 * np.diff(t[order]) / DAY)

    def test_flagged_share_is_sensible(self, kfino_results, name, tag):
        t, w, res = kfino_results[(name, tag)]
        share = res.is_outlier.mean()
        assert (w == 0).mean() < share < 0.8
        # Passes that sit on the trajectory are accepted: not "flag everything".
        near = np.abs(w - res.smoothed_kg) < 0.03 * res.smoothed_kg
        assert near.sum() >= 0.15 * w.size
        assert np.mean(res.is_outlier[near]) <= 0.02

    def test_daily_weights_follow_the_trajectory(self, kfino_results, name, tag):
        t, w, res = kfino_results[(name, tag)]
        days = daily_weights(t, w, res.flags)
        assert len(days) >= 20
        assert sum(d.n_passes for d in days) == np.count_nonzero(~res.is_outlier)
        for d in days:
            on_day = np.floor(t / DAY) == (d.day - dt.date(1970, 1, 1)).days
            assert abs(d.robust_kg - np.median(res.smoothed_kg[on_day])) < 0.12 * d.robust_kg


def test_spring1_golden_counts(kfino_results):
    t, w, res = kfino_results[("spring1", "250016286863027")]
    assert w.size == 203 and np.count_nonzero(w == 0) == 19
    # 91 flagged by the current defaults; the band allows tuning, not a different behaviour.
    assert 80 <= np.count_nonzero(res.is_outlier) <= 100
    # The burst of 30 triple/double passes on day 31 (>= 90 kg) is all flagged.
    assert np.all(res.is_outlier[w >= 90])
    assert 40.0 < np.median(res.smoothed_kg) < 47.0


# --- synthetic: known truth -------------------------------------------------------------------


def _synthetic(seed, days=60, per_day=2, base=600.0, sd_frac=0.015, out_share=0.25):
    """Cow passes over a known trajectory with zeros, doubles, partials and wild outliers."""
    rng = np.random.default_rng(seed)
    n = days * per_day
    t_days = np.sort(rng.uniform(0, days, n))
    truth = base + 20 * np.sin(2 * np.pi * t_days / 60) + 0.3 * t_days
    y = truth + rng.normal(0, sd_frac * base, n)
    p = [1 - out_share, out_share * 0.2, out_share * 0.2, out_share * 0.4, out_share * 0.2]
    kind = rng.choice(["ok", "zero", "double", "partial", "wild"], size=n, p=p)
    y[kind == "zero"] = 0.0
    m = kind == "double"
    y[m] = truth[m] * rng.uniform(1.8, 2.1, m.sum())
    m = kind == "partial"
    y[m] = truth[m] * rng.uniform(0.5, 0.85, m.sum())
    m = kind == "wild"
    y[m] = rng.uniform(200, 1500, m.sum())
    return T0 + t_days * DAY, y, truth, kind


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("trend", [False, True])
def test_synthetic_outliers_found_and_trajectory_accurate(seed, trend):
    t, y, truth, kind = _synthetic(seed)
    res = filter_history(t, y, HistoryParams(trend=trend))
    pass_sd = 0.015 * 600
    far = np.abs(y - truth) > 6 * pass_sd
    assert far.sum() > 10
    assert np.all(res.is_outlier[far])
    assert np.all(res.is_outlier[(kind == "zero") | (kind == "double")])
    assert np.mean(res.is_outlier[kind == "ok"]) < 0.03
    rmse = np.sqrt(np.mean((res.smoothed_kg - truth) ** 2))
    assert rmse < 0.5 * pass_sd
    # The causal estimate is worse than the smoothed one but still tracks.
    assert np.sqrt(np.mean((res.filtered_kg - truth) ** 2)) < pass_sd


def test_trend_model_removes_the_lag_of_the_causal_estimate_on_a_growing_lamb():
    # A lamb growing 1/3 kg a day: the level-only random walk lags behind in real time (its
    # causal estimate is biased low); the local-linear-trend model does not.
    rng = np.random.default_rng(0)
    n = 300
    t_days = np.sort(rng.uniform(0, 90, n))
    truth = 20 + t_days / 3
    y = truth + rng.normal(0, 0.8, n)
    bad = rng.random(n) < 0.3
    y[bad] = np.where(rng.random(bad.sum()) < 0.5, 0.0, 2 * truth[bad])
    t = T0 + t_days * DAY
    level = filter_history(t, y)
    trend = filter_history(t, y, HistoryParams(trend=True))
    lag_level = np.nanmean(level.filtered_kg - truth)
    lag_trend = np.nanmean(trend.filtered_kg - truth)
    assert lag_level < -0.3
    assert abs(lag_trend) < 0.15
    for res in (level, trend):
        np.testing.assert_array_equal(res.is_outlier, bad)
        assert np.sqrt(np.mean((res.smoothed_kg - truth) ** 2)) < 0.4


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    data=st.lists(
        st.tuples(
            st.floats(0, 30 * DAY),
            st.one_of(
                st.floats(-10, 2000),
                st.sampled_from([0.0, float("nan"), float("inf"), 600.0, 1200.0]),
            ),
        ),
        max_size=40,
    ),
    trend=st.booleans(),
)
def test_any_input_gives_a_well_formed_result(data, trend):
    t = np.array([T0 + d[0] for d in data], dtype=float)
    y = np.array([d[1] for d in data], dtype=float)
    res = filter_history(t, y, HistoryParams(trend=trend))
    n = t.size
    for a in (res.filtered_kg, res.smoothed_kg, res.outlier_prob, res.flags, res.implausible):
        assert a.shape == (n,)
    assert set(res.flags) <= {"ok", "outlier"}
    assert np.all((res.outlier_prob >= 0) & (res.outlier_prob <= 1))
    assert np.all(res.is_outlier[res.implausible])
    assert np.all(res.is_outlier[~(np.isfinite(y) & (y > 0))])
    ok = ~res.is_outlier
    assert np.all(np.isfinite(res.smoothed_kg[ok]) & (res.smoothed_sd_kg[ok] > 0))
    if ok.any() and not trend:
        # A random-walk level is a weighted mean of its start and the passes, so it stays in the
        # plausible range (a trend model may extrapolate past the last pass, by design).
        assert res.min_kg - 1e-9 <= res.smoothed_kg.min() <= res.smoothed_kg.max() <= res.max_kg


def test_input_order_does_not_matter():
    t, y, _, _ = _synthetic(11)
    perm = np.random.default_rng(5).permutation(t.size)
    a = filter_history(t, y)
    b = filter_history(t[perm], y[perm])
    np.testing.assert_allclose(b.smoothed_kg, a.smoothed_kg[perm], rtol=1e-12)
    np.testing.assert_allclose(b.outlier_prob, a.outlier_prob[perm], rtol=1e-12, atol=1e-15)
    assert list(b.flags) == list(a.flags[perm])


def test_start_is_robust_to_doubles_and_a_second_animal_early():
    # The first passes are doubles, then a heavier animal read under this tag (1.35x): the plain
    # median of the first 15 passes is the intruder's weight. The animal is the majority over the
    # history, so the likelihood-chosen start and the trajectory must follow the animal.
    rng = np.random.default_rng(3)
    n = 150
    t = T0 + np.sort(rng.uniform(0, 50, n)) * DAY
    y = 30.0 + rng.normal(0, 0.6, n)
    intruder = rng.random(n) < 0.3
    intruder[:3] = False
    intruder[3:6] = True
    y[intruder] = 40.5 + rng.normal(0, 0.6, intruder.sum())
    y[:3] = 61.0, 59.5, 60.4
    assert np.median(y[:15]) > 38  # the naive start would be wrong
    res = filter_history(t, y)
    assert np.all(np.abs(res.smoothed_kg - 30.0) < 1.0)
    assert np.all(res.is_outlier[intruder]) and np.all(res.is_outlier[:3])
    assert np.mean(res.is_outlier[~intruder][3:]) < 0.05


def test_explicit_plausible_range_and_implausible_values():
    t = T0 + np.arange(8) * DAY
    y = np.array([600.0, 605, np.nan, -3, 0, 1900, 602, 598])
    res = filter_history(t, y, HistoryParams(min_kg=300, max_kg=1200))
    assert (res.min_kg, res.max_kg) == (300, 1200)
    expected_bad = np.array([0, 0, 1, 1, 1, 1, 0, 0], dtype=bool)
    np.testing.assert_array_equal(res.implausible, expected_bad)
    np.testing.assert_array_equal(res.is_outlier, expected_bad)
    assert np.all(np.abs(res.smoothed_kg - 601) < 5)


def test_derived_range_comes_from_the_animals_own_median():
    # 30 passes of the animal, 10 near-zero scale readings (0.8 kg, as in spring1): the readings
    # below ABSOLUTE_MIN_KG do not pull the level down.
    t = T0 + np.arange(40) * DAY / 2
    y = np.r_[50.0 + np.linspace(0, 1, 30), np.full(10, 0.8)]
    res = filter_history(t, y)
    level = np.median(y[:30])
    assert res.level_kg == pytest.approx(level)
    assert res.min_kg == pytest.approx(0.35 * level) and res.max_kg == pytest.approx(2.5 * level)
    assert np.all(res.is_outlier[30:]) and not np.any(res.is_outlier[:30])
    wide = filter_history(t, y, HistoryParams(min_fraction=0.1, max_fraction=4.0))
    assert wide.min_kg == pytest.approx(0.1 * level) and wide.max_kg == pytest.approx(4.0 * level)


def test_degenerate_inputs():
    empty = filter_history([], [])
    assert empty.smoothed_kg.shape == (0,) and empty.flags.shape == (0,)
    zeros = filter_history(T0 + np.arange(5.0), np.zeros(5))
    assert np.all(zeros.is_outlier) and np.all(np.isnan(zeros.smoothed_kg))
    one = filter_history([T0], [612.0])
    assert one.flags[0] == "ok" and one.smoothed_kg[0] == pytest.approx(612.0)
    with pytest.raises(ValueError, match="equal length"):
        filter_history([1.0, 2.0], [600.0])
    with pytest.raises(ValueError, match="finite"):
        filter_history([1.0, np.nan], [600.0, 601.0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(p_ok=1.0), "p_ok"),
        (dict(outlier_threshold=0.0), "outlier_threshold"),
        (dict(obs_sd_kg=-1.0), "obs_sd_kg"),
        (dict(level_sd_fraction=float("nan")), "level_sd_fraction"),
        (dict(min_kg=500.0, max_kg=400.0), "min_kg"),
        (dict(min_fraction=1.2), "min_fraction"),
        (dict(init_passes=0), "init_passes"),
        (dict(em_iterations=-1), "em_iterations"),
    ],
)
def test_params_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HistoryParams(**kwargs)


# --- live (causal) updates ------------------------------------------------------------------

FIXED = HistoryParams(
    obs_sd_kg=9.0,
    level_sd_kg=6.0,
    init_sd_kg=60.0,
    min_kg=200.0,
    max_kg=1500.0,
    init_passes=1,
    em_iterations=0,
)


def test_live_updates_continue_the_batch_forward_filter():
    # With every scale-dependent setting absolute and nothing fitted, the batch filter on all
    # passes and the batch on the first 60 continued live must give the same causal estimates.
    t, y, _, _ = _synthetic(2)
    full = filter_history(t, y, FIXED)
    part = filter_history(t[:60], y[:60], FIXED)
    upd, state = update_history(part.state, t[60:], y[60:])
    np.testing.assert_allclose(upd.filtered_kg, full.filtered_kg[60:], rtol=1e-12)
    np.testing.assert_allclose(upd.filtered_sd_kg, full.filtered_sd_kg[60:], rtol=1e-12)
    assert state.t_s == full.state.t_s and state.r_kg2 == full.state.r_kg2
    np.testing.assert_allclose(state.mean, full.state.mean, rtol=1e-12)
    np.testing.assert_allclose(state.cov, full.state.cov, rtol=1e-12)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(cuts=st.lists(st.integers(0, 120), max_size=6), trend=st.booleans())
def test_live_updates_in_chunks_equal_one_call(cuts, trend):
    t, y, _, _ = _synthetic(4)
    start = filter_history(t[:20], y[:20], HistoryParams(trend=trend)).state
    t_new, y_new = t[20:], y[20:]
    whole, end_whole = update_history(start, t_new, y_new)
    bounds = [0, *sorted(c for c in cuts if c <= t_new.size), t_new.size]
    state, parts = start, []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        upd, state = update_history(state, t_new[a:b], y_new[a:b])
        parts.append(upd)
    np.testing.assert_array_equal(np.concatenate([u.filtered_kg for u in parts]), whole.filtered_kg)
    np.testing.assert_array_equal(np.concatenate([u.outlier_prob for u in parts]), whole.outlier_prob)
    assert state == end_whole


def test_live_update_flags_a_zero_and_a_double_on_arrival():
    t, y, truth, _ = _synthetic(6)
    state = filter_history(t, y).state
    now = state.t_s
    upd, new_state = update_history(state, [now + 3600, now + 7200, now + 10800], [0.0, 1250.0, 627.0])
    assert list(upd.flags) == ["outlier", "outlier", "ok"]
    assert upd.outlier_prob[0] == 1.0 and upd.outlier_prob[1] > 0.99 and upd.outlier_prob[2] < 0.1
    # The outliers did not move the estimate; the good pass moved it a little towards itself.
    assert upd.filtered_kg[0] == upd.filtered_kg[1] == pytest.approx(state.level_kg, abs=0.5)
    assert state.level_kg < new_state.level_kg < 627.0 or 627.0 < new_state.level_kg < state.level_kg
    assert abs(new_state.level_kg - truth[-1]) < 15
    one, same = update_history(state, now + 3600, 0.0)
    assert one.flags.shape == (1,) and one.filtered_kg[0] == upd.filtered_kg[0]
    none, unchanged = update_history(state, [], [])
    assert none.flags.shape == (0,) and unchanged == state
    with pytest.raises(ValueError, match="time order"):
        update_history(state, now - 1.0, 600.0)
    assert filter_history(T0 + np.arange(3.0), np.zeros(3)).state is None


# --- daily weights, trend, alerts -------------------------------------------------------------


def test_daily_weights_use_ok_passes_and_the_farm_day():
    midnight = dt.datetime(2024, 3, 1, tzinfo=dt.UTC).timestamp()
    # 22:30 and 23:30 UTC on 1 March are 00:30 / 01:30 on 2 March at UTC+2.
    t = midnight + np.array([6, 7, 8, 22.5, 23.5, 30]) * 3600
    y = np.array([600.0, 604, 1200, 610, 612, 620])
    flags = np.array(["ok", "ok", "outlier", "ok", "ok", "ok"])
    utc = daily_weights(t, y, flags)
    assert utc == [
        DailyWeight(dt.date(2024, 3, 1), np.median([600, 604, 610, 612]), 4),
        DailyWeight(dt.date(2024, 3, 2), 620.0, 1),
    ]
    local = daily_weights(t, y, flags, tz_offset_s=2 * 3600)
    assert [(d.day.day, d.robust_kg, d.n_passes) for d in local] == [(1, 602.0, 2), (2, 612.0, 3)]


def test_daily_huber_is_robust_to_missed_outliers():
    rng = np.random.default_rng(8)
    midnight = dt.datetime(2024, 3, 1, tzinfo=dt.UTC).timestamp()
    t = midnight + rng.uniform(0.05, 0.95, 30) * DAY
    y = 600 + rng.normal(0, 5, 30)
    y[:3] = 700.0  # three passes the filter missed
    flags = np.full(30, "ok")
    (med,) = daily_weights(t, y, flags)
    (hub,) = daily_weights(t, y, flags, method="huber")
    assert abs(med.robust_kg - 600) < 3 and abs(hub.robust_kg - 600) < 3
    with pytest.raises(ValueError, match="method"):
        daily_weights(t, y, flags, method="mean")
    with pytest.raises(ValueError, match="flags must be"):
        daily_weights(t, y, np.ones(30, dtype=bool))


def _daily(seed, n_days=60, base=600.0, sd=4.0, loss_from=None, loss_fraction=0.08):
    rng = np.random.default_rng(seed)
    days = [dt.date(2024, 1, 1) + dt.timedelta(days=i) for i in range(n_days)]
    kg = base + rng.normal(0, sd, n_days)
    if loss_from is not None:
        ramp = np.clip((np.arange(n_days) - loss_from) / 7.0, 0, 1)
        kg *= 1 - loss_fraction * ramp
    return days, kg


def test_genuine_loss_over_a_week_raises_one_alert():
    days, kg = _daily(1, loss_from=30)
    alerts = weight_loss_alerts(days, kg)
    assert len(alerts) == 1
    (a,) = alerts
    assert isinstance(a, Alert)
    assert dt.date(2024, 2, 1) <= a.end_day <= dt.date(2024, 2, 10)
    assert 0.05 < a.loss_fraction < 0.11 and a.loss_kg > 30


@pytest.mark.parametrize("seed", range(10))
def test_noise_alone_raises_no_alert(seed):
    # Daily weights with 4 kg noise (0.7 %), one mis-weighed day 4 % low.
    days, kg = _daily(seed, n_days=120)
    kg[60] *= 0.96
    assert weight_loss_alerts(days, kg) == []


def test_alert_share_and_window_are_configurable():
    days, kg = _daily(2, loss_from=30, loss_fraction=0.04)
    assert weight_loss_alerts(days, kg) == []
    assert len(weight_loss_alerts(days, kg, max_loss_fraction=0.03)) == 1
    # The same 4 % over 7 days is 4/7*3 ~ 1.7 % over a 3-day window.
    assert weight_loss_alerts(days, kg, window_days=3, max_loss_fraction=0.03) == []
    with pytest.raises(ValueError, match="max_loss_fraction"):
        weight_loss_alerts(days, kg, max_loss_fraction=5)
    with pytest.raises(ValueError, match="increasing"):
        weight_loss_alerts(days[::-1], kg)


def test_end_to_end_passes_to_alert():
    # Cow passes, 2 a day, 1.5 % pass noise and 25 % bad passes; 8 % loss in the week from day 40.
    rng = np.random.default_rng(21)
    n_days, per_day = 70, 2
    t_days = np.sort(rng.uniform(0, n_days, n_days * per_day))
    truth = 600 * (1 - 0.08 * np.clip((t_days - 40) / 7, 0, 1))
    y = truth + rng.normal(0, 9, t_days.size)
    bad = rng.random(t_days.size) < 0.25
    y[bad] = np.where(rng.random(bad.sum()) < 0.5, 0.0, 2 * truth[bad])
    t = T0 + t_days * DAY
    res = filter_history(t, y)
    days = daily_weights(t, y, res.flags)
    alerts = weight_loss_alerts([d.day for d in days], [d.robust_kg for d in days])
    assert len(alerts) == 1
    first_day = dt.datetime.fromtimestamp(T0, dt.UTC).date()
    assert 40 <= (alerts[0].end_day - first_day).days <= 50
    # Before the loss, nothing: the first 40 days alone raise no alert.
    early = [d for d in days if (d.day - first_day).days < 40]
    assert weight_loss_alerts([d.day for d in early], [d.robust_kg for d in early]) == []


def test_trend_recovers_a_known_slope_robustly():
    days = np.arange(20.0)
    kg = 500 + 0.8 * days + np.random.default_rng(4).normal(0, 0.5, 20)
    assert trend_kg_per_day(days, kg) == pytest.approx(0.8, abs=0.25)
    kg_bad = kg.copy()
    kg_bad[-2] -= 40  # one mis-weighed day in the window
    assert trend_kg_per_day(days, kg_bad) == pytest.approx(0.8, abs=0.4)
    # Only the last 7 days count: a drop before the window does not show.
    kg_step = kg.copy()
    kg_step[:10] += 30
    assert trend_kg_per_day(days, kg_step) == pytest.approx(0.8, abs=0.25)
    assert np.isnan(trend_kg_per_day(days[:2], kg[:2]))
    dates = [dt.date(2024, 5, 1) + dt.timedelta(days=int(d)) for d in days]
    assert trend_kg_per_day(dates, kg) == trend_kg_per_day(days, kg)


def test_core_imports_without_bus_or_file_libraries():
    code = (
        "import sys\n"
        "for m in ('zenoh', 'mcap', 'rerun', 'serial'):\n"
        "    sys.modules[m] = None\n"
        "import services.store.history, services.store.weighings_csv\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
