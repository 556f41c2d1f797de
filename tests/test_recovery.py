"""A restarted segment or estimate loses no weight and doubles none.

``walkweigh up`` runs the four services as real processes on a loopback Zenoh hub; mid-session
segment (or estimate) is killed with SIGKILL and up restarts it with backoff. The store is up
all along, so its recording holds every raw sample and tag read: ``walkweigh process`` on it
(the same cores, offline) says which crossings the session had. Each must have exactly one
weighing in the database and one printed weight, whatever the kill cost. Waits are liveness
bounds only, never assertions on how long something took.
"""

from __future__ import annotations

from collections import Counter

import pytest
from conftest import wait_for

from services.acquire.sources import sim_sessions
from services.estimate.service import Weighed
from services.pipeline import process_file
from services.simtools import reference_herd
from shared import messages as m
from shared.config import Settings
from shared.keys import KEYS
from shared.recording import read_records
from tests.test_faults import _Up, _weighings

# Three milkings of 8 cows, 240 simulated seconds: at --speed 20 about 12 s, so a service that
# is killed at the first weight is down (backoff, start-up) while several crossings close.
SEED, COWS, GROUPS, SPEED = 11, 8, 3, 20


@pytest.mark.parametrize("victim", ["segment", "estimate"])
def test_kill_9_and_restart_every_crossing_gets_one_weight(tmp_path, hub_endpoint, victim):
    up = _Up(tmp_path, hub_endpoint, speed=SPEED, groups=GROUPS, seed=SEED, cows=COWS)
    try:
        # Mid-session: the first weight is out, most crossings are still to come.
        wait_for(lambda: len(up.printed) >= 1 or up.proc.poll() is not None, 120, "the first weight")
        assert up.proc.poll() is None, up.log()[-3000:]
        up.kill_child(victim)
    finally:
        rc = up.wait()
    log = up.log()
    assert rc == 0, log[-3000:]
    assert f"{victim} exited with code -9: restarting" in log
    if victim == "segment":  # it starts from what it had learned of the scale
        assert "resuming what the segmenter learned of this scale" in log, log[-3000:]

    # The crossings of the session, from the recording the store made of the raw input.
    (rec,) = sorted((up.data / "recordings").glob("*.mcap"))
    offline = process_file(rec, Settings(), reference_herd(SEED, COWS), None)
    assert len(offline) >= 3 * COWS // 2, "the recording holds too few crossings to judge"

    rows = _weighings(up.data)
    ends = Counter(t_ns for _, t_ns, _, _, _ in rows)
    expected = Counter(int(p.crossing.t_off_ns) for p in offline)
    lost = sorted(set(expected) - set(ends))
    doubled = sorted(t for t, n in ends.items() if n > 1)
    strange = sorted(set(ends) - set(expected))
    assert not lost, f"{len(lost)} of {len(expected)} crossings got no weight: {lost}\n{log[-3000:]}"
    assert not doubled, f"crossings weighed twice: {doubled}"
    assert not strange, f"weighings of no crossing of the session: {strange}"
    # The same cow on the same crossing: the tags agree with the offline pipeline's.
    offline_tag = {int(p.crossing.t_off_ns): p.crossing.tag for p in offline}
    assert all(tag == offline_tag[t_ns] for tag, t_ns, _, _, _ in rows)
    true_kg = {c.tag: c.weight_kg for sess in sim_sessions(SEED, COWS, GROUPS, 100.0, 0) for c in sess.cows}
    for tag, _, _, kg, _ in rows:
        if kg is not None and tag is not None:
            assert abs(kg / true_kg[tag] - 1) < 0.03, (tag, kg, true_kg[tag])

    # The restarted service took back what it missed, and estimate skipped what came twice.
    counters: dict[str, Counter] = {"segment": Counter(), "estimate": Counter()}
    health_key = KEYS["health"].expr("demo", "scale1", service="*")[: -len("*")]
    for r in read_records(rec):
        if r.topic.startswith(health_key):
            h = r.decode()
            assert isinstance(h, m.Health)
            if h.service in counters:
                counters[h.service] |= Counter(h.counters)
    if victim == "segment":
        assert counters["segment"]["crossings_recovered"] > 0, counters
        assert counters["estimate"]["crossings_duplicate"] > 0, counters
    else:
        assert counters["estimate"]["crossings_recovered"] > 0, counters

    # What up printed: each crossing once, none missing.
    printed = Counter(round(p["t"], 3) for p in up.printed)
    assert sorted(printed) == sorted(round(t / 1e9, 3) for t in expected), "printed weights differ"
    assert all(n == 1 for n in printed.values()), f"a weight printed twice: {printed}"


S = 10**9


def test_a_crossing_found_again_is_recognised_by_its_section():
    w = Weighed(limit=3)
    w.add("s1", 10 * S, 20 * S)
    w.add("s1", 20 * S, 31 * S)
    assert w.seen("s1", 10 * S, 20 * S)  # the same section
    assert w.seen("s1", 10 * S + 10**7, 20 * S + 10**7)  # boundaries a sample off
    assert w.seen("s1", 14 * S, 20 * S)  # found from a start inside it: its partial section
    assert w.seen("s1", 20 * S, 25 * S)  # closed early by a stop (flush)
    assert not w.seen("s2", 10 * S, 20 * S)  # another scale
    assert not w.seen("s1", 31 * S - 10**7, 40 * S)  # the next crossing touches its end
    assert not w.seen("s1", 5 * S, 10 * S + 10**7)  # the previous one touches its start
    w.add("s1", 31 * S, 40 * S)
    w.add("s1", 40 * S, 50 * S)  # over the limit: the oldest is forgotten
    assert len(w) == 3
    assert not w.seen("s1", 10 * S, 20 * S)
    assert w.seen("s1", 31 * S, 40 * S) and w.seen("s1", 41 * S, 50 * S)


def test_crossings_of_one_section_with_other_tags_are_not_the_same_crossing():
    # A cow whose read was missed is published with no tag in a read cow's section: after
    # it when she followed (her section inside the read cow's), before it when she led.
    w = Weighed()
    w.add("s", 10 * S, 20 * S, "A", (12 * S, 13 * S))
    assert not w.seen("s", 16 * S, 20 * S, None, (18 * S, 19 * S))  # a follower, weighed apart
    assert w.seen("s", 16 * S, 20 * S, None, (12 * S + 10**7, 13 * S))  # her samples again
    assert w.seen("s", 14 * S, 20 * S, None, (14 * S, 14 * S))  # a partial section, unweighable
    assert not w.seen("s", 10 * S, 20 * S, "B", (12 * S, 13 * S))  # another cow's tag
    w.add("s", 30 * S, 35 * S, None, (31 * S, 32 * S))  # a leader, then the read cow
    assert not w.seen("s", 30 * S, 40 * S, "C", (36 * S, 37 * S))
    assert not w.seen("s", 30 * S, 40 * S, "C", (30 * S, 30 * S))  # even when unweighable
    assert w.seen("s", 30 * S, 35 * S, None, (31 * S, 32 * S))


@pytest.mark.parametrize("physics", ["default", "alt"])
def test_every_crossing_of_a_session_with_unread_cows_is_weighed_once(physics):
    # Development seeds 7 and 9 of the protocol: among their sessions, cows whose read was
    # missed are published with no tag in read cows' sections (before them, led; after them,
    # followed). Estimate's rule must weigh each crossing once, and none when all come again.
    from services.acquire.simulator import SimParams, make_herd, simulate_session
    from services.evaluation import PHYSICS, _segment, protocol_references

    unread = 0
    for seed in (7, 9):
        herd = make_herd(seed, 54)
        refs = protocol_references(seed, herd)
        for g in range(9):
            for rep in range(3):
                sess = simulate_session(seed * 1000 + g * 10 + rep, n_cows=6, herd=herd[6 * g : 6 * g + 6],
                                        params=SimParams(rate_hz=100.0, **PHYSICS[physics]))
                out = _segment(sess, refs, Settings())
                unread += sum(c.reason.startswith("no tag read: ") for c in out)
                weighed = Weighed()
                for c in out:
                    key = ("s", c.t_on_ns, c.t_off_ns, c.tag, (c.t_start_ns, c.t_end_ns))
                    assert not weighed.seen(*key), (sess.cows, c.tag, c.reason)
                    weighed.add(*key)
                for c in out:
                    assert weighed.seen("s", c.t_on_ns, c.t_off_ns, c.tag, (c.t_start_ns, c.t_end_ns))
    assert unread >= 3  # the situation


def _segment(events, herd: dict[str, float]) -> list:
    from services.acquire.sources import TagEvent
    from services.segment.stream import SegmentStream

    stream = SegmentStream(Settings().segment.min_alone_s, Settings().segment.long_crossing_s, herd.get)
    out = []
    for e in events:
        out += stream.tag(e.t_ns, e.tag) if isinstance(e, TagEvent) else stream.samples(
            e.t_ns, e.force_kg, e.rate_hz)
    return out + stream.flush()


@pytest.mark.parametrize("seed", [11, 12])
def test_a_segmenter_restarted_from_a_cache_starting_mid_session_doubles_and_loses_nothing(seed):
    # The segmenter killed at t_kill, restarted on what acquire's cache holds: from a batch 20 s
    # or more before (mid-crossing, or a few seconds before a cow; the cache of a long session no
    # longer reaches its start). The crossings it finds again can be a sample off (its zero
    # tracker started elsewhere), the first one partial. Estimate's rule must keep exactly one
    # weighed crossing per crossing of the session.
    from services.acquire.sources import TagEvent, simulated

    herd = reference_herd(seed, COWS)
    events = list(simulated(seed, COWS, GROUPS, 100.0, 0, 20))
    whole = _segment(events, herd)
    batches = [i for i, e in enumerate(events) if not isinstance(e, TagEvent)]
    for frac in (0.05, 0.1, 0.15, 0.2, 0.25, 0.4, 0.55, 0.7, 0.9):
        k = batches[int(frac * len(batches))]
        cache_t0 = int(events[k].t_ns[0])
        again = _segment(events[k:], herd)
        for delay_s in (20, 60):
            t_kill = cache_t0 + delay_s * S
            weighed = Weighed()
            kept = []
            for c in [c for c in whole if c.t_off_ns <= t_kill] + again:
                key = ("s", c.t_on_ns, c.t_off_ns, c.tag, (c.t_start_ns, c.t_end_ns))
                if not weighed.seen(*key):
                    weighed.add(*key)
                    kept.append(c)
            # one kept crossing per crossing of the session, overlapping it by more than half
            for c in whole:
                same = [d for d in kept if 2 * (min(c.t_off_ns, d.t_off_ns) - max(c.t_on_ns, d.t_on_ns))
                        > min(c.t_off_ns - c.t_on_ns, d.t_off_ns - d.t_on_ns)]
                assert len(same) == 1, (frac, delay_s, (c.t_on_ns - cache_t0) / S, len(same))
                assert same[0].tag == c.tag
            assert len(kept) == len(whole), (frac, delay_s)
