"""A lone-looking pass whose plateau holds a neighbour's stage that no transient marked.

When the next cow's read is missed and she swaps her front pair for this cow's within a stride,
no transient marks the change, and the "1+1" of the two cows weighs like one cow: the read cow's
plateau then runs into it, and her section, with one read, looks like a lone pass. The sessions
are development sessions of the ``walkweigh evaluate`` layout (seeds < 1000), segmented as
``evaluate`` does; each test checks the truth before the decision, so a simulator change shows as
a broken premise.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.estimate.core import DEFAULT_METHOD
from services.estimate.weigh import weigh
from services.segment.crossings import Segmenter, SegmenterParams
from tests.estimate.test_crowd_uncertainty import _session
from tests.segment.test_still_stage import _mine
from tests.segment.test_unread import _in_alone


@pytest.mark.parametrize("seed, group, rep", [(34, 8, 2), (23, 0, 1)])
def test_a_plateau_that_runs_into_an_unread_followers_stage_is_not_weighed(monkeypatch, seed, group, rep):
    # 34082: cow 0 (624 kg, 0.34 m/s, alone 9.28-11.06 s), cow 1 (698 kg) followed unread and
    # swapped legs with her; 23001: cow 0 (531 kg, 0.78 m/s, alone 1.0 s), cow 1 (537 kg) unread.
    s, out = _session(seed, group, rep)
    cow, follower = s.cows[0], s.cows[1]
    assert cow.tag_read_times_s and not follower.tag_read_times_s  # the premise
    assert cow.t_off_s > follower.t_on_s  # she shared the platform with the follower
    c = _mine(out, cow)
    assert c.status == "unweighable" and "a stage no transient marked" in c.reason, c.reason
    assert "lone_step_ratio 3" in c.reason
    monkeypatch.setattr(Segmenter, "_step_inside", lambda *args: None)
    s, out = _session(seed, group, rep)
    c = _mine(out, s.cows[0])  # the premise: without the check she gets the wrong weight
    assert c.status in ("ok", "long") and not _in_alone(c, s, cow)
    est = weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, DEFAULT_METHOD, c.crowded)
    assert est.weight_kg is not None and abs(est.weight_kg / cow.weight_kg - 1) > 0.02


def _inside_alone(seed: int) -> set[tuple[int, int, str]]:
    """(group, rep, tag) of every tagged pass of ``seed`` weighed inside the cow's alone stage."""
    got = set()
    for group in range(9):
        for rep in range(3):
            s, out = _session(seed, group, rep)
            by_tag = {cow.tag: cow for cow in s.cows}
            got |= {(group, rep, c.tag) for c in out if c.tag in by_tag and c.status != "unweighable"
                    and _in_alone(c, s, by_tag[c.tag])}
    return got


def test_passes_weighed_inside_their_alone_stage_are_not_refused(monkeypatch):
    # development seed 3 (27 sessions): the check takes no pass that was weighed where the cow
    # stood alone (lone cows walking, standing still, crowded ones)
    with_check = _inside_alone(3)
    monkeypatch.setattr(Segmenter, "_step_inside", lambda *args: None)
    without = _inside_alone(3)
    assert len(without) > 100  # the premise: most of the 162 passes
    assert without <= with_check


def test_lone_step_ratio_is_validated():
    for bad in (1.0, 0.5, -1.0, float("nan")):
        with pytest.raises(ValueError, match="lone_step_ratio"):
            SegmenterParams(lone_step_ratio=bad)
    SegmenterParams(lone_step_ratio=0.0)
