"""A crowded cow whose "2" no transient bounds: the one still stretch that weighs like her.

The sessions are development sessions of the ``walkweigh evaluate`` layout (seeds < 1000),
segmented as ``evaluate`` does. Each test checks the truth (where the cow stood alone, how the
load swings) before the decision, so a simulator change shows as a broken premise.
"""

from __future__ import annotations

import numpy as np

from services.acquire.simulator import make_herd
from services.evaluation import protocol_references
from services.segment.crossings import Segmenter
from services.segment.detector import window_std
from tests.estimate.test_crowd_uncertainty import _session
from tests.segment.test_unread import _in_alone


def _mine(out, cow):
    (c,) = [c for c in out if c.tag == cow.tag]
    return c


def test_slow_crowd_cows_are_weighed_on_the_still_stretch_of_their_alone_stage(monkeypatch):
    # Development session 1001: five slow cows (0.24-0.36 m/s) in one unbroken crowd. Their
    # overlap stages swing by about 100 kg, each "2" is still. Cows 1 and 2 (alone 3.6 and
    # 3.0 s) were refused: no transient bounds their "2", and the swing cuts left a stretch
    # reaching into an overlap stage. (Cow 1's plateau also runs past cow 2's read: the
    # between-reads rule, tests/segment/test_between_reads.py, would weigh her first; off here.)
    monkeypatch.setattr(Segmenter, "_between_reads", lambda *args: None)
    s, out = _session(1, 0, 1)
    for k in (1, 2):
        cow = s.cows[k]
        c = _mine(out, cow)
        assert c.crowded and c.status == "ok" and "still stage" in c.reason, c.reason
        assert _in_alone(c, s, cow)
        assert abs(c.samples_kg.mean() / cow.weight_kg - 1) < 0.015
    monkeypatch.setattr(Segmenter, "_still_stage", lambda *args: None)
    s, out = _session(1, 0, 1)
    for k in (1, 2):  # the premise: nothing else weighs them
        assert _mine(out, s.cows[k]).status == "unweighable"


def test_a_cow_whose_overlap_stage_is_as_still_as_her_alone_stage_is_not_weighed_there(monkeypatch):
    # Development session 5050, cow 1 (562 kg, 0.31 m/s, alone 16.4-19.2 s): the "1+1" before
    # her "2" (the previous cow's hind pair and her front pair, 600 kg) weighs within 10 % of
    # her reference and is as still as her "2": which one is hers the still-stage look cannot
    # tell. Taking the stillest would weigh her 7 % heavy. (The reads can: her "2" lies midway
    # between her read and the next cow's, where the last look weighs her.)
    s, out = _session(5, 5, 0)
    cow = s.cows[1]
    ref = protocol_references(5, make_herd(5, 54))[cow.tag]
    i0, i1 = (int(t * s.rate_hz) for t in (cow.tag_read_times_s[0], s.cows[2].tag_read_times_s[0]))
    n = int(s.rate_hz)  # min_alone_s windows
    x = s.force_kg[i0:i1]
    sd = window_std(x, n)
    mean = np.convolve(x, np.ones(n) / n, "valid")
    like = np.abs(mean - ref) <= 0.1 * ref
    t = (i0 + np.arange(sd.size)) / s.rate_hz
    (a, b), = cow.alone_full_s
    inside, outside = like & (t >= a) & (t + 1 <= b), like & ((t + 1 <= a) | (t >= b))
    j = int(np.argmin(np.where(outside, sd, np.inf)))
    assert sd[j] < 1.5 * sd[inside].min() and mean[j] > 1.05 * cow.weight_kg  # the premise
    c = _mine(out, cow)
    assert "still stage" not in c.reason
    # what weighs her is the stretch between her read and the next cow's, inside her "2"
    assert "last look" in c.reason and _in_alone(c, s, cow), c.reason
    monkeypatch.setattr(Segmenter, "_last_between_reads", lambda *args: None)
    s, out = _session(5, 5, 0)
    c = _mine(out, s.cows[1])  # the still stage did not take the "1+1"; the slow-mean look, after
    assert "still stage" not in c.reason  # it, may weigh her, inside her "2"
    assert c.status == "unweighable" or _in_alone(c, s, s.cows[1]), c.reason
