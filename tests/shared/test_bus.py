"""Real Zenoh sessions on 127.0.0.1: a router hub and peers, typed messages, queries."""

import threading
import time

import pytest
from conftest import poll

from shared import bus
from shared import messages as m
from shared.config import BusSettings


def test_peers_meet_through_the_hub_and_reject_bad_payloads(hub_endpoint):
    hub = bus.open_session(BusSettings(mode="router", listen=(hub_endpoint,), connect=()))
    a = bus.open_session(BusSettings(connect=(hub_endpoint,)))
    b = bus.open_session(BusSettings(connect=(hub_endpoint,)))
    try:
        got, errors = [], []
        sub = bus.subscribe(b, "walkweigh/t/s/weights", m.Weight, lambda k, msg: got.append(msg),
                            lambda k, exc: errors.append(exc))
        pub = bus.Publisher(a, "walkweigh/t/s/weights")
        assert pub.wait_matching(5.0)
        for _ in range(5):
            pub.put(m.Weight(seq=pub.next_seq(), t_ns=time.time_ns(), scale="s", crossing_index=0,
                             tag="982000001088420", weight_kg=612.0, uncertainty_kg=1.0, status="ok",
                             method="mean"))
        a.put("walkweigh/t/s/weights", b"not json")
        assert poll(lambda: len(got) == 5 and len(errors) == 1)
        assert [w.seq for w in got] == [0, 1, 2, 3, 4]
        sub.undeclare()
    finally:
        for s in (a, b, hub):
            s.close()


def test_query_reply_and_timeout(hub_endpoint):
    hub = bus.open_session(BusSettings(mode="router", listen=(hub_endpoint,), connect=()))
    a = bus.open_session(BusSettings(connect=(hub_endpoint,)))
    b = bus.open_session(BusSettings(connect=(hub_endpoint,)))
    try:
        def answer(q):
            tag = str(q.key_expr).rsplit("/", 1)[-1]
            q.reply(q.key_expr, m.encode(m.ReferenceWeight(seq=0, t_ns=0, tag=tag, weight_kg=600.0,
                                                           source="herd")))

        qbl = b.declare_queryable("walkweigh/t/herd/reference/*", answer)
        assert poll(lambda: bus.query(a, "walkweigh/t/herd/reference/1", m.ReferenceWeight, 1.0)
                     is not None)
        r = bus.query(a, "walkweigh/t/herd/reference/982000001088420", m.ReferenceWeight, 2.0)
        assert r.tag == "982000001088420" and r.weight_kg == 600.0
        qbl.undeclare()
        t0 = time.monotonic()
        assert bus.query(a, "walkweigh/t/herd/reference/9", m.ReferenceWeight, 0.3) is None
        assert time.monotonic() - t0 < 10
    finally:
        for s in (a, b, hub):
            s.close()


def test_a_peer_started_before_its_router_finds_it(hub_endpoint):
    got = threading.Event()
    early = bus.open_session(BusSettings(connect=(hub_endpoint,)))
    try:
        early.declare_subscriber("walkweigh/t/s/x", lambda s: got.set())
        time.sleep(0.3)
        hub = bus.open_session(BusSettings(mode="router", listen=(hub_endpoint,), connect=()))
        late = bus.open_session(BusSettings(connect=(hub_endpoint,)))
        try:
            assert poll(lambda: (late.put("walkweigh/t/s/x", b"1"), got.is_set())[1], 10.0)
        finally:
            late.close()
            hub.close()
    finally:
        early.close()


def _weight(pub: bus.Publisher, t_ns: int) -> m.Weight:
    return m.Weight(seq=pub.next_seq(), t_ns=t_ns, scale="s", crossing_index=0, tag="982000001088420",
                    weight_kg=600.0, uncertainty_kg=1.0, status="ok", method="mean")


def test_a_cached_publisher_replays_what_it_holds_and_says_it_answered(hub_endpoint):
    hub = bus.open_session(BusSettings(mode="router", listen=(hub_endpoint,), connect=()))
    a = bus.open_session(BusSettings(connect=(hub_endpoint,)))
    b = bus.open_session(BusSettings(connect=(hub_endpoint,)))
    key = "walkweigh/t/s/weights"
    try:
        sources = []
        watch = bus.watch_replay_sources(b, "walkweigh/t/s/**", lambda k, alive: sources.append((k, alive)))
        pub = bus.Publisher(a, key, cache=5)
        for i in range(8):
            pub.put(_weight(pub, 1000 + i))
        assert poll(lambda: len(sources) == 1)
        ((source, alive),) = sources
        assert alive and bus.replay_topic(source) == key
        got: list[tuple[str, int]] = []

        def collect(k, data):
            got.append((k, m.decode(m.Weight, data).seq))

        ends = bus.replay(b, bus.replay_key("walkweigh/t/s/**"), None, collect, 5.0)
        # The last 5 of 8, in order, then the end that says so.
        assert got == [(key, s) for s in (3, 4, 5, 6, 7)]
        assert ends == [bus.ReplayEnd(source=source, held=5, sent=5, first_t_ns=1003, first_seq=3)]
        got.clear()
        ends = bus.replay(b, source, 1006, collect, 5.0)
        assert got == [(key, 6), (key, 7)] and ends[0].sent == 2 and ends[0].held == 5
        pub.undeclare()
        assert poll(lambda: (source, False) in sources)
        got.clear()
        assert bus.replay(b, bus.replay_key(key), None, collect, 0.5) == [] and got == []
        watch.undeclare()
    finally:
        for s in (a, b, hub):
            s.close()


def test_a_plain_publisher_serves_no_replay(hub_endpoint):
    hub = bus.open_session(BusSettings(mode="router", listen=(hub_endpoint,), connect=()))
    try:
        pub = bus.Publisher(hub, "walkweigh/t/s/weights", cache=0)
        pub.put(_weight(pub, 1))
        assert bus.replay(hub, bus.replay_key("walkweigh/t/s/weights"), None, lambda k, d: None, 0.3) == []
        pub.undeclare()
    finally:
        hub.close()


def test_replay_keys_map_back_to_their_key():
    key = "walkweigh/f/s/raw/samples"
    assert bus.replay_topic(bus.replay_key(key, "ab12")) == key
    with pytest.raises(ValueError, match="not a replay key"):
        bus.replay_topic("walkweigh/f/s/raw/samples")
