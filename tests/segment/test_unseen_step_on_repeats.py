"""A stretch that ends just inside her step-on-to-read time is weighed when it repeats with one gait.

When the next cow's step-on is not seen (it hides behind this cow's front pair leaving), the
stretch kept after her own hind-on must end one of her own step-on-to-read times before the
next cow's read: in a crowd the next cow walks at about her pace, so she was on that long
before her read. A next cow a little faster is on for less, and a fast cow alone for about a
second was refused for a few hundredths of a second. Down to ``unseen_step_on_near_rel`` (0.6)
of that time the stretch is now weighed when its whole-cycle estimate is as tight as one cow
alone gives (``unseen_step_on_max_sigma_rel``, 0.2 %); a stretch into which the next cow's
front pair came sums two gaits and is still refused. The sessions are development sessions
of the ``walkweigh evaluate`` layout (seeds < 1000), segmented as ``evaluate`` does.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.acquire.simulator import SimParams
from services.estimate.core import DEFAULT_METHOD
from services.estimate.weigh import weigh
from services.evaluation import ALT_PHYSICS
from services.segment.crossings import Segmenter, SegmenterParams
from tests.estimate.test_crowd_uncertainty import _session
from tests.segment.test_still_stage import _mine
from tests.segment.test_unread import _in_alone

TOO_NEAR = "less than 1 x her own step-on-to-read time"


def _kg(c) -> float | None:
    return weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, DEFAULT_METHOD, c.crowded).weight_kg


def _judged(monkeypatch, alone: bool) -> None:
    """Every stretch in the band judged alone (or not), whatever its cycles show."""
    monkeypatch.setattr(Segmenter, "_repeats", lambda self, ep, s, e: (alone, ""))


@pytest.mark.parametrize(("seed", "group", "rep", "k"), [(15, 4, 2, 3), (45, 8, 0, 0), (45, 8, 0, 2)])
def test_a_fast_cow_alone_for_a_second_is_weighed_when_her_stretch_repeats(monkeypatch, seed, group, rep, k):
    # 15042 cow 3 (0.87 m/s), 45080 cows 0 and 2 (0.63, 0.69 m/s): alone 1.01-1.02 s, a next
    # cow stepping on unseen; the stretch after her hind-on ends 0.6-1 x her own
    # step-on-to-read time before the next read (0.72 x for 15042 cow 3)
    s, out = _session(seed, group, rep)
    cow = s.cows[k]
    (a, b), = cow.alone_full_s
    assert b - a >= 1.0 and cow.kind == "crowded"  # the premise
    c = _mine(out, cow)
    assert c.status == "ok" and "repeats with one gait (whole cycles: " in c.reason, c.reason
    assert "next cow's step-on not seen" in c.reason
    assert _in_alone(c, s, cow)
    assert abs(_kg(c) / cow.weight_kg - 1) < 0.003
    # as before: refused
    _judged(monkeypatch, False)
    s, out = _session(seed, group, rep)
    c = _mine(out, s.cows[k])
    assert c.status == "unweighable", c.reason


@pytest.mark.parametrize(("seed", "group", "rep", "k"), [(29, 2, 2, 3), (9, 7, 1, 2), (2, 4, 2, 3)])
def test_a_stretch_holding_the_next_cows_front_pair_is_still_refused(monkeypatch, seed, group, rep, k):
    # alt physics, 29022 cow 3, 9071 cow 2, 2042 cow 3: fast cows alone 0.44-0.49 s only; the
    # 0.8 s after her hind-on runs into the "1+1" of her hind pair and the next cow's front
    # pair, and ends 0.79-0.95 x her step-on-to-read time before the next read
    params = SimParams(**ALT_PHYSICS)
    s, out = _session(seed, group, rep, params)
    cow = s.cows[k]
    assert max(y - x for x, y in cow.alone_full_s) < 0.5  # the premise
    c = _mine(out, cow)
    assert c.status == "unweighable", c.reason
    assert "does not repeat with one gait" in c.reason and TOO_NEAR in c.reason, c.reason
    # what the repeat test keeps out: judged alone, she gets a weight far off
    _judged(monkeypatch, True)
    s, out = _session(seed, group, rep, params)
    c = _mine(out, s.cows[k])
    assert c.status == "ok" and not _in_alone(c, s, s.cows[k])
    assert abs(_kg(c) / cow.weight_kg - 1) > 0.02


def test_the_reason_names_what_was_measured_when_no_whole_gait_cycle_was_found():
    # 1020 cow 4 (alone 0.48 s): a stretch in the band too short for a gait period; the cycles
    # estimate fell back to the plain mean, and the reason says so instead of naming whole cycles
    s, out = _session(1, 2, 0)
    c = _mine(out, s.cows[4])
    assert c.status == "unweighable", c.reason
    assert "does not repeat with one gait (no clear gait period, plain mean: " in c.reason, c.reason
    assert "whole cycles" not in c.reason and TOO_NEAR in c.reason


def test_the_band_ends_at_unseen_step_on_near_rel(monkeypatch):
    # with the band closed, 15042 cow 3 is refused as before, the repeat test is not asked
    calls = []
    real = Segmenter._repeats
    monkeypatch.setattr(Segmenter, "_repeats", lambda self, *a: calls.append(a) or real(self, *a))
    base = SegmenterParams.__init__

    def closed(self, *a, **kw):
        base(self, *a, **{**kw, "unseen_step_on_near_rel": 1.0})

    monkeypatch.setattr(SegmenterParams, "__init__", closed)
    s, out = _session(15, 4, 2)
    c = _mine(out, s.cows[3])
    assert c.status == "unweighable" and TOO_NEAR in c.reason, c.reason
    assert calls == []


@pytest.mark.parametrize(("kw", "name"), [
    ({"unseen_step_on_near_rel": -0.1}, "unseen_step_on_near_rel"),
    ({"unseen_step_on_near_rel": 0.9, "unseen_step_on_margin_rel": 0.8}, "unseen_step_on_near_rel"),
    ({"unseen_step_on_near_rel": float("nan")}, "unseen_step_on_near_rel"),
    ({"unseen_step_on_near_rel": "0.8"}, "unseen_step_on_near_rel"),
    ({"unseen_step_on_max_sigma_rel": 1.0}, "unseen_step_on_max_sigma_rel"),
    ({"unseen_step_on_max_sigma_rel": -0.001}, "unseen_step_on_max_sigma_rel"),
    ({"unseen_step_on_max_sigma_rel": None}, "unseen_step_on_max_sigma_rel"),
])
def test_the_band_settings_are_checked(kw, name):
    with pytest.raises(ValueError, match=name):
        SegmenterParams(**kw)
