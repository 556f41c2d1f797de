"""A recording that starts with the empty platform off zero is zeroed at once, not after minutes."""

import numpy as np

from services.acquire.simulator import SimParams, simulate_crossing
from services.segment.crossings import Segmenter, SegmenterParams


def test_an_offset_present_from_the_first_sample_does_not_bias_the_weight():
    params = SimParams(zero_offset_kg=15.0, drift_kg_per_h=0.0)
    errors = []
    for seed in range(5):
        sess = simulate_crossing(seed, weight_kg=650.0, speed_m_s=0.3, params=params)
        seg = Segmenter(SegmenterParams(rate_hz=sess.rate_hz), lambda tag: 650.0)
        for t, tag in zip(sess.tag_t_s, sess.tag_ids, strict=True):
            seg.add_tag(int(sess.t0_ns + t * 1e9), tag)
        found = seg.add_samples(sess.t_ns, sess.force_kg) + seg.flush()
        weighed = [c for c in found if c.status != "unweighable" and len(c.samples_kg)]
        assert weighed, f"seed {seed}: the single cow was not weighed"
        errors.append(np.mean(weighed[0].samples_kg) / 650.0 - 1)
    # 15 kg is 2.3 % of her weight: what is left of it must be well under the gait's own spread.
    assert max(abs(e) for e in errors) < 0.006, errors
