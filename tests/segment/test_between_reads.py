"""A crowded plateau that runs past the next cow's read: her alone stage lies between the reads.

In a crowd at a steady walk the stages around a cow's "2" ("1+1" of her and a neighbour) weigh
like her, and when neither her own step-on nor the next cow's shows as a rise, one plateau runs
from her read past the next cow's read. Neither end of her "2" is seen. With the antenna at
about half her step-on-to-hind-on phase, her read is as far after her step-on as the next cow's
is after hers, so the reads' middle is the middle of her alone stage; a crowded pass every
other rule refused gets that stretch as a last look when the load there shows one stage that
weighs like her. The sessions are
development sessions of the ``walkweigh evaluate`` layout (seeds < 1000), segmented as
``evaluate`` does; each test checks the truth before the decision.
"""

from __future__ import annotations

import collections
import dataclasses
import types

import numpy as np
import pytest

from services.acquire.simulator import make_herd
from services.estimate.core import DEFAULT_METHOD
from services.estimate.weigh import weigh
from services.evaluation import protocol_references
from services.segment.crossings import Segmenter, SegmenterParams, Subsection
from tests.estimate.test_crowd_uncertainty import _session
from tests.segment.test_still_stage import _mine
from tests.segment.test_unread import _in_alone

BETWEEN = "centred between her read and the next cow's"
LAST = "last look: the min_alone_s-long stretch centred between"


def _kg(c) -> float:
    est = weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, DEFAULT_METHOD, c.crowded)
    assert est.weight_kg is not None
    return est.weight_kg


def test_a_plateau_past_the_next_read_is_weighed_between_the_reads(monkeypatch):
    # 1030: cow 2 (0.55 m/s, read at 20.87 s, alone 22.24-23.84 s), cow 3 read at 25.03 s;
    # one plateau runs from her read past cow 3's
    s, out = _session(1, 3, 0)
    cow, nxt = s.cows[2], s.cows[3]
    (a, b), = cow.alone_full_s
    mid = (cow.tag_read_times_s[0] + nxt.tag_read_times_s[0]) / 2
    assert b - a >= 1.0 and abs(mid - (a + b) / 2) < 0.15  # the premise
    c = _mine(out, cow)
    assert c.crowded and c.status == "ok" and BETWEEN in c.reason, c.reason
    assert _in_alone(c, s, cow) and abs(_kg(c) / cow.weight_kg - 1) < 0.005
    monkeypatch.setattr(Segmenter, "_between_reads", lambda *args: None)
    s, out = _session(1, 3, 0)
    c = _mine(out, s.cows[2])  # the premise: refused there without it; the last looks after
    assert "runs past the next cow's read" in c.reason  # it do not find her alone stage
    assert not (c.status == "ok" and _in_alone(c, s, s.cows[2])), c.reason


def test_every_pass_weighed_between_the_reads_weighs_like_her():
    # development seeds 2 and 4 (54 sessions): no weight from either rule more than 1 % off (on
    # seeds 1-40, 61 weights from the first: all but 2 within 1 %, the worst 2.5 % off, a cow
    # alone 0.86 s; 79 from the last look, both physics: all but 1 within 1 %, the worst 1.2 %)
    found = 0
    for seed in (2, 4):
        refs = protocol_references(seed, make_herd(seed, 54))
        for group in range(9):
            for rep in range(3):
                s, out = _session(seed, group, rep)
                by_tag = {cow.tag: cow for cow in s.cows}
                for c in out:
                    if c.tag in by_tag and (BETWEEN in c.reason or LAST in c.reason) and c.status != "unweighable":
                        found += 1
                        cow = by_tag[c.tag]
                        assert abs(_kg(c) / cow.weight_kg - 1) < 0.01, (seed, group, rep)
                        assert abs(c.samples_kg.mean() / refs[c.tag] - 1) <= 0.08
    assert found >= 3  # the premise: the rule is used there


def test_a_refused_slow_crowded_pass_is_weighed_between_the_reads_as_a_last_look(monkeypatch):
    # 1001: cow 3 (0.25 m/s, read at 29.78 s, alone 33.36-35.89 s) in a slow crowd: no merged
    # stretch weighs like her (the closest 15 % heavy over 3.5 s), the swing cuts' stretch
    # leaves 5 % of its median and no still stage stands out
    s, out = _session(1, 0, 1)
    cow = s.cows[3]
    (a, b), = cow.alone_full_s
    mid = (cow.tag_read_times_s[0] + s.cows[4].tag_read_times_s[0]) / 2
    assert b - a >= 1.0 and a + 0.4 < mid < b - 0.4  # the premise
    c = _mine(out, cow)
    assert c.crowded and c.status == "ok" and LAST in c.reason, c.reason
    # 0.8 s is a third of her 2.25 s stride: within 1 %, not the 0.5 % of a whole cycle
    assert _in_alone(c, s, cow) and abs(_kg(c) / cow.weight_kg - 1) < 0.01
    monkeypatch.setattr(Segmenter, "_last_between_reads", lambda *args: None)
    s, out = _session(1, 0, 1)
    assert _mine(out, s.cows[3]).status == "unweighable"  # the premise: refused without it


def test_the_last_look_needs_one_stage_between_the_reads(monkeypatch):
    # 40051: cow 1 (0.68 m/s, alone 10.58-11.59 s) and cow 2, slower (0.61 m/s), on at 11.59 s:
    # the reads' middle falls late, and the stretch there reaches into "2+1"; its load leaves
    # the flatness tolerance 3.5 times over. Without the bar she would be weighed 3.7 % heavy.
    s, out = _session(40, 5, 1)
    cow = s.cows[1]
    c = _mine(out, cow)
    assert c.status == "unweighable" and LAST not in c.reason, c.reason
    orig = Segmenter._last_between_reads

    def loose(self, *args):
        self.params = dataclasses.replace(self.params, between_reads_flat_ratio=10.0)
        return orig(self, *args)

    monkeypatch.setattr(Segmenter, "_last_between_reads", loose)
    s, out = _session(40, 5, 1)
    c = _mine(out, s.cows[1])  # the premise: the bar is what refuses her
    assert LAST in c.reason and not _in_alone(c, s, cow) and abs(_kg(c) / cow.weight_kg - 1) > 0.02


def _segmenter(phases: list[float], tol: float = 0.2) -> Segmenter:
    seg = Segmenter(SegmenterParams(mid_read_phase_tol=tol))
    seg._phases = collections.deque(phases)
    return seg


def test_the_stretch_is_centred_only_when_the_antenna_reads_near_half_the_phase():
    plateau = Subsection(100, 900, "peak", "clip", 600.0, 10.0, 110, 890)
    got = _segmenter([0.45, 0.5, 0.55])._between_reads(plateau, 200, 800)
    keep = got.core_end - got.core_start
    assert keep == 80 and (got.core_start + got.core_end) // 2 == 500  # 0.8 s at 100 Hz
    for phases in ([], [0.1], [0.75]):  # not learned, read at the step-on, near the hind-on
        assert _segmenter(phases)._between_reads(plateau, 200, 800) is None
    assert _segmenter([0.5], tol=0.0)._between_reads(plateau, 200, 800) is None  # off
    assert _segmenter([0.5])._between_reads(plateau, None, 800) is None  # no read of hers
    short = Subsection(100, 900, "peak", "clip", 600.0, 10.0, 480, 890)
    assert _segmenter([0.5])._between_reads(short, 200, 800) is None  # the core starts later


def test_no_last_look_when_the_section_holds_two_cows():
    # two plateaus that weigh like her with two cows' legs between (the next cow's read was
    # missed): the reads' middle may be the unread cow, and the first look's refusal stands
    seg = _segmenter([0.5])
    her, both, other = (Subsection(a, a + 200, "peak", "peak", kg, 10.0, a + 10, a + 190)
                        for a, kg in ((100, 600.0), (300, 1000.0), (500, 610.0)))
    d = (None, "2 plateaus separated by two cows", [her, both, other], True, 1100, 0.0, [])
    assert seg._between_reads(other, 100, 1100) is not None  # the reads' middle is in "other"
    assert seg._last_between_reads(types.SimpleNamespace(sec_left="empty"), 1100, 600.0, 100, d) is None


def test_the_settings_are_validated():
    for bad in (-0.1, 0.5, 1.0, float("nan")):
        with pytest.raises(ValueError, match="mid_read_phase_tol"):
            SegmenterParams(mid_read_phase_tol=bad)
    SegmenterParams(mid_read_phase_tol=0.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="between_reads_flat_ratio"):
            SegmenterParams(between_reads_flat_ratio=bad)
