"""A restarted segment service segments what acquire's caches hold, even when its first fetch
reached only the tag cache (found in CI: the restarted service fed 3 cached tag reads and no
sample, and the crossings of the samples before its restart got no weight)."""

from __future__ import annotations

import threading

from conftest import wait_for

from services.segment import service
from shared import bus
from shared import messages as m
from shared.config import BusSettings, SegmentSettings, Settings, StoreSettings
from shared.keys import KEYS

S = 10**9


def _batch(seq: int, first: int, n: int = 100) -> m.SampleBatch:
    t = [S + (first + i) * 10**7 for i in range(n)]
    return m.SampleBatch(seq=seq, t_ns=t[0], scale="scale1", rate_hz=100.0, sample_t_ns=t,
                         force_kg=[0.0] * n, first_index=first)


def test_a_first_fetch_that_reached_only_the_tag_cache_is_made_again(monkeypatch, tmp_path):
    cached = [_batch(0, 0), _batch(1, 100)]
    asked: list[type] = []

    def fetch_cached(session, key, kind, stop, on_error=None):
        asked.append(kind)
        if kind is m.TagRead:
            return [m.TagRead(seq=0, t_ns=S + 5 * 10**8, scale="scale1", tag="982000001088420")]
        # the sample cache's route is not known at the first fetch, then it is
        return [] if asked.count(m.SampleBatch) == 1 else cached

    monkeypatch.setattr(service.bus, "fetch_cached", fetch_cached)
    settings = Settings(bus=BusSettings(connect=(), listen=("tcp/127.0.0.1:0",)),
                        store=StoreSettings(data_dir=str(tmp_path)),
                        segment=SegmentSettings(keep_learned=False))
    stop = threading.Event()
    with bus.open_session(settings.bus) as session:
        runner = threading.Thread(target=service.main, args=(session, settings, stop), daemon=True)
        runner.start()
        try:
            wait_for(lambda: asked.count(m.SampleBatch) == 1, 30, "the first fetch")
            live = bus.Publisher(session, KEYS["samples"].expr("demo", "scale1"))
            # live batches after the cached ones, until the service has fetched again
            k = 2

            def next_live() -> bool:
                nonlocal k
                live.put(_batch(k, 100 * k))
                k += 1
                return asked.count(m.SampleBatch) >= 2

            wait_for(next_live, 30, "a second fetch of the sample cache")
        finally:
            stop.set()
            runner.join(30)
    assert not runner.is_alive()
    assert asked.count(m.SampleBatch) == 2  # fetched again once, then fed
