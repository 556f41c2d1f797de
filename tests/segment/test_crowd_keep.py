"""A crowd's stretch is kept longer than min_alone_s while it stays one stage.

A crowded plateau's right end is sure (a transient: her front pair leaving, thesis §5.2), its
left end may hold the previous cow's overlap, so the crowd keeps the last ``min_alone_s - 2 *
edge_guard_s`` (0.8 s) before it. That stretch always ends at about the same phase of her gait
(a front hoof landing beyond the platform), and a slow cow's load swings slower than 0.8 s: its
mean is biased, high on our physics. Up to ``crowd_keep_max_rel`` times as much is kept when
the longer stretch still shows one stage. The sessions are development sessions of the
``walkweigh evaluate`` layout (seeds < 1000), segmented as ``evaluate`` does.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.acquire.simulator import SimParams
from services.estimate.core import DEFAULT_METHOD
from services.estimate.weigh import weigh
from services.segment.crossings import Segmenter, SegmenterParams
from tests.estimate.test_crowd_uncertainty import _session
from tests.segment.test_still_stage import _mine
from tests.segment.test_unread import _in_alone

LONGER = "s weighed (one stage)"
CROWD_KEEP = 80  # min_alone_s - 2 * edge_guard_s at 100 Hz: what a crowd kept before


def _kg(x: np.ndarray, c) -> float | None:
    return weigh(x, c.rate_hz, c.status, DEFAULT_METHOD, c.crowded).weight_kg


def _near_alone(c, s, cow) -> bool:
    """Her stretch ends where her alone stage does and starts at most 0.4 s before it.

    The right end is the crowd's, as before. The longer stretch can reach into her own
    hind-on: the true alone stage starts when her last hind hoof lifts off the floor, and the
    end of that stance carries little (on seeds 1-6, up to 0.35 s before it on the alt
    physics, 0.18 s with 60 % on the front legs, never on ours; none of those weights more
    than 0.2 % off).
    """
    a, b = (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9
    return any(x - 0.4 <= a and b <= y + 0.05 for x, y in cow.alone_full_s)


def _old_rule(monkeypatch) -> None:
    """The crowd's stretch as before: the last 0.8 s, however long the plateau."""
    monkeypatch.setattr(Segmenter, "_crowd_right", lambda self, ep, chosen: None)


def test_a_crowd_cow_alone_for_two_seconds_is_weighed_over_more_than_the_crowds_stretch(monkeypatch):
    # 1030: cow 3 (668 kg, 0.51 m/s) stood alone 26.53-28.47 s behind cow 2 and is weighed on
    # the right end of her plateau (her front pair leaving, then cow 4 far behind)
    s, out = _session(1, 3, 0)
    cow = s.cows[3]
    (a, b), = cow.alone_full_s
    assert b - a > 1.8 and cow.kind == "crowded"  # the premise
    c = _mine(out, cow)
    assert c.crowded and c.status == "ok" and LONGER in c.reason, c.reason
    x = np.asarray(c.samples_kg)
    assert x.size >= 1.5 * CROWD_KEEP and _in_alone(c, s, cow)
    assert abs(_kg(x, c) / cow.weight_kg - 1) < 0.002
    # the last 0.8 s of the same stretch, what was kept before: 1.1 % heavy
    assert _kg(x[-CROWD_KEEP:], c) / cow.weight_kg - 1 > 0.008
    _old_rule(monkeypatch)
    s, out = _session(1, 3, 0)
    c = _mine(out, s.cows[3])
    assert c.reason.endswith("crowded: only the rightmost min_alone_s-long stretch kept")
    assert np.asarray(c.samples_kg).size == CROWD_KEEP


@pytest.mark.parametrize("params, worst, old_mean", [
    (SimParams(), 0.005, 0.2),
    (SimParams(front_share=0.6), 0.01, 0.5),
])
def test_the_longer_stretch_takes_the_gait_bias_out(params, worst, old_mean):
    # development seeds 2 and 4 (54 sessions): every crowd cow weighed on a longer stretch,
    # against the last 0.8 s of that same stretch. Measured: on our physics (39 passes) the
    # last 0.8 s err +0.20 % on average (mean |error| 0.34 %, 14 passes beyond 0.5 %), the
    # longer stretches -0.04 % (0.07 %, the worst 0.41 %); with 60 % of the weight on the
    # front legs (18 passes) +0.66 % (0.83 %, the worst 2.3 %) against +0.04 % (0.16 %, 0.89 %)
    new, old = [], []
    for seed in (2, 4):
        for group in range(9):
            for rep in range(3):
                s, out = _session(seed, group, rep, params)
                by_tag = {cow.tag: cow for cow in s.cows}
                for c in out:
                    if c.tag not in by_tag or LONGER not in c.reason or c.status == "unweighable":
                        continue
                    x, kg = np.asarray(c.samples_kg), by_tag[c.tag].weight_kg
                    assert x.size > CROWD_KEEP and _near_alone(c, s, by_tag[c.tag]), c.reason
                    got, before = _kg(x, c), _kg(x[-CROWD_KEEP:], c)
                    assert got is not None
                    new.append(got / kg - 1)
                    if before is not None:
                        old.append(before / kg - 1)
    new, old = np.array(new), np.array(old)
    assert new.size >= 15 and old.size >= 15  # the premise: the rule is used there
    assert np.abs(new).max() < worst
    assert abs(new.mean()) < 0.001 and np.abs(new).mean() < np.abs(old).mean() / 3
    assert old.mean() > old_mean / 100  # the bias the longer stretch takes out


@pytest.mark.parametrize("bad", [0.5, float("inf"), float("nan"), "2"])
def test_crowd_keep_max_rel_is_checked(bad):
    with pytest.raises(ValueError, match="crowd_keep_max_rel"):
        SegmenterParams(crowd_keep_max_rel=bad)


def _follower_session():
    # 1062 with 60 % of the weight on the front legs: cow 5 (read missed) followed cow 4 off
    # the platform; a stage of one pair between them showed the change of cow
    s, out = _session(1, 6, 2, SimParams(front_share=0.6))
    (c,) = [c for c in out if c.tag is None and "followed" in c.reason]
    return s, c


def test_an_unread_follower_is_weighed_over_more_than_the_crowds_stretch(monkeypatch):
    s, c = _follower_session()
    cow = s.cows[5]
    assert not cow.tag_read_times_s and _in_alone(c, s, cow)  # the premise: hers, unread
    assert LONGER in c.reason, c.reason
    x = np.asarray(c.samples_kg)
    assert x.size >= 1.5 * CROWD_KEEP
    assert abs(_kg(x, c) / cow.weight_kg - 1) < 0.002
    assert _kg(x[-CROWD_KEEP:], c) / cow.weight_kg - 1 > 0.004  # before: 0.63 % heavy
    _old_rule(monkeypatch)
    _, c = _follower_session()
    assert LONGER not in c.reason and np.asarray(c.samples_kg).size == CROWD_KEEP
