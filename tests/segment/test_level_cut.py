"""A refused pass gets a last look that also cuts where the slow mean moves by the flatness tolerance.

In a crowd the next cow's front pair can step on as this cow's steps off: her "2" turns into
"1+1" with a change of a few per cent, which neither the transient detector nor the swing
change marks. The sessions are development sessions of the ``walkweigh evaluate`` layout
(seed < 1000), segmented with the true weights as references; each test checks the truth
first, so a simulator change shows as a broken premise.
"""

from __future__ import annotations

import pytest

from tests.segment.test_crossings import _sim_crossings
from tests.segment.test_unread import _in_alone


def assert_weighed_by_the_rule(sid: int, i: int, says: str, **off) -> None:
    """Cow ``i`` of development session ``sid``, weighable, is weighed in her alone stage
    within 1 % by the rule whose reason ``says`` so, and refused with the rule ``off``."""
    s, out = _sim_crossings(sid, sid // 1000, (sid % 1000) // 10)
    cow = s.cows[i]
    assert cow.tag_read_times_s and max(b - a for a, b in cow.alone_full_s) >= 1.0  # weighable
    c = next(c for c in out if c.tag == cow.tag)
    assert c.status == "ok" and _in_alone(c, s, cow), c.reason
    assert abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.01
    assert says in c.reason, c.reason
    _, refused = _sim_crossings(sid, sid // 1000, (sid % 1000) // 10, **off)
    c = next(c for c in refused if c.tag == cow.tag)
    assert c.status == "unweighable", c.reason


@pytest.mark.parametrize("sid, i", [(38000, 2), (34082, 3)])
def test_a_stage_end_only_the_slow_mean_shows_lets_her_be_weighed(sid, i):
    assert_weighed_by_the_rule(sid, i, "slow mean shifts by 5% too", level_cut=False)


def test_the_last_look_changes_no_crossing_another_look_weighed():
    # development session 38000: every other cow's crossing is the same with it off
    s, out = _sim_crossings(38000, 38, 0)
    _, off = _sim_crossings(38000, 38, 0, level_cut=False)
    hers = s.cows[2].tag
    same = [(c.tag, c.start, c.end) for c in out if c.tag != hers]
    assert same == [(c.tag, c.start, c.end) for c in off if c.tag != hers]
