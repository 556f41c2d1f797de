"""A lone pass's plateau that lasts too long for her pace holds two cows (``_two_walked``).

A cow walking alone carries her whole weight for about (platform - hoof spacing) / speed and
her front pair alone for hoof spacing / speed, so the ratio of the two is the scale's and the
herd's; two cows walking one behind the other, one of them unread, whose "2"s and overlap
no transient parted, make one plateau about three times as long. Development sessions (seeds <
1000); each test checks the truth before the crossings.
"""

from __future__ import annotations

import pytest

from services.acquire.simulator import SimParams, make_herd, simulate_session
from services.evaluation import ALT_PHYSICS
from services.segment.crossings import Segmenter, SegmenterParams
from tests.segment.test_crossings import _feed, _sim_crossings


def _alone_overlap(c, s, cow) -> float:
    a, b = (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9
    return sum(max(0.0, min(b, y) - max(a, x)) for x, y in cow.alone_full_s)


def _segment(seed, state=None, **segmenter):
    """Development session ``seed`` of herd 26, group 8, alt physics, from learned ``state``."""
    herd = make_herd(26, 54)[48:54]
    s = simulate_session(seed, n_cows=6, params=SimParams(**ALT_PHYSICS), herd=herd)
    seg = Segmenter(SegmenterParams(rate_hz=s.rate_hz, **segmenter), dict(herd).get)
    if state is not None:
        seg.restore_learned(state)
    out = _feed(seg, s) + seg.flush()
    return s, out, seg.learned_state()


def test_two_cows_walking_over_one_plateau_are_not_weighed_as_the_read_one():
    # Session 26081: cow 0 (704 kg, read, 0.23 m/s) walks off as cow 1 (642 kg, unread,
    # 0.21 m/s) walks on behind her; "1+1" weighs like either, so one plateau (14 s) holds
    # both "2"s. It lasts 1.86 times her front pair's stage (6.6 s), where the lone passes
    # of the session before (26080), as a scale that weighs on learned them, gave 0.41-0.52.
    _, _, state = _segment(26080)
    assert len(state["lone_pace"]) >= 3 and max(state["lone_pace"]) < 0.6
    s, out, _ = _segment(26081, state)
    lead, follower = s.cows[0], s.cows[1]
    assert lead.tag_read_times_s and not follower.tag_read_times_s  # the situation
    assert follower.t_on_s < lead.t_off_s and max(b - a for a, b in lead.alone_full_s) > 2
    (c,) = [x for x in out if x.tag == lead.tag]
    assert c.status == "unweighable" and "two cows walked over it" in c.reason, c.reason
    # cold (nothing learned yet: she is the session's first cow), with one lone pass
    # learned, or with the check off, the plateau went on her tag, taken mostly from the
    # unread cow's alone stage
    one = {**state, "lone_pace": state["lone_pace"][:1]}  # one pass learned: not yet judged
    for before, kw in ((None, {}), (one, {}), (state, {"lone_pace_ratio": 0.0})):
        _, got, _ = _segment(26081, before, **kw)
        (w,) = [x for x in got if x.tag == lead.tag]
        assert w.status in ("ok", "long")
        assert _alone_overlap(w, s, follower) > _alone_overlap(w, s, lead)


def test_a_cow_that_stopped_is_not_taken_for_two():
    # Development session 38080: cows 0-4 walk over alone (their paces are learned), cow 5
    # (516 kg) stops on the platform, alone 59.78-66.86 s: her plateau lasts more than
    # three times the learned ratio, but the load stands still on it.
    s, out = _sim_crossings(38080, 38, 8)
    cow = s.cows[5]
    assert cow.kind == "stop" and all(c.kind == "single" for c in s.cows[:5])
    (c,) = [x for x in out if x.tag == cow.tag]
    assert c.status == "long" and _alone_overlap(c, s, cow) > 6
    # without the stillness test she is refused as two cows: the plateau is long enough
    _, strict = _sim_crossings(38080, 38, 8, lone_still_rel=1e-4)
    (d,) = [x for x in strict if x.tag == cow.tag]
    assert d.status == "unweighable" and "two cows walked over it" in d.reason


def test_the_lone_paces_are_carried_in_the_learned_state():
    seg = Segmenter(SegmenterParams(), lambda tag: None)
    state = {"version": seg.learned_state()["version"], "read_phases": [], "lone_swing": [],
             "lone_below_kg": {}, "lone_pace": [0.5, 0.6, 0.7]}
    seg.restore_learned(state)
    assert seg.learned_state()["lone_pace"] == [0.5, 0.6, 0.7]
    older = dict(state)
    del older["lone_pace"]  # a state saved before the paces were learned
    seg.restore_learned(older)
    assert seg.learned_state()["lone_pace"] == []
    with pytest.raises(ValueError, match="lone_pace"):
        seg.restore_learned({**state, "lone_pace": [float("nan")]})
    with pytest.raises(ValueError, match="lone_pace"):
        seg.restore_learned({**state, "lone_pace": "0.5"})


@pytest.mark.parametrize("field, value", [("lone_pace_ratio", 1.0), ("lone_pace_ratio", -1.0),
                                          ("lone_pace_ratio", float("inf")),
                                          ("lone_still_rel", 0.0), ("lone_still_rel", 1.0),
                                          ("lone_still_rel", float("nan"))])
def test_lone_pace_settings_are_checked(field, value):
    with pytest.raises(ValueError, match=field):
        SegmenterParams(**{field: value})
