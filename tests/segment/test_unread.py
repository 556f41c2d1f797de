"""A cow whose tag read was missed, found in a read cow's section, is weighed without a tag.

The sessions are development sessions of the simulator (seeds < 1000), segmented with the true
weights as references. Each test checks the truth (whose read was missed, where she stood
alone) before the crossings, so a simulator change shows as a broken premise, not as a pass.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.acquire.simulator import SimParams
from services.estimate.core import DEFAULT_METHOD
from services.estimate.weigh import weigh
from services.segment.crossings import SegmenterParams
from services.segment.stream import SegmentStream
from shared.config import SegmentSettings
from tests.segment.test_crossings import _sim_crossings


def _in_alone(c, s, cow) -> bool:
    a, b = (c.t_start_ns - s.t0_ns) / 1e9, (c.t_end_ns - s.t0_ns) / 1e9
    return any(x - 0.01 <= a and b <= y + 0.01 for x, y in cow.alone_full_s)


def _untagged(out):
    return [c for c in out if c.tag is None and c.status != "unweighable"]


def _same(c, d) -> bool:
    """The same crossing, up to its index (an untagged one before it shifts the numbers)."""
    return (c.tag, c.status, c.start, c.end, c.t_on_ns, c.t_off_ns, c.reason.split("; an unread")[0]) == (
        d.tag, d.status, d.start, d.end, d.t_on_ns, d.t_off_ns, d.reason.split("; an unread")[0])


def _her_untagged_crossing(s, out, u, t):
    """The one untagged crossing inside unread cow ``u``'s alone stage, next to read cow ``t``."""
    assert not u.tag_read_times_s and t.tag_read_times_s  # the situation
    assert max(b - a for a, b in u.alone_full_s) >= 1.0  # she stood alone long enough
    mine = [c for c in _untagged(out) if _in_alone(c, s, u)]
    assert len(mine) == 1, [(c.tag, c.status, c.reason[:80]) for c in out]
    c = mine[0]
    assert c.tag_source == "none" and c.crowded and c.reason.startswith("no tag read: ")
    # her weight as published, not the plain mean of her 0.8 s: a slow cow's stride is longer,
    # and its phase moves a plain mean of less than a stride by about 1 % (24022: +1.03 %)
    kg = weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, DEFAULT_METHOD, c.crowded).weight_kg
    assert kg is not None and abs(kg / u.weight_kg - 1) < 0.01
    return c


@pytest.mark.parametrize(("session", "herd_seed", "group", "unread", "read", "role"), [
    # cow 5's read is missed; she follows cow 4 (read) off the platform: "2" of cow 4, her
    # hind pair, cow 5's front pair, cow 5's "2", her hind pair, empty
    (1062, 1, 6, 5, 4, "followed"),
    # cow 5 follows cow 4 closely ("1+1" of both weighs like cow 4, then "1+2" of two cows);
    # cow 4 led the episode; both plateaus weigh alike, so in the whole section she is
    # refused, and weighed on her own "2" once cow 5 is found
    (6071, 6, 7, 5, 4, "followed"),
    # cow 0 leads the episode unread; cow 1's read is the episode's first: their section
    # starts where cow 0 stepped on, and cow 0's "2" and cow 1's "1+1" weigh alike (672 / 678 kg)
    (2080, 2, 8, 0, 1, "led"),
    # cow 3 (703 kg) leads cow 4 (768 kg) unread, at a slow walk
    (3042, 3, 4, 3, 4, "led"),
])
def test_an_unread_cow_is_weighed_without_a_tag_in_her_alone_stage(session, herd_seed, group,
                                                                   unread, read, role):
    s, out = _sim_crossings(session, herd_seed, group)
    u, t = s.cows[unread], s.cows[read]
    c = _her_untagged_crossing(s, out, u, t)
    host = next(x for x in out if x.tag == t.tag)
    if role == "followed":
        assert u.t_on_s < t.t_off_s  # she came on before the read cow left
        assert f"followed {t.tag}" in c.reason
        assert host.crowded and "an unread cow followed her" in host.reason
        assert host.index + 1 == c.index and c.t_on_ns > host.t_on_ns  # published right after hers
    else:
        assert t.t_on_s < u.t_off_s  # the read cow came on before she left
        assert f"led {t.tag} onto the platform" in c.reason
        assert c.t_end_ns <= s.t0_ns + t.tag_read_times_s[0] * 1e9  # before the read cow's read
        assert host.index == c.index + 1 and host.t_on_ns == c.t_on_ns and host.t_off_ns > c.t_off_ns
        assert "an unread cow stood alone before her read" in host.reason
        # her weight, if any, is still taken after her own read
        if host.status != "unweighable":
            assert (host.t_start_ns - s.t0_ns) / 1e9 > t.tag_read_times_s[0]
    # without the rule she is not weighed
    _, off = _sim_crossings(session, herd_seed, group, weigh_unread=False)
    assert not [x for x in _untagged(off) if _in_alone(x, s, u)]
    if role == "followed":  # and the read cow's crossing is the same one
        before = next(x for x in off if x.tag == t.tag)
        if "judged again up to where the unread follower came on" in host.reason:
            # unless she was refused without it: then she is weighed in her own alone stage
            assert before.status == "unweighable" and host.status != "unweighable"
            assert _in_alone(host, s, t) and abs(host.samples_kg.mean() / t.weight_kg - 1) < 0.01
        else:
            assert _same(before, host)


@pytest.mark.parametrize(("session", "herd_seed", "group", "unread", "read", "sign"), [
    # cow 2 (572 kg) follows cow 1 (558 kg) off the platform: after cow 1's "2", a "1+2" of
    # both (838 kg), then cow 2's "2", of which a pair's share of the "1+2" (0.69), then her
    # hind pair: her "2" is the plateau her hind pair alone follows, not the heavier "1+2"
    (17021, 17, 2, 2, 1, "after a stage that weighs like that cow and one of two cows' legs"),
    # cow 2 (648 kg) follows cow 1 (615 kg), who follows cow 0: one plateau holds cow 1's
    # "2", the "1+1" of both and cow 2's "2" (they weigh alike), no stage between; its end
    # lies where cow 2's read was due
    (18022, 18, 2, 2, 1, "than the gap from the previous cow's read to hers allows"),
    # cow 1 (537 kg) follows cow 0 (531 kg), who came onto the empty platform first: one
    # plateau again, in which a stretch steps (the "1+1" of two straddling cows)
    (23001, 23, 0, 1, 0, "a change of cow no transient marked"),
])
def test_an_unread_follower_with_no_stage_between_her_and_the_read_cow_is_weighed(
        session, herd_seed, group, unread, read, sign):
    s, out = _sim_crossings(session, herd_seed, group)
    u, t = s.cows[unread], s.cows[read]
    # she came on before the read cow left, and left the platform empty behind her
    assert u.t_on_s < t.t_off_s and (unread == len(s.cows) - 1 or s.cows[unread + 1].t_on_s > u.t_off_s)
    c = _her_untagged_crossing(s, out, u, t)  # in her alone stage, within 1 %
    assert f"followed {t.tag}: " in c.reason and sign in c.reason
    host = next(x for x in out if x.tag == t.tag)
    if session == 17021:
        assert "1+2" in host.stages  # the situation
    else:  # no stage of one pair or of two cows' legs between the two cows' "2"
        assert "1+2" not in host.stages and "2+1" not in host.stages


def _judged_again_before_her_follower(s, out, t) -> None:
    """Read cow ``t`` was judged again before her unread follower, and weighed in her alone stage."""
    host = next(x for x in out if x.tag == t.tag)
    assert host.status == "ok" and _in_alone(host, s, t), host.reason
    assert abs(host.samples_kg.mean() / t.weight_kg - 1) < 0.01
    assert "judged again up to where the unread follower came on" in host.reason
    # her right end may be the "1+1" of the two: the crowd's stretch from her hind-on is kept
    assert "leftmost min_alone_s-long stretch after her own hind-on" in host.reason
    assert host.end - host.start == 80


@pytest.mark.parametrize(("session", "herd_seed", "group", "read"), [
    # cow 1 (558 kg) leads the episode; cow 2 (572 kg) follows unread: three plateaus weigh
    # like cow 1 with two cows' legs between them, so the section "holds two cows"
    (17021, 17, 2, 1),
    # cow 4 (675 kg, 0.24 m/s) leads; cow 5 (620 kg) follows unread, five plateaus weigh alike
    (7041, 7, 4, 4),
    # cow 1 (676 kg, 0.21 m/s) leads; cow 2 (616 kg, 0.16 m/s) follows unread
    (26052, 26, 5, 1),
])
def test_a_leader_refused_in_her_section_is_weighed_before_her_unread_follower(
        session, herd_seed, group, read):
    s, out = _sim_crossings(session, herd_seed, group)
    t, u = s.cows[read], s.cows[read + 1]
    assert t.tag_read_times_s and not u.tag_read_times_s and u.t_on_s < t.t_off_s  # the premise
    assert read == 0 or s.cows[read - 1].t_off_s < t.t_on_s  # she came onto an empty platform
    _her_untagged_crossing(s, out, u, t)  # the follower, in her alone stage, within 1 %
    _judged_again_before_her_follower(s, out, t)
    # without the follower found, the whole section is judged and she is refused
    _, off = _sim_crossings(session, herd_seed, group, weigh_unread=False)
    assert next(x for x in off if x.tag == t.tag).status == "unweighable"


@pytest.mark.parametrize(("session", "herd_seed", "group", "read", "physics"), [
    # cow 0 (731 kg, 0.31 m/s) leads; cow 1 (736 kg) follows unread; one plateau holds both
    # cows' "2" and the "1+1" between, and a stretch inside it steps
    (17022, 17, 2, 0, "default"),
    # cow 3 (591 kg) leads, cow 4 (800 kg) follows unread
    (30042, 30, 4, 3, "default"),
    (2030, 2, 3, 0, "alt"),
])
def test_a_leader_is_weighed_before_a_follower_no_stage_showed(session, herd_seed, group, read,
                                                               physics):
    # The follower was told by a step inside the last plateau, not by a stage between the two
    # cows: the change of cow lies inside that plateau, which starts with the read cow's own
    # "2" from her hind-on; she is judged again up to the follower's kept stretch.
    from services.evaluation import PHYSICS

    params = SimParams(**PHYSICS[physics])
    s, out = _sim_crossings(session, herd_seed, group, params)
    t, u = s.cows[read], s.cows[read + 1]
    assert t.tag_read_times_s and not u.tag_read_times_s and u.t_on_s < t.t_off_s  # the premise
    assert read == 0 or s.cows[read - 1].t_off_s < t.t_on_s  # she came onto an empty platform
    c = _her_untagged_crossing(s, out, u, t)  # the follower, in her alone stage, within 1 %
    assert "a change of cow no transient marked" in c.reason
    _judged_again_before_her_follower(s, out, t)
    # without the follower found she is refused: a stage no transient marked
    _, off = _sim_crossings(session, herd_seed, group, params, weigh_unread=False)
    before = next(x for x in off if x.tag == t.tag)
    assert before.status == "unweighable" and "a stage no transient marked" in before.reason


def test_a_read_cow_behind_another_is_not_judged_again_before_a_follower():
    # Development session 8081: cow 4 (662 kg) follows cow 3; cow 5 (660 kg) follows her
    # unread. Behind another cow, a stage that weighs like her, one of two cows' legs and a
    # plateau like her are also the previous cow's "1+1", her front pair with the previous
    # cow's hind pair, and her own "2": where the change of cow is is not known, so she is
    # not weighed (her follower is).
    s, out = _sim_crossings(8081, 8, 8)
    t, u = s.cows[4], s.cows[5]
    assert t.tag_read_times_s and not u.tag_read_times_s and s.cows[3].t_off_s > t.t_on_s
    _her_untagged_crossing(s, out, u, t)
    host = next(x for x in out if x.tag == t.tag)
    assert host.status == "unweighable" and "judged again" not in host.reason


def test_behind_a_cow_that_never_stood_alone_her_stretch_is_still_judged_by_the_read_gap():
    # Development session 31000: cow 3 (598 kg) never stood alone for a whole second; cow 4
    # (647 kg, read 2.95 s after cow 3) never did either, and cow 5 (604 kg) follows her
    # unread and stands alone 44.58-45.70 s. The rightmost plateau like cow 4 of her section
    # is cow 5's "2": it was published on cow 4's tag, 6.6 % light. Behind a cow that never
    # stood alone the read-to-read gap is short (she was followed tightly), and was not
    # judged at all; it is now, at 1.5 gaps: cow 5's stretch starts 1.77 gaps after cow 4's
    # read, the cows rightly weighed on development seeds 1-40 at most 1.21 after theirs.
    s, out = _sim_crossings(31000, 31, 0)
    prev, t, u = s.cows[3:6]
    assert max(b - a for a, b in prev.alone_full_s) < 1.0  # the situation
    gap = t.tag_read_times_s[0] - prev.tag_read_times_s[0]
    assert 1.5 * gap < u.alone_full_s[0][0] - t.tag_read_times_s[0] < 2 * gap
    host = next(x for x in out if x.tag == t.tag)
    assert host.status == "unweighable" and "(she never stood alone)" in host.reason
    _her_untagged_crossing(s, out, u, t)
    # the check off: cow 5's plateau on cow 4's tag, as before
    _, off = _sim_crossings(31000, 31, 0, expected_read_gap_tight_rel=0)
    wrong = next(x for x in off if x.tag == t.tag)
    assert wrong.status == "ok" and _in_alone(wrong, s, u)
    assert not [c for c in _untagged(off) if _in_alone(c, s, u)]


def test_sessions_where_every_cow_was_read_give_no_untagged_crossing():
    # Development seed 5, every session of its nine groups in which all cows were read: a
    # cow that crossed alone, or in a crowd of read cows, is never also published untagged.
    checked = 0
    for group in range(9):
        for rep in range(3):
            s, out = _sim_crossings(5000 + 10 * group + rep, 5, group)
            if all(c.tag_read_times_s for c in s.cows):
                checked += 1
                assert not _untagged(out), [(c.reason[:120]) for c in _untagged(out)]
    assert checked >= 15


@pytest.mark.parametrize(("session", "herd_seed", "group", "unread", "physics"), [
    # cow 4 (616 kg, 0.49 m/s) steps onto the empty platform unread and leads cow 5; her
    # front pair stands 2.7 s on its own
    (24022, 24, 2, 4, "default"),
    # cow 3 (800 kg, 0.49 m/s) leads cow 4 unread, her front pair on its own for 1.9 s
    (2000, 2, 0, 3, "alt"),
])
def test_a_slow_leaders_front_pair_is_not_taken_for_her_two(session, herd_seed, group, unread,
                                                            physics):
    # A slow cow's front pair stands long enough to be an acceptable plateau of its own: it
    # weighs about half of her, and her "2" is the first plateau that only lighter stages
    # precede, not that first stage.
    from services.evaluation import PHYSICS

    s, out = _sim_crossings(session, herd_seed, group, SimParams(**PHYSICS[physics]))
    u, t = s.cows[unread], s.cows[unread + 1]
    assert unread == 0 or s.cows[unread - 1].t_off_s < u.t_on_s  # she came onto an empty platform
    assert u.alone_full_s[0][0] - u.t_on_s >= 1.5  # her front pair stood on alone
    c = _her_untagged_crossing(s, out, u, t)  # in her alone stage, within 1 %
    assert f"led {t.tag} onto the platform" in c.reason
    assert c.t_end_ns <= s.t0_ns + t.tag_read_times_s[0] * 1e9  # before the read cow's read
    _, off = _sim_crossings(session, herd_seed, group, SimParams(**PHYSICS[physics]),
                            weigh_unread=False)
    assert not [x for x in _untagged(off) if _in_alone(x, s, u)]


@pytest.mark.parametrize(("session", "herd_seed", "group", "unread"), [
    # cow 3 (633 kg) leads cow 4 (751 kg) unread: the stage after cow 3's "2", with cow 4's
    # front pair stepping on, weighs about 1.3 x her "2"
    (24052, 24, 5, 3),
    # cow 3 (591 kg) leads cow 4 (800 kg) unread: about 1.34 x
    (30042, 30, 4, 3),
])
def test_the_read_cows_step_on_after_a_leaders_two_is_not_her_hind_pairs(session, herd_seed,
                                                                         group, unread):
    # A leader's front pair is followed by her hind pair's rise, to at least 1 / 0.7 of it
    # (her front pair carries at most 0.7 of her); the read cow's front pair coming on after
    # the leader's "2" adds less, so that "2" is not taken for a front pair.
    from services.evaluation import ALT_PHYSICS

    s, out = _sim_crossings(session, herd_seed, group, SimParams(**ALT_PHYSICS))
    u, t = s.cows[unread], s.cows[unread + 1]
    assert s.cows[unread - 1].t_off_s < u.t_on_s and t.weight_kg > u.weight_kg  # the situation
    c = _her_untagged_crossing(s, out, u, t)  # in her alone stage, within 1 %
    assert f"led {t.tag} onto the platform" in c.reason
    _, off = _sim_crossings(session, herd_seed, group, SimParams(**ALT_PHYSICS),
                            weigh_unread=False)
    assert not [x for x in _untagged(off) if _in_alone(x, s, u)]


@pytest.mark.parametrize(("session", "herd_seed", "group", "read", "physics"), [
    # cow 2 (605 kg) behind cow 1 (653 kg), unread: as a lone cow, two full-weight plateaus
    (21010, 21, 1, 2, "default"),
    # cow 1 (604 kg) behind cow 0: as a lone cow, her plateau ran back into the "1+1" (+1.3 %)
    (31001, 31, 0, 1, "default"),
    # cow 3 (717 kg, 0.18 m/s) behind cow 2: as a lone cow, her step-on-to-read time was
    # measured from the leader's step-on (14.9 s), too long to end before the next read
    (9081, 9, 8, 3, "default"),
    (18042, 18, 4, 5, "alt"),
    (34071, 34, 7, 2, "alt"),
])
def test_a_read_cow_behind_an_unread_leader_is_judged_as_in_a_crowd(session, herd_seed, group,
                                                                  read, physics):
    # Once the unread leader is found, the read cow did not come onto the empty platform:
    # she stepped on no earlier than where the leader's "2" ended, the section holds two
    # cows, and her "2" is the crowd's (§5.2: the rightmost), not a lone cow's.
    from services.evaluation import PHYSICS

    params = SimParams(**PHYSICS[physics])
    s, out = _sim_crossings(session, herd_seed, group, params)
    u, t = s.cows[read - 1], s.cows[read]
    assert read - 1 == 0 or s.cows[read - 2].t_off_s < u.t_on_s  # she led onto an empty platform
    _her_untagged_crossing(s, out, u, t)  # the leader, in her alone stage, within 1 %
    host = next(x for x in out if x.tag == t.tag)
    assert host.status != "unweighable" and _in_alone(host, s, t), host.reason
    assert abs(host.samples_kg.mean() / t.weight_kg - 1) < 0.01
    assert host.crowded and "crowded: only the rightmost" in host.reason
    # without the leader found she is judged as a lone cow: not weighed in her alone stage
    _, off = _sim_crossings(session, herd_seed, group, params, weigh_unread=False)
    before = next(x for x in off if x.tag == t.tag)
    assert before.status == "unweighable" or not _in_alone(before, s, t)


def test_a_cow_standing_on_her_front_legs_is_not_an_unread_leader():
    # Development session 12031 of the alt physics: cow 0 stands with her front legs on for
    # several seconds before backing off; her front pair (285 kg) is a long flat plateau
    # that comes on from the empty platform, before her own read. She weighs 568 kg.
    from services.evaluation import ALT_PHYSICS

    s, out = _sim_crossings(12031, 12, 3, SimParams(**ALT_PHYSICS))
    cow = s.cows[0]
    assert cow.kind == "backoff" and cow.tag_read_times_s  # the situation
    assert not [c for c in _untagged(out) if c.samples_kg.mean() < 0.75 * cow.weight_kg]


def test_weigh_unread_is_a_segment_setting_and_checked():
    assert SegmentSettings().weigh_unread is True
    stream = SegmentStream.from_settings(SegmentSettings(weigh_unread=False), lambda tag: None)
    assert stream._core_settings["weigh_unread"] is False
    with pytest.raises(ValueError, match="weigh_unread"):
        SegmenterParams(weigh_unread="no")


@pytest.mark.parametrize(("session", "herd_seed", "group"), [(1062, 1, 6), (2080, 2, 8)])
def test_unread_cows_are_found_alike_batch_by_batch(session, herd_seed, group):
    # The live service feeds batches of 20 samples with the reads in between; the crossings,
    # the unread cows' too, must be those of the whole session fed at once (walkweigh process
    # and the service agree).
    from services.acquire.simulator import make_herd, simulate_session
    from services.evaluation import _segment
    from shared.config import Settings

    herd = make_herd(herd_seed, 54)[6 * group : 6 * group + 6]
    s = simulate_session(session, n_cows=6, params=SimParams(), herd=herd)
    live = _segment(s, dict(herd), Settings())
    _, whole = _sim_crossings(session, herd_seed, group)
    assert _untagged(live)
    key = [(c.index, c.tag, c.status, c.start, c.end, c.t_on_ns, c.t_off_ns) for c in whole]
    assert [(c.index, c.tag, c.status, c.start, c.end, c.t_on_ns, c.t_off_ns) for c in live] == key
