"""The default estimator against the crossing simulator's ground truth (a regression guard).

The bar is the project's target for the whole pipeline (APE <= 0.5 %, MPE <= 2 %); on the true
alone-full intervals the estimator alone must meet it with room to spare.
"""

from dataclasses import replace

import numpy as np
import pytest

from services.acquire.simulator import SimParams, simulate_crossing, simulate_session
from services.estimate.core import DEFAULT_METHOD, estimate


def _alone(session, cow):
    a, b = max(cow.alone_full_s, key=lambda iv: iv[1] - iv[0])
    r = session.rate_hz
    return session.force_kg[int(np.ceil(a * r)) : int(np.floor(b * r)) + 1]


@pytest.mark.parametrize("rate", [50.0, 100.0, 200.0])
def test_default_method_meets_target_on_simulated_sessions(rate):
    params = replace(SimParams(), rate_hz=rate)
    errs, statuses = [], []
    for seed in range(500, 508):
        s = simulate_session(seed, 12, params)
        for c in s.cows:
            if not c.alone_full_s:
                continue
            est = estimate(_alone(s, c), s.rate_hz, DEFAULT_METHOD)
            assert est.status != "unweighable"
            errs.append(abs(est.weight_kg - c.weight_kg) / c.weight_kg * 100)
            statuses.append(est.status)
    errs = np.array(errs)
    ok = np.array(statuses) == "ok"
    assert errs.size > 80
    assert errs.mean() < 0.25
    assert errs[ok].max() < 1.0
    assert errs.max() < 2.5


@pytest.mark.parametrize("speed", [0.4, 0.8, 1.1])
def test_beats_plain_mean_at_every_speed(speed):
    d, m = [], []
    for seed in range(12):
        s = simulate_crossing(seed, 650.0, speed)
        x = _alone(s, s.cows[0])
        d.append(abs(estimate(x, s.rate_hz).weight_kg - 650.0))
        m.append(abs(estimate(x, s.rate_hz, "mean").weight_kg - 650.0))
    assert np.mean(d) < 0.5 * np.mean(m)
