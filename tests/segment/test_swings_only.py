"""A look's stretch, refused as not flat only because of gait swings, is weighed after all.

The looks are the unmerged pieces' and the swing cut's. A heavy or lively cow standing alone
swings by 6-13 % of her weight within a stride, more than the flatness tolerance; averaged over
a quarter of a second the swing is gone, while a pair of legs stepping on or off stays. The
sessions are development sessions of the ``walkweigh evaluate`` layout (seed < 1000), segmented
with the true weights as references; each test checks the truth first, so a simulator change
shows as a broken premise.
"""

from __future__ import annotations

import pytest

from services.acquire.simulator import SimParams
from services.evaluation import PHYSICS, _owner
from services.segment.crossings import SegmenterParams
from tests.segment.test_crossings import _sim_crossings
from tests.segment.test_unread import _in_alone, _untagged


def _hers(out, cow):
    return next(c for c in out if c.tag == cow.tag)


@pytest.mark.parametrize("sid, i", [(18082, 4), (52022, 1), (37050, 4)])
def test_a_stretch_that_leaves_the_tolerance_only_by_gait_swings_is_weighed(sid, i):
    s, out = _sim_crossings(sid, sid // 1000, (sid % 1000) // 10)
    cow = s.cows[i]
    assert cow.tag_read_times_s and max(b - a for a, b in cow.alone_full_s) >= 1.0  # weighable
    c = _hers(out, cow)
    assert c.status == "ok" and _in_alone(c, s, cow), c.reason
    assert abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.01
    assert "by gait swings only" in c.reason
    # without the averaging the same stretch is refused: its load leaves the tolerance
    _, off = _sim_crossings(sid, sid // 1000, (sid % 1000) // 10, swing_smooth_s=0.0)
    c = _hers(off, cow)
    assert c.status == "unweighable" and "not one stage" in c.reason, c.reason


@pytest.mark.parametrize("sid, i, physics", [(1061, 4, "default"), (4040, 3, "default"),
                                              (23080, 4, "default"), (47001, 3, "alt")])
def test_the_unmerged_pieces_stretch_that_swings_only_by_gait_is_weighed(sid, i, physics):
    # The merged subsections do not weigh like her; the unmerged piece that does lies in her
    # alone stage but leaves the tolerance by her gait swings. The swing cut finds no stretch
    # that is flat either: without the averaging she is not weighed at all.
    params = SimParams(**PHYSICS[physics])
    s, out = _sim_crossings(sid, sid // 1000, (sid % 1000) // 10, params=params)
    cow = s.cows[i]
    assert cow.tag_read_times_s and max(b - a for a, b in cow.alone_full_s) >= 1.0  # weighable
    c = _hers(out, cow)
    assert c.status == "ok" and _in_alone(c, s, cow), c.reason
    assert abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.01
    assert c.reason.startswith("unmerged: ") and "by gait swings only" in c.reason, c.reason
    _, off = _sim_crossings(sid, sid // 1000, (sid % 1000) // 10, params=params,
                            swing_smooth_s=0.0)
    c = _hers(off, cow)
    assert c.status == "unweighable", c.reason


def test_it_does_not_take_an_unread_followers_plateau():
    # Development session 32030: cow 5's read is missed; she follows cow 4, whose stretch
    # found by the swing cut runs into cow 5's plateau. Cow 5 stays weighed without a tag, mostly
    # in her alone stage; with no unread cows weighed, cow 4 gets that stretch, mostly in her own.
    s, out = _sim_crossings(32030, 32, 3)
    cow4, cow5 = s.cows[4], s.cows[5]
    assert cow4.tag_read_times_s and not cow5.tag_read_times_s  # the premise
    assert _hers(out, cow4).status == "unweighable"
    unt = [c for c in _untagged(out)
           if _owner(s.cows, (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9) == 5]
    assert len(unt) == 1 and abs(unt[0].samples_kg.mean() / cow5.weight_kg - 1) < 0.01
    _, alone = _sim_crossings(32030, 32, 3, weigh_unread=False)
    c = _hers(alone, cow4)
    assert c.status == "ok" and "by gait swings only" in c.reason
    a, b = (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9
    assert _owner(s.cows, a, b) == 4  # most of it in her own alone stage


def test_it_does_not_take_a_stretch_that_starts_with_her_section():
    # Development session 9001: cow 2 (0.96 m/s) stands alone for 0.49 s, from 19.45 s; the
    # swing cut's stretch starts where her section does, at her read (18.49 s), in the "1+1"
    # of the previous cow's hind pair and her front pair, and swings only by her gait: weighed,
    # it was 4.7 % heavy. No transient or swing change marks the start of a "2" in it.
    s, out = _sim_crossings(9001, 9, 0)
    cow = s.cows[2]
    (a, b), = cow.alone_full_s
    assert b - a < 0.6 and cow.tag_read_times_s[0] < a - 0.8  # the premise
    c = _hers(out, cow)
    assert c.status == "unweighable" and "not one stage" in c.reason, c.reason


def test_it_does_not_start_after_her_hind_on_was_due():
    # Development session 25010: cow 4 is not read. Cow 3's swing cut stretch starts 2.8 times
    # as late after her step-on as her hind-on is due by the learned read phase: it is cow 4's.
    s, out = _sim_crossings(25010, 25, 1)
    cow3, cow4 = s.cows[3], s.cows[4]
    assert cow3.tag_read_times_s and not cow4.tag_read_times_s  # the premise
    assert _hers(out, cow3).status == "unweighable"
    # without the read phase's timing (hind_on_phase_tol=0) it is weighed on cow 4
    _, off = _sim_crossings(25010, 25, 1, hind_on_phase_tol=0.0)
    c = _hers(off, cow3)
    assert c.status == "ok" and _in_alone(c, s, cow4) and "by gait swings only" in c.reason


def test_swing_smooth_settings_are_validated():
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="swing_smooth_s"):
            SegmenterParams(swing_smooth_s=bad)
    for bad in (0.5, float("nan")):
        with pytest.raises(ValueError, match="swing_smooth_gain"):
            SegmenterParams(swing_smooth_gain=bad)
    SegmenterParams(swing_smooth_s=0.0, swing_smooth_gain=1.0)
