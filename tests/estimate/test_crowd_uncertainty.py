"""In a crowd, a weight whose own uncertainty exceeds 2 % is not published (estimate.weigh).

The sessions are development sessions of the ``walkweigh evaluate`` layout (seeds < 1000),
segmented as ``evaluate`` does. Each test checks the truth (where the cow stood alone) before the
weights, so a simulator change shows as a broken premise, not as a pass.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.acquire.simulator import SimParams, make_herd, simulate_session
from services.estimate.weigh import CROWD_MAX_UNCERTAINTY_REL, weigh
from services.evaluation import _segment, protocol_references
from shared.config import Settings
from tests.segment.test_unread import _in_alone


def _session(seed: int, group: int, rep: int, params: SimParams | None = None):
    """Session ``(seed, group, rep)`` of the protocol and its crossings, as ``evaluate`` has them
    (on ``params``, default: our physics)."""
    herd = make_herd(seed, 54)
    refs = protocol_references(seed, herd)
    s = simulate_session(seed * 1000 + group * 10 + rep, n_cows=6, params=params or SimParams(),
                         herd=herd[group * 6:(group + 1) * 6])
    return s, _segment(s, refs, Settings())


def test_a_crowded_stretch_holding_a_neighbours_legs_gets_no_weight():
    # Session 8040: cow 3 (800 kg, fast) stood alone for 0.79 s only; her read cow's rule kept a
    # stretch after it, in the "1+1" of her hind pair and the front pair of cow 4, whose read was
    # missed (738 kg). Its mean is 5 % light and the load does not repeat with one gait.
    s, out = _session(8, 4, 0)
    cow = s.cows[3]
    c = next(c for c in out if c.tag == cow.tag)
    assert c.crowded and c.status == "ok" and not _in_alone(c, s, cow)  # the premise
    x = np.asarray(c.samples_kg)
    alone = weigh(x, c.rate_hz, c.status, "cycles")  # as if no other cow had been on
    assert alone.weight_kg is not None and abs(alone.weight_kg / cow.weight_kg - 1) > 0.02
    assert alone.uncertainty_kg > CROWD_MAX_UNCERTAINTY_REL * alone.weight_kg
    assert alone.status == "low_confidence"  # a lone pass keeps its weight, flagged
    est = weigh(x, c.rate_hz, c.status, "cycles", crowded=c.crowded)
    assert est.weight_kg is None and est.status == "unweighable"
    assert est.reason.startswith("in a crowd, ") and f"give {alone.weight_kg:.1f} +- " in est.reason


@pytest.mark.parametrize(("seed", "group", "rep"), [(8, 4, 0), (1, 2, 1), (5, 0, 2)])
def test_crowded_weights_inside_the_cows_alone_stage_are_kept(seed, group, rep):
    s, out = _session(seed, group, rep)
    by_tag = {cow.tag: cow for cow in s.cows}
    kept = 0
    for c in out:
        cow = by_tag.get(c.tag)
        if cow is None or not c.crowded or c.status == "unweighable" or not _in_alone(c, s, cow):
            continue
        est = weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, "cycles", crowded=True)
        assert est.weight_kg is not None, (c.tag, est.reason)
        assert abs(est.weight_kg / cow.weight_kg - 1) < 0.01
        kept += 1
    assert kept >= 1  # the sessions hold such weights


def test_the_rule_reads_the_estimators_uncertainty_not_its_method():
    # a steady load with noise: certain to a fraction of a per cent, kept in a crowd
    rng = np.random.default_rng(3)
    x = 650 + rng.normal(0, 2.0, 200)
    est = weigh(x, 100.0, "ok", "mean", crowded=True)
    assert est.weight_kg == pytest.approx(650, abs=1)
    # a stood-still cow ("long": plain mean) keeps her weight in a crowd as well
    assert weigh(x, 100.0, "long", "cycles", crowded=True).weight_kg is not None
    # an unweighable crossing stays without a weight, crowded or not
    assert weigh(x, 100.0, "unweighable", "cycles", crowded=True).weight_kg is None
