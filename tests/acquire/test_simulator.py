"""Tests of the crossing simulator: determinism and the truth it reports."""

import numpy as np

from services.acquire.simulator import SimParams, simulate_crossing, simulate_session


def test_same_seed_same_output():
    a = simulate_session(3)
    b = simulate_session(3)
    np.testing.assert_array_equal(a.force_kg, b.force_kg)
    np.testing.assert_array_equal(a.tag_t_s, b.tag_t_s)
    assert a.tag_ids == b.tag_ids
    assert a.cows == b.cows


def test_alone_mean_equals_weight():
    s = simulate_crossing(0, 700.0, 0.4, SimParams(noise_kg=0.0, drift_kg_per_h=0.0))
    (a, b), = s.cows[0].alone_full_s
    m = (s.t_s >= a) & (s.t_s <= b)
    assert abs(s.force_kg[m].mean() - 700.0) < 0.02 * 700.0
