"""Two full-weight plateaus under one read: the first is hers when she came on first.

A lone cow walks "1" - "2" - "1"; "2" - "1" - "2" under one read is two cows, one of them unread.
When the read cow stepped onto an empty platform and only her front pair was on before her read
(the antenna reads after the step-on), the first plateau is her "2" and the second a cow that
followed her unread. When an unread cow stood on the platform before her read, the first
full-weight stretch after her read can be their "1+1", and no such choice is made. The sessions
are development sessions of the ``walkweigh evaluate`` layout (seeds < 1000).
"""

from __future__ import annotations

from services.acquire.simulator import SimParams, make_herd, simulate_session
from services.evaluation import ALT_PHYSICS, _segment, protocol_references
from services.segment.crossings import Segmenter
from shared.config import Settings
from tests.estimate.test_crowd_uncertainty import _session
from tests.segment.test_still_stage import _mine
from tests.segment.test_unread import _in_alone

FIRST_ON = "she came on first"


def test_the_first_of_two_plateaus_is_hers_when_she_came_on_first(monkeypatch):
    # 10062: cow 0 (609 kg, read at 6.36 s, alone 7.37-8.49 s) came onto the empty platform;
    # cow 1 (691 kg) followed her unread, and her "2" came after one pair of legs
    s, out = _session(10, 6, 2)
    cow, follower = s.cows[0], s.cows[1]
    assert not follower.tag_read_times_s and follower.t_on_s < cow.t_off_s  # the premise
    c = _mine(out, cow)
    assert c.status == "ok" and FIRST_ON in c.reason, c.reason
    assert _in_alone(c, s, cow) and abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.005
    untagged = [d for d in out if d.tag is None and d.status != "unweighable"]
    assert len(untagged) == 2 and any(_in_alone(d, s, follower) for d in untagged)
    monkeypatch.setattr(Segmenter, "_first_on", staticmethod(lambda *args: False))
    s, out = _session(10, 6, 2)
    assert _mine(out, s.cows[0]).status == "unweighable"  # the premise: refused without it


def test_no_such_choice_when_an_unread_cow_stood_there_before_her_read():
    # alt 25071: cow 3 (unread) stood alone before cow 4's read; after the read the first
    # full-weight stretch is their "1+1" (4 % heavier than she is), her "2" the second
    seed, group, rep = 25, 7, 1
    herd = make_herd(seed, 54)
    s = simulate_session(seed * 1000 + group * 10 + rep, n_cows=6, params=SimParams(**ALT_PHYSICS),
                         herd=herd[group * 6:(group + 1) * 6])
    cow, leader = s.cows[4], s.cows[3]
    assert not leader.tag_read_times_s and leader.alone_full_s[0][1] < cow.tag_read_times_s[0]
    c = _mine(_segment(s, protocol_references(seed, herd), Settings()), cow)
    assert FIRST_ON not in c.reason
    assert c.status == "unweighable" or _in_alone(c, s, cow)
