"""One store process for many scales (store.all_scales): each scale's samples recorded, apart, complete."""

import dataclasses
import threading
import time

from services.store import service as store_service
from shared import bus
from shared import messages as m
from shared.config import BusSettings, Settings, StoreSettings
from shared.keys import KEYS
from shared.recording import read_records


def test_a_store_of_all_scales_records_each_scale_in_its_own_files(tmp_path, hub_endpoint):
    hub = bus.open_session(BusSettings(mode="router", listen=(hub_endpoint,), connect=()))
    node = BusSettings(farm="hof", scale="store1", connect=(hub_endpoint,))
    settings = dataclasses.replace(Settings(), bus=node,
                                   store=StoreSettings(data_dir=str(tmp_path), all_scales=True))
    stop = threading.Event()
    with bus.open_session(node) as store_session, bus.open_session(node) as pub_session:
        t = threading.Thread(target=store_service.main, args=(store_session, settings, stop))
        t.start()
        try:
            scales = ["w1", "w2", "w3"]
            pubs = {s: bus.Publisher(pub_session, KEYS["samples"].expr("hof", s)) for s in scales}
            for p in pubs.values():
                assert p.wait_matching(10.0)
            t0 = 1_700_000_000 * 10**9
            for i in range(20):
                for s, p in pubs.items():
                    ts = [t0 + (20 * i + k) * 10**7 for k in range(20)]
                    p.put(m.SampleBatch(seq=p.next_seq(), t_ns=ts[0], scale=s, rate_hz=100.0,
                                        sample_t_ns=ts, force_kg=[float(k) for k in range(20)],
                                        first_index=20 * i))
            time.sleep(1.5)
        finally:
            stop.set()
            t.join(30)
    hub.close()
    for s in scales:
        files = sorted((tmp_path / "recordings").glob(f"{s}-*.mcap"))
        assert files, f"no recording of scale {s}"
        batches = [r.decode() for f in files for r in read_records(f)]
        assert all(b.scale == s for b in batches)
        assert [b.first_index for b in batches] == [20 * i for i in range(20)]
