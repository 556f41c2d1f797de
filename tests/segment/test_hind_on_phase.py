"""A rise after a crowded cow's read, timed like her own hind-on, is not the next cow's step-on.

At a slow walk the overlap stages are as still as a cow's "2", so the swing does not tell her
own hind-on from the next cow's step-on; the learned read phase does. The session is a
development session of the ``walkweigh evaluate`` layout (seed < 1000), segmented with the true
weights as references; the test checks the truth first, so a simulator change shows as a
broken premise.
"""

from __future__ import annotations

import pytest

from services.segment.crossings import SegmenterParams
from tests.segment.test_crossings import _sim_crossings
from tests.segment.test_unread import _in_alone


def _hers(out, cow):
    return next(c for c in out if c.tag == cow.tag)


def test_her_own_hind_on_at_a_slow_walk_is_not_taken_for_the_next_cows_step_on():
    # Development session 7020: cow 3 (594 kg, 0.26 m/s) steps on at 34.0 s behind cow 2 (510
    # kg), is read at 36.8 s, and stands alone from her hind-on at 40.1 s to 42.8 s; cow 4 is
    # read at 45.7 s. Between her read and her hind-on the previous cow's hind pair and her
    # front pair weigh 570 kg ("1+1"), as still as her "2".
    s, out = _sim_crossings(7020, 7, 2)
    cow, prev, nxt = s.cows[3], s.cows[2], s.cows[4]
    assert cow.speed_m_s < 0.3 and cow.tag_read_times_s and nxt.tag_read_times_s  # the premise
    (a, b), = cow.alone_full_s
    assert cow.tag_read_times_s[0] < prev.t_off_s < a and b - a > 2.0
    c = _hers(out, cow)
    assert c.status == "ok" and _in_alone(c, s, cow), c.reason
    assert abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.01
    # her read lies at the scale's read phase of step-on to that rise; the next cow would
    # have taken 2.5 times as long as she did from her step-on to her read
    _, off = _sim_crossings(7020, 7, 2, hind_on_phase_tol=0.0)
    c = _hers(off, cow)
    assert c.status == "ok" and not _in_alone(c, s, cow)  # the premise: the "1+1" was weighed
    assert abs(c.samples_kg.mean() / cow.weight_kg - 1) > 0.03


def test_hind_on_phase_settings_are_validated():
    for bad in (1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="hind_on_phase_tol"):
            SegmenterParams(hind_on_phase_tol=bad)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="hind_on_read_ratio"):
            SegmenterParams(hind_on_read_ratio=bad)
    SegmenterParams(hind_on_phase_tol=0.0, hind_on_read_ratio=0.0)
