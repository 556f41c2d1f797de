"""A crowded plateau that runs past the next cow's read: her alone stage lies between the reads.

In a crowd at a steady walk the stages around a cow's "2" ("1+1" of her and a neighbour) weigh
like her, and when neither her own step-on nor the next cow's shows as a rise, one plateau runs
from her read past the next cow's read. Neither end of her "2" is seen. With the antenna at
about half her step-on-to-hind-on phase, her read is as far after her step-on as the next cow's
is after hers, so the reads' middle is the middle of her alone stage. The sessions are
development sessions of the ``walkweigh evaluate`` layout (seeds < 1000), segmented as
``evaluate`` does; each test checks the truth before the decision.
"""

from __future__ import annotations

import collections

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
    c = _mine(out, s.cows[2])  # the premise: refused without it
    assert c.status == "unweighable" and "runs past the next cow's read" in c.reason


def test_every_pass_weighed_between_the_reads_weighs_like_her():
    # development seeds 2 and 4 (54 sessions): no weight from the rule more than 1 % off (on
    # seeds 1-40, 61 weights: all but 2 within 1 %, the worst 2.5 % off, a cow alone 0.86 s)
    found = 0
    for seed in (2, 4):
        refs = protocol_references(seed, make_herd(seed, 54))
        for group in range(9):
            for rep in range(3):
                s, out = _session(seed, group, rep)
                by_tag = {cow.tag: cow for cow in s.cows}
                for c in out:
                    if c.tag in by_tag and BETWEEN in c.reason and c.status != "unweighable":
                        found += 1
                        cow = by_tag[c.tag]
                        assert abs(_kg(c) / cow.weight_kg - 1) < 0.01, (seed, group, rep)
                        assert abs(c.samples_kg.mean() / refs[c.tag] - 1) <= 0.08
    assert found >= 3  # the premise: the rule is used there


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


def test_mid_read_phase_tol_is_validated():
    for bad in (-0.1, 0.5, 1.0, float("nan")):
        with pytest.raises(ValueError, match="mid_read_phase_tol"):
            SegmenterParams(mid_read_phase_tol=bad)
    SegmenterParams(mid_read_phase_tol=0.0)
