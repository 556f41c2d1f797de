"""The next read's margin, when the next cow's step-on was not seen, allows for the reader's latency.

A stretch must end her own step-on-to-read time before the next cow's read: in a crowd the next
cow walks at her pace, so she was on that long before her read. Either read can come up to
``read_step_on_margin_s`` late, so a stretch that misses the margin by less than that is kept
when it lies on one stage (flat, or swinging only by gait). The sessions are development
sessions of the ``walkweigh evaluate`` layout (seed < 1000), segmented with the true weights as
references; each test checks the truth first, so a simulator change shows as a broken premise.
"""

from __future__ import annotations

import re

import pytest

from services.acquire.simulator import SimParams
from services.evaluation import PHYSICS
from services.segment.crossings import SegmenterParams
from tests.segment.test_crossings import _sim_crossings
from tests.segment.test_unread import _in_alone

_SLACK_S = SegmenterParams().read_step_on_margin_s
_MARGIN = re.compile(r"ends ([\d.]+) s before the next cow's read, less than 1 x her own "
                     r"step-on-to-read time \(([\d.]+) s\)")


def _session(sid, physics, **segmenter):
    return _sim_crossings(sid, sid // 1000, (sid % 1000) // 10,
                          params=SimParams(**PHYSICS[physics]), **segmenter)


def _hers(out, cow):
    return next(c for c in out if c.tag == cow.tag)


def _short_of_margin_s(reason):
    """How far the stretch ended short of the margin, s, by the reason's own figures."""
    m = _MARGIN.search(reason)
    assert m, reason
    return float(m.group(2)) - float(m.group(1))


@pytest.mark.parametrize("sid, i, physics", [(5022, 0, "default"), (14060, 2, "default"),
                                              (1072, 4, "alt")])
def test_a_stretch_on_one_stage_short_of_the_margin_by_less_than_the_latency_is_weighed(sid, i,
                                                                                         physics):
    s, out = _session(sid, physics)
    cow = s.cows[i]
    assert cow.tag_read_times_s and max(b - a for a, b in cow.alone_full_s) >= 1.0  # weighable
    c = _hers(out, cow)
    assert c.status == "ok" and _in_alone(c, s, cow), c.reason
    assert abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.01
    assert "by at most the reader's latency" in c.reason
    assert 0 < _short_of_margin_s(c.reason) <= _SLACK_S
    # without the slack the same stretch is refused by the margin
    _, off = _session(sid, physics, unseen_latency_slack=False)
    c = _hers(off, cow)
    assert c.status == "unweighable" and "the next cow may be on" in c.reason, c.reason


@pytest.mark.parametrize("sid, i", [(2042, 3), (9071, 2), (29022, 3)])
def test_a_stretch_short_of_the_margin_that_is_not_on_one_stage_is_still_refused(sid, i):
    # Alt-physics cows alone for less than 0.5 s: the stretch after her hind-on misses the
    # margin by less than the latency, but it reaches into the next stage (weighed anyway,
    # 4.7 %, 8.8 % and 7.0 % off).
    s, out = _session(sid, "alt")
    cow = s.cows[i]
    assert cow.tag_read_times_s and max(b - a for a, b in cow.alone_full_s) < 0.5  # premise
    c = _hers(out, cow)
    assert c.status == "unweighable" and "the next cow may be on" in c.reason, c.reason
    assert 0 < _short_of_margin_s(c.reason) <= _SLACK_S
