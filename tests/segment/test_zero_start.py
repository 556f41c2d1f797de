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


def _zeros_used(sess, chunk: int | None = None) -> list[float]:
    """The zero each weighed crossing of ``sess`` was taken from (raw load minus published), kg."""
    seg = Segmenter(SegmenterParams(rate_hz=sess.rate_hz), lambda tag: 650.0)
    for t, tag in zip(sess.tag_t_s, sess.tag_ids, strict=True):
        seg.add_tag(int(sess.t0_ns + t * 1e9), tag)
    step = chunk or sess.t_ns.size
    found = []
    for i in range(0, sess.t_ns.size, step):
        found += seg.add_samples(sess.t_ns[i : i + step], sess.force_kg[i : i + step])
    found += seg.flush()
    return [float(np.mean(sess.force_kg[c.start : c.end] - c.samples_kg))
            for c in found if c.status != "unweighable" and len(c.samples_kg)]


def test_the_zero_holds_no_part_of_a_landing_hoof():
    # The filtered load of a landing hoof stays below empty_threshold_kg for a filter window
    # and more before the platform counts as occupied; counted as empty, those samples had
    # put about half a kilogram of her into the zero (every weight 0.1 % light).
    params = SimParams(zero_offset_kg=15.0, drift_kg_per_h=0.0, noise_kg=0.5)
    for seed in range(6):
        sess = simulate_crossing(seed, weight_kg=650.0, speed_m_s=0.3 + 0.12 * seed, params=params)
        zeros = _zeros_used(sess)
        assert zeros, f"seed {seed}: the single cow was not weighed"
        # the zero is the mean of 1 s (start) to 5 s of 0.5 kg noise: within 0.1 kg of 15 kg
        assert all(abs(z - 15.0) < 0.1 for z in zeros), (seed, zeros)
        # and it does not depend on how the samples were chunked
        assert _zeros_used(sess, chunk=7) == zeros and _zeros_used(sess, chunk=333) == zeros
