"""The very last look at a refused crowded pass takes the stretch between the reads when it swings with her gait.

At a tight walk no transient, swing change or slow-mean shift marks her "2", and the stretch
centred between her read and the next cow's (the antenna reads at about half her
step-on-to-hind-on time) is her alone stage; a lively cow's load there leaves the flatness
tolerance within every stride, so the flat test refused it. Averaged over
``swing_smooth_s`` it stays within (``_swings_only``): gait swings, not a pair of legs; and
with no flat load to show one stage, it must repeat with one gait (whole cycles uncertain by
at most ``between_reads_swing_sigma_rel``, 1 %). The
sessions are development sessions of the ``walkweigh evaluate`` layout (seed < 1000),
segmented with the true weights as references; each test checks the truth first, so a
simulator change shows as a broken premise.
"""

from __future__ import annotations

import pytest

from services.segment.crossings import SegmenterParams
from tests.segment.test_crossings import _sim_crossings
from tests.segment.test_level_cut import assert_weighed_by_the_rule
from tests.segment.test_unread import _in_alone


@pytest.mark.parametrize("sid, i", [(6011, 3), (38040, 1)])
def test_a_stretch_between_the_reads_that_swings_with_her_gait_is_weighed(sid, i):
    assert_weighed_by_the_rule(sid, i, "lies in a stage that weighs like her; its load leaves the "
                               "flatness tolerance by gait swings only",
                               between_reads_swing_sigma_rel=0)


def test_the_swinging_last_look_changes_no_crossing_another_look_weighed():
    s, out = _sim_crossings(6011, 6, 1)
    _, off = _sim_crossings(6011, 6, 1, between_reads_swing_sigma_rel=0)
    hers = s.cows[3].tag
    same = [(c.tag, c.start, c.end) for c in out if c.tag != hers]
    assert same == [(c.tag, c.start, c.end) for c in off if c.tag != hers]


def test_a_swinging_stretch_between_the_reads_that_does_not_repeat_with_one_gait_is_refused():
    # development session 2000: cow 3 (800 kg, 0.59 m/s) stood alone 0.91 s; the stretch
    # between the reads swings with her gait but reaches past her alone stage: whole cycles
    # give 810 +- 8.4 kg (1.04 %), 1.3 % heavy, over the 1 % bar
    s, out = _sim_crossings(2000, 2, 0)
    cow = s.cows[3]
    assert max(b - a for a, b in cow.alone_full_s) < 1.0  # the premise: not weighable
    c = next(c for c in out if c.tag == cow.tag)
    assert c.status == "unweighable", c.reason
    _, loose = _sim_crossings(2000, 2, 0, between_reads_swing_sigma_rel=0.5)
    c = next(c for c in loose if c.tag == cow.tag)
    assert c.status == "ok" and "by gait swings only" in c.reason, c.reason
    assert not _in_alone(c, s, cow) and c.samples_kg.mean() > 1.01 * cow.weight_kg


def test_between_reads_swing_sigma_rel_is_checked():
    with pytest.raises(ValueError, match="between_reads_swing_sigma_rel"):
        SegmenterParams(rate_hz=100.0, between_reads_swing_sigma_rel=1.0)
