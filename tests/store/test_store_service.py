"""The store as a real process on a real bus: kill -9, restarts, queries, replay.

Each test runs its own Zenoh router (in this process) on a free loopback port and starts the
services as ``python -m services.<name>`` child processes, as ``walkweigh up`` does.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from conftest import KFINO, official_message_class, wait_for

from services.acquire import sources
from services.cli import main as cli
from services.simtools import reference_herd
from services.store import service as store_service
from services.store.commands import import_weighings
from services.store.db import Database
from services.store.pg import TempPostgres
from services.store.reports import cow_report, history_message
from shared import bus, samples_pb
from shared import messages as m
from shared.config import BusSettings, Settings, StoreSettings
from shared.keys import KEYS
from shared.recording import ReadReport, read_records

ROOT = Path(__file__).resolve().parents[2]
FARM, SCALE = "demo", "scale1"
SAMPLES = KEYS["samples"].expr(FARM, SCALE)
WEIGHTS = KEYS["weights"].expr(FARM, SCALE)


class _System:
    """A router hub in this process and services as child processes, logs in ``folder``."""

    def __init__(self, folder: Path, hub: str) -> None:
        self.folder = folder
        self.hub_endpoint = hub
        self.hub = bus.open_session(BusSettings(mode="router", listen=(hub,), connect=()))
        self.procs: dict[str, subprocess.Popen] = {}
        self.runs = Counter()

    def start(self, name: str, *extra: str, data_dir: Path | None = None) -> subprocess.Popen:
        module = ["-m", "services.cli", *extra[:1]] if name == "cli" else ["-m", f"services.{name}"]
        rest = extra[1:] if name == "cli" else extra
        argv = [sys.executable, *module, "--connect", self.hub_endpoint, "--listen", "tcp/127.0.0.1:0",
                "--data-dir", str(data_dir or self.folder / "data"), *rest]
        self.runs[name] += 1
        log = open(self.folder / f"{name}-{self.runs[name]}.log", "w")  # noqa: SIM115 - child's
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             cwd=ROOT, env=env)
        self.procs[name] = p
        return p

    def store_ready(self) -> bool:
        return bus.query(self.hub, KEYS["herd_latest"].expr(FARM), m.HerdLatest, 0.5) is not None

    def stop(self, name: str, timeout_s: float = 30.0) -> int:
        p = self.procs.pop(name)
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        return p.wait(timeout_s)

    def close(self) -> None:
        for name in list(self.procs):
            try:
                self.stop(name, 15)
            except subprocess.TimeoutExpired:
                self.procs.get(name, None) and self.procs[name].kill()
        self.hub.close()

    def log(self, name: str) -> str:
        return "\n".join(p.read_text()[-2000:] for p in sorted(self.folder.glob(f"{name}-*.log")))


@pytest.fixture
def system(tmp_path, hub_endpoint):
    s = _System(tmp_path, hub_endpoint)
    yield s
    s.close()


def _wait_for_store(hub) -> None:
    """Until the store answers the herd query (it is up and subscribed)."""
    wait_for(lambda: bus.query(hub, KEYS["herd_latest"].expr(FARM), m.HerdLatest, 0.5) is not None,
             30, "the store")


def _records(data_dir: Path, topic: str) -> list[m.Message]:
    out = []
    for path in sorted((data_dir / "recordings").glob("*.mcap")):
        out += [r.decode() for r in read_records(path) if r.topic == topic]
    return out


def _batch(i: int, t0: int) -> m.SampleBatch:
    t = t0 + i * 200_000_000
    return m.SampleBatch(seq=i, t_ns=t, scale=SCALE, rate_hz=100.0,
                         sample_t_ns=[t + k * 10_000_000 for k in range(20)],
                         force_kg=[600.0] * 20, flags=[], first_index=20 * i)


def test_kill_9_loses_at_most_about_a_second(system, capsys):
    data = system.folder / "data"
    system.start("store")
    wait_for(system.store_ready, 60, "the store's queryables")
    # A plain publisher, no cache: what is measured is the recorder's own bound.
    pub_session = bus.open_session(BusSettings(connect=(system.hub_endpoint,)))
    try:
        raw = pub_session.declare_publisher(SAMPLES)
        wait_for(lambda: raw.matching_status.matching, 30, "the store's subscriber")
        rate_hz, t0 = 50.0, time.time_ns()
        sent = 0
        start = time.monotonic()
        while time.monotonic() - start < 4.0:
            raw.put(m.encode(_batch(sent, t0)))
            sent += 1
            time.sleep(1 / rate_hz)
        system.procs["store"].send_signal(signal.SIGKILL)
        assert system.stop("store") == -signal.SIGKILL
    finally:
        pub_session.close()
    (path,) = (data / "recordings").glob("*.mcap")
    report = ReadReport()
    got = [r.decode() for r in read_records(path, report=report) if r.topic == SAMPLES]
    assert report.truncated, "a killed writer leaves no footer"
    assert [b.seq for b in got] == list(range(len(got))), "complete chunks are a gap-free prefix"
    assert got == [_batch(i, t0) for i in range(len(got))]
    # The store transcodes the bus JSON to protobuf: mcap's own reader and the official protobuf
    # library, given only the file's schema (a FileDescriptorSet), read every field back.
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader

    official = []
    with open(path, "rb") as f:
        try:
            for sch, ch, msg in NonSeekingReader(f).iter_messages(log_time_order=False):
                if ch.topic == SAMPLES:
                    assert (sch.name, sch.encoding, ch.message_encoding) == (
                        samples_pb.SCHEMA_NAME, "protobuf", "protobuf")
                    official.append(official_message_class(sch.data, sch.name).FromString(msg.data))
        except EndOfFile:
            pass
    assert [(o.seq, o.t_ns, o.scale, o.rate_hz, list(o.sample_t_ns), list(o.force_kg), list(o.flags),
             o.first_index) for o in official] == [
        (b.seq, b.t_ns, b.scale, b.rate_hz, b.sample_t_ns, b.force_kg, b.flags, b.first_index) for b in got]
    lost_s = (sent - len(got)) / rate_hz
    with capsys.disabled():
        print(f"\nkill -9: {sent} batches sent at {rate_hz:g}/s, {len(got)} recorded, "
              f"{lost_s:.2f} s lost (store.flush_s = 1)")
    assert len(got) > 0 and lost_s <= 2.0
    fixed = path.with_suffix(".recovered.mcap")
    assert cli(["recover", str(path)]) == 0
    report = ReadReport()
    again = [r.decode() for r in read_records(fixed, report=report) if r.topic == SAMPLES]
    assert not report.truncated and again == got


@pytest.fixture(params=["sqlite", "postgresql"])
def database(request, tmp_path):
    """``store.database`` for the store: a SQLite file or a fresh PostgreSQL database."""
    if request.param == "sqlite":
        yield str(tmp_path / "data" / "walkweigh.sqlite")
        return
    with TempPostgres() as pg:
        yield pg.fresh_database("store")


@contextlib.contextmanager
def _store_in_thread(hub_endpoint: str, data: Path, database: str):
    """A router hub and the store's main loop in a thread of this process; yields the hub's session."""
    hub = bus.open_session(BusSettings(mode="router", listen=(hub_endpoint,), connect=()))
    store_session = bus.open_session(BusSettings(connect=(hub_endpoint,)))
    settings = Settings(bus=BusSettings(connect=(hub_endpoint,)),
                        store=StoreSettings(data_dir=str(data), database=database))
    stop = threading.Event()
    thread = threading.Thread(target=store_service.main, args=(store_session, settings, stop))
    thread.start()
    try:
        yield hub
    finally:
        stop.set()
        thread.join(30)
        store_session.close()
        hub.close()


def test_queries_history_herd_and_unknown_tag(tmp_path, hub_endpoint, database):
    data = tmp_path / "data"
    db = Database(database)
    import_weighings(db, str(KFINO / "spring1.csv"), "IDE", "Poids", "Day")
    db.set_reference("982000000000002", 655.0)
    ewe = "250016286863027"
    want = history_message(cow_report(db, ewe), 0)
    db.close()
    with _store_in_thread(hub_endpoint, data, database) as hub:
        _wait_for_store(hub)
        herd = bus.query(hub, KEYS["herd_latest"].expr(FARM), m.HerdLatest, 10.0)
        assert [c.tag for c in herd.cows] == ["250016286863027", "982000000000002"]
        assert herd.cows[1].latest_kg is None and herd.cows[0].latest_kg == want.latest_kg
        hist = bus.query(hub, KEYS["cow_history"].expr(FARM, tag=ewe), m.CowHistory, 10.0)
        assert hist.days == want.days and hist.passes == 203 and hist.alerts == want.alerts
        replies = list(hub.get(KEYS["cow_history"].expr(FARM, tag="999000000000000"), timeout=10.0))
        assert len(replies) == 1 and replies[0].ok is None
        assert b"unknown tag 999000000000000" in replies[0].err.payload.to_bytes()
        ref = bus.query(hub, KEYS["reference"].expr(FARM, tag="982000000000002"), m.ReferenceWeight, 10.0)
        assert (ref.weight_kg, ref.source) == (655.0, "herd")
        # a new weighing shows in the next history reply (no stale cache)
        pub = bus.Publisher(hub, WEIGHTS)
        pub.put(m.Weight(seq=pub.next_seq(), t_ns=time.time_ns(), scale=SCALE, crossing_index=0,
                         tag=ewe, weight_kg=70.0, uncertainty_kg=1.0, status="ok", method="mean"))
        def updated():
            h = bus.query(hub, KEYS["cow_history"].expr(FARM, tag=ewe), m.CowHistory, 2.0)
            return h is not None and h.passes == 204 and h.days[-1].weight_kg == 70.0

        wait_for(updated, 30, "the new weighing in the history")
        pub.undeclare()
    db = Database(database)
    assert [w.weight_kg for w in db.weighings(source="live")] == [70.0]
    db.close()


def test_a_weight_published_again_by_a_restarted_estimate_is_recorded_once(tmp_path, hub_endpoint, database):
    """A restarted estimate weighs a crossing again under a new sequence number: the same weight."""
    data = tmp_path / "data"
    t = time.time_ns()
    weights = [m.Weight(seq=seq, t_ns=t + 10**9 * index, scale=SCALE, crossing_index=index,
                        tag="982000000000001", weight_kg=650.0 + index, uncertainty_kg=1.0,
                        status="ok", method="cycles")
               # a restart after two weights, the cache starting at crossing 1: seq starts again
               for seq, index in ((0, 0), (1, 1), (0, 1), (1, 2))]
    with _store_in_thread(hub_endpoint, data, database) as hub:
        _wait_for_store(hub)
        pub = bus.Publisher(hub, WEIGHTS)
        for w in weights:
            pub.put(w)
        wait_for(lambda: len(Database(database).weighings(source="live")) == 3, 30, "three weighings")
        time.sleep(1.0)  # anything doubled would arrive by now
        pub.undeclare()
    recorded = _records(data, WEIGHTS)
    assert sorted((w.crossing_index, w.weight_kg) for w in recorded) == [(0, 650.0), (1, 651.0), (2, 652.0)]
    assert len(Database(database).weighings(source="live")) == 3


def test_a_crossing_published_again_by_a_restarted_segment_is_recorded_once(tmp_path, hub_endpoint, database):
    """A restarted segment publishes again what it segments again, under new sequence numbers."""
    data = tmp_path / "data"
    t = time.time_ns()
    crossings_key = KEYS["crossings"].expr(FARM, SCALE)

    def crossing(seq: int, index: int, k: int) -> m.Crossing:
        on = t + 10 * 10**9 * k  # the k-th crossing of the session
        return m.Crossing(seq=seq, t_ns=on + 8 * 10**9, scale=SCALE, index=index, tag=f"98200000000000{k}",
                          tag_source="read", t_on_ns=on, t_off_ns=on + 8 * 10**9, t_start_ns=on + 10**9,
                          t_end_ns=on + 2 * 10**9, stages=["2"], crowded=False, status="ok", reason="",
                          rate_hz=100.0, samples_kg=[650.0] * 100)

    # a restart after two crossings, acquire's cache starting after the first: the second comes
    # again, with the sequence number and index the first had
    sent = [crossing(0, 0, 0), crossing(1, 1, 1), crossing(0, 0, 1), crossing(1, 1, 2)]
    with _store_in_thread(hub_endpoint, data, database) as hub:
        _wait_for_store(hub)
        pub = bus.Publisher(hub, crossings_key)
        for c in sent:
            pub.put(c)
        time.sleep(1.0)
        # a weight after them: once it is in the database, the crossings before it were handled
        wpub = bus.Publisher(hub, WEIGHTS)
        wpub.put(m.Weight(seq=0, t_ns=t, scale=SCALE, crossing_index=0, tag="982000000000000",
                          weight_kg=650.0, uncertainty_kg=1.0, status="ok", method="cycles"))
        wait_for(lambda: len(Database(database).weighings(source="live")) == 1, 30, "the weighing")
        time.sleep(1.0)
        pub.undeclare()
        wpub.undeclare()
    recorded = _records(data, crossings_key)
    assert sorted(c.t_off_ns for c in recorded) == [t + 10 * 10**9 * k + 8 * 10**9 for k in range(3)]


def _sim_truth(seed: int, cows: int) -> int:
    """Samples the simulated session has."""
    return sum(len(e.t_ns) for e in sources.simulated(seed, cows, 1, 100.0, 0, 20)
               if not isinstance(e, sources.TagEvent))


def test_nothing_is_lost_while_the_store_is_down(system):
    """kill -9 the store for 10 s mid-session: every sample and weight still gets recorded once."""
    seed, cows = 3, 6
    data = system.folder / "data"
    db = Database(data / "walkweigh.sqlite")
    for tag, kg in reference_herd(seed, cows).items():
        db.set_reference(tag, kg)
    db.close()
    weights: list[m.Weight] = []
    indices: list[int] = []
    subs = [bus.subscribe(system.hub, WEIGHTS, m.Weight, lambda k, w: weights.append(w)),
            bus.subscribe(system.hub, SAMPLES, m.SampleBatch, lambda k, b: indices.append(b.first_index))]
    for name in ("store", "segment", "estimate"):
        system.start(name)
    wait_for(system.store_ready, 60, "the store")
    acquire = system.start("acquire", "--source", "sim", "--seed", str(seed), "--cows", str(cows),
                           "--groups", "1", "--speed", "4")
    wait_for(lambda: len(indices) >= 60, 60, "samples flowing")
    system.procs["store"].send_signal(signal.SIGKILL)
    assert system.stop("store") == -signal.SIGKILL
    down_from = len(indices)
    time.sleep(10.0)  # the store stays down while the session goes on
    published_while_down = len(indices) - down_from
    system.start("store")
    acquire.wait(120)
    assert acquire.returncode == 0, system.log("acquire")
    n_samples = _sim_truth(seed, cows)
    assert indices and indices[-1] + 20 >= n_samples > indices[-1]
    con_db = lambda: Database(data / "walkweigh.sqlite")  # noqa: E731

    def db_count():
        d = con_db()
        try:
            return d.count_weighings()
        finally:
            d.close()

    expected = list(range(0, indices[-1] + 1, 20))

    def all_there():
        # the recording is readable while written (complete chunks, flushed every second)
        got = {b.first_index for b in _records(data, SAMPLES)}
        return bool(weights) and db_count() == len(weights) and got >= set(expected)

    try:
        wait_for(all_there, 90, "every batch in the recordings and every weight in the database")
    finally:
        got = {b.first_index for b in _records(data, SAMPLES)}
        missing = sorted(set(expected) - got)
        print(f"missing batches: {len(missing)} {missing[:5]}; weights seen {len(weights)}, "
              f"stored {db_count()}; store counters in its log:\n{system.log('store')}")
    assert system.stop("store") == 0
    for s in subs:
        s.undeclare()
    recorded = _records(data, SAMPLES)
    counts = Counter(b.first_index for b in recorded)
    assert published_while_down > 20, "the outage must span part of the session"
    assert sorted(counts) == sorted(set(indices)) == expected
    assert max(counts.values()) == 1, "a batch recorded twice"
    assert sum(len(b.force_kg) for b in recorded) == n_samples
    d = con_db()
    stored = Counter((w.crossing_index, w.t_ns, w.tag) for w in d.weighings())
    d.close()
    assert stored == Counter((w.crossing_index, w.t_ns, w.tag) for w in weights)
    assert len(_records(data, WEIGHTS)) == len(weights)


def test_read_back_knows_json_and_protobuf_recordings_alike(tmp_path):
    """A restart reads what is recorded, in either form: recordings made before protobuf are JSON."""
    from shared.recording import McapWriter

    t0 = 1_700_000_000 * 10**9
    tag = m.TagRead(seq=0, t_ns=t0 + 5, scale=SCALE, tag="982000000000001")
    folders = {}
    for form in ("json", "protobuf"):
        folder = folders[form] = tmp_path / form
        folder.mkdir()
        with McapWriter(folder / "a.mcap") as w:
            for i in range(12):
                b = _batch(i, t0)
                if form == "json":
                    w.write(SAMPLES, b.SCHEMA, m.encode(b), b.t_ns, b.t_ns, b.seq)
                else:
                    w.write_message(SAMPLES, b)
            w.write_message(KEYS["tags"].expr(FARM, SCALE), tag)
        assert {r.message_encoding for r in read_records(folder / "a.mcap") if r.topic == SAMPLES} == {form}
    seen = {form: store_service._Seen() for form in folders}
    got = {form: store_service.read_back(folder, seen[form]) for form, folder in folders.items()}
    assert got["json"] == got["protobuf"]
    assert got["protobuf"].messages == 13
    assert got["protobuf"].sample_end == {SAMPLES: (12 * 20, _batch(11, t0).t_ns)}
    assert got["protobuf"].last_t_ns[SAMPLES] == _batch(11, t0).t_ns
    assert seen["json"]._set == seen["protobuf"]._set and len(seen["protobuf"]) == 13


def test_sample_ledger_opens_fills_and_settles_holes():
    ledger = store_service.SampleLedger(end=40, end_t_ns=7)
    assert not ledger.add(40, 20, 8)  # contiguous with what was recorded
    assert ledger.add(100, 20, 12)  # 60..99 never came
    assert (ledger.end, ledger.end_t_ns, ledger.missing) == (120, 12, 40)
    ledger.stamp(3)
    assert not ledger.add(120, 20, 13)
    assert ledger.add(160, 20, 15)  # a second hole, asked later
    ledger.stamp(5)
    assert not ledger.add(60, 20, 9)  # a replay fills part of the first one
    assert ledger.missing == 20 + 20
    assert not ledger.add(40, 20, 8)  # a batch twice changes nothing
    assert ledger.settle(4) == [(80, 100)]  # answered as ticket 4: only the hole asked by 3 is proven gone
    assert ledger.missing == 20
    assert not ledger.add(140, 20, 14)
    assert ledger.settle(9) == [] and ledger.missing == 0 and ledger.end == 180


def test_sample_ledger_without_a_recording_starts_at_the_first_batch():
    ledger = store_service.SampleLedger()
    assert not ledger.add(500, 20, 1)  # acquire ran before the store's first start
    assert not ledger.add(0, 20, 0)  # older batches from the caches are no hole
    assert ledger.add(540, 20, 3) and ledger.holes[0].start == 520
    assert ledger.settle(1) == []  # no replay asked after it opened yet


class _Source:
    """A cached raw-samples publisher in its own peer session, as acquire's: batches of 20 samples
    with acquire's running index, from a thread, until stopped."""

    def __init__(self, hub: str, first_index: int = 0, period_s: float = 0.002) -> None:
        self.session = bus.open_session(BusSettings(connect=(hub,), listen=("tcp/127.0.0.1:0",)))
        self.pub = bus.Publisher(self.session, SAMPLES)
        self.next_index = first_index
        self._period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            t = T0 + self.next_index * 10_000_000
            self.pub.put(m.SampleBatch(seq=self.pub.next_seq(), t_ns=t, scale=SCALE, rate_hz=100.0,
                                       sample_t_ns=[t + k * 10_000_000 for k in range(20)],
                                       force_kg=[600.0] * 20, flags=[], first_index=self.next_index))
            self.next_index += 20
            time.sleep(self._period_s)

    def start(self) -> _Source:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)

    def close(self) -> None:
        self.stop()
        self.pub.undeclare()
        self.session.close()


T0 = 1_765_000_000 * 10**9


def _indices(data: Path) -> Counter:
    """How often each sample index is in the recordings (files still being written included)."""
    out: Counter = Counter()
    for path in sorted((data / "recordings").glob("*.mcap")):
        try:
            for r in read_records(path):
                if r.topic == SAMPLES:
                    b = r.decode()
                    out.update(range(b.first_index, b.first_index + len(b.force_kg)))
        except ValueError:
            pass  # a file just created, its header not flushed yet
    return out


def _store_log_says(system: _System, text: str) -> bool:
    return any(text in p.read_text() for p in system.folder.glob("store-*.log"))


def test_kill_9_at_the_worst_moments_loses_no_raw_sample(system):
    """The store killed within its first second, then again and restarted while it cannot reach
    the caches at first; publishing goes on at a high rate all along.

    The first restart fetches what the store missed, and is killed before it flushed any of it.
    At the second kill the router goes down with the store, and the store restarts before it is
    back: the history query of its recovering subscriber reaches no cache (it is neither
    answered nor repeated), and once the router is back live samples come before any late
    history. What the publisher's cache holds must all end up in the recording, every index once.
    """
    data = system.folder / "data"
    system.start("store")
    wait_for(system.store_ready, 60, "the store")
    source = _Source(system.hub_endpoint).start()
    try:
        wait_for(lambda: len(_indices(data)) >= 2000, 60, "the first recorded chunks")
        system.procs["store"].send_signal(signal.SIGKILL)
        assert system.stop("store") == -signal.SIGKILL
        recorded_end = max(_indices(data)) + 1
        system.start("store")
        wait_for(system.store_ready, 60, "the restarted store")
        time.sleep(0.3)
        system.procs["store"].send_signal(signal.SIGKILL)  # in its first second
        assert system.stop("store") == -signal.SIGKILL
        system.hub.close()
        system.start("store")
        wait_for(lambda: _store_log_says(system, "will not be recorded again"), 60, "the store's restart")
        time.sleep(3.0)  # its subscriber declared and its first history query done, with no router
        system.hub = bus.open_session(BusSettings(mode="router", listen=(system.hub_endpoint,), connect=()))
        wait_for(system.store_ready, 60, "the restarted store through the new router")
        time.sleep(1.0)
        source.stop()
        sent = source.next_index
        # What the store has to fetch back fits the publisher's cache: nothing here is gone.
        assert (sent - recorded_end) // 20 < bus.DEFAULT_CACHE
        try:
            wait_for(lambda: set(_indices(data)) >= set(range(sent)), 60, "every sample in the recordings")
        finally:
            missing = sorted(set(range(0, sent, 20)) - set(_indices(data)))
            print(f"{sent // 20} batches sent, first recording ended at {recorded_end}, missing "
                  f"{len(missing)}: {missing[:3]}..{missing[-3:]}\n{system.log('store')}")
    finally:
        source.close()
    assert system.stop("store") == 0
    index = _indices(data)
    assert sorted(index) == list(range(sent)), "raw samples lost"
    assert max(index.values()) == 1, "a raw sample recorded twice"
    assert not _store_log_says(system, "are lost")


def test_samples_no_cache_holds_are_counted_lost(system):
    """acquire and the store both killed: what only the dead acquire held is gone, counted exactly."""
    data = system.folder / "data"
    system.start("store")
    wait_for(system.store_ready, 60, "the store")
    first = _Source(system.hub_endpoint, period_s=0.01).start()
    wait_for(lambda: len(_indices(data)) >= 400, 60, "the first recorded chunks")
    system.procs["store"].send_signal(signal.SIGKILL)
    assert system.stop("store") == -signal.SIGKILL
    first.close()  # acquire gone, its cache with it
    recorded_end = max(_indices(data)) + 1
    resume = first.next_index + 2000  # a restarted acquire continues its timeline further on
    health: list[m.Health] = []
    hsub = bus.subscribe(system.hub, KEYS["health"].expr(FARM, SCALE, service="store"), m.Health,
                         lambda k, h: health.append(h))
    second = _Source(system.hub_endpoint, first_index=resume, period_s=0.01).start()
    try:
        system.start("store")
        wait_for(lambda: any(h.counters.get("samples_lost") for h in health), 60, "the loss in Health")
        second.stop()
        wait_for(lambda: set(_indices(data)) >= set(range(resume, second.next_index)), 60,
              "the second acquire's samples")
    finally:
        second.close()
        hsub.undeclare()
    assert max(h.counters.get("samples_lost", 0) for h in health) == resume - recorded_end
    assert min(_indices(data).keys() - set(range(recorded_end))) == resume
    assert _store_log_says(system, f"samples {recorded_end} to {resume - 1} of {SAMPLES} are lost")


def test_samples_after_the_last_batch_are_counted_lost_when_acquire_ends_there(system):
    """acquire killed and restarted just before its source ends: no later batch shows the hole.

    The restarted acquire resumes its timeline at the source's end and publishes nothing more,
    so only the end it tells while it waits for the store (the recorded-samples query) shows
    the store what it never got; without it acquire waits out ``linger_s`` and the store never
    counts the loss.
    """
    from services.acquire.service import StoreWatch, linger
    from shared.service import Health

    data = system.folder / "data"
    system.start("store")
    wait_for(system.store_ready, 60, "the store")
    first = _Source(system.hub_endpoint, period_s=0.01).start()
    wait_for(lambda: len(_indices(data)) >= 400, 60, "the first recorded chunks")
    first.close()  # acquire killed, its cache with it
    recorded_end = first.next_index
    wait_for(lambda: set(_indices(data)) >= set(range(recorded_end)), 60, "all it published")
    resume = recorded_end + 2000  # where the restarted acquire resumes: the source's end
    health: list[m.Health] = []
    hsub = bus.subscribe(system.hub, KEYS["health"].expr(FARM, SCALE, service="store"), m.Health,
                         lambda k, h: health.append(h))
    session = bus.open_session(BusSettings(connect=(system.hub_endpoint,), listen=("tcp/127.0.0.1:0",)))
    pub = bus.Publisher(session, SAMPLES)  # the restarted acquire's cache: empty
    stop = threading.Event()
    watch = StoreWatch(session, KEYS["recorded"].expr(FARM, SCALE), stop, period_s=0.2)
    acquire_health = Health(session, Settings(), "acquire")
    try:
        watch.start()
        wait_for(lambda: watch.seen, 30, "the store's first answer")
        assert linger(watch, resume, 60.0, stop, acquire_health) is True
        wait_for(lambda: any(h.counters.get("samples_lost") for h in health), 30, "the loss in Health")
    finally:
        watch.close()
        hsub.undeclare()
        pub.undeclare()
        session.close()
    assert "samples_unconfirmed" not in acquire_health.counters
    assert max(h.counters.get("samples_lost", 0) for h in health) == resume - recorded_end
    assert _store_log_says(system, f"samples {recorded_end} to {resume - 1} of {SAMPLES} are lost")
    assert _store_log_says(system, f"(acquire published up to {resume})")


def test_catch_up_asks_again_until_answered_and_delivers_the_answer_after_its_messages(monkeypatch):
    calls: list[tuple[str, int | None]] = []
    end = bus.ReplayEnd(source="k/@replay/1", held=2, sent=2, first_t_ns=5, first_seq=0)

    def fake_replay(session, key, since_ns, on_message, timeout_s):
        calls.append((key, since_ns))
        if len(calls) < 3:
            return []  # nobody reached yet
        on_message("k", b"one")
        on_message("k", b"two")
        return [end]

    monkeypatch.setattr(store_service.bus, "replay", fake_replay)
    monkeypatch.setattr(store_service, "REPLAY_RETRY_S", (0.01, 0.02))
    got: list = []
    stop = threading.Event()
    catchup = store_service._CatchUp(None, got.append, stop)
    ticket = catchup.want("k/@replay/*", 40)
    later = catchup.want("k/@replay/*", 70)  # merged: asked once, from the earlier time
    catchup.start()
    try:
        wait_for(lambda: any(isinstance(g, store_service._Answered) for g in got), 10, "the answer")
    finally:
        stop.set()
        catchup.join(5)
    assert later > ticket
    assert calls == [("k/@replay/*", 40)] * 3
    assert got[:2] == [("k", b"one"), ("k", b"two")]
    assert got[2] == store_service._Answered("k/@replay/*", later, (end,), 3)


def test_acquire_waits_for_a_store_that_is_down_when_its_session_ends(system):
    """kill -9 the store just before the source ends: acquire stays, answering, until it has all."""
    seed, cows = 4, 4
    data = system.folder / "data"
    indices: list[int] = []
    sub = bus.subscribe(system.hub, SAMPLES, m.SampleBatch, lambda k, b: indices.append(b.first_index))
    system.start("store")
    wait_for(system.store_ready, 60, "the store")
    n_samples = _sim_truth(seed, cows)
    acquire = system.start("acquire", "--source", "sim", "--seed", str(seed), "--cows", str(cows),
                           "--groups", "1", "--speed", "10")
    wait_for(lambda: indices and indices[-1] >= n_samples - 400, 120, "the session near its end")
    system.procs["store"].send_signal(signal.SIGKILL)
    assert system.stop("store") == -signal.SIGKILL
    wait_for(lambda: indices[-1] + 20 >= n_samples, 30, "the source's end")
    time.sleep(3.0)
    assert acquire.poll() is None, "acquire ended its session with samples only it held:\n" + system.log("acquire")
    system.start("store")
    assert acquire.wait(90) == 0, system.log("acquire")
    assert "store recorded all" in system.log("acquire")
    assert system.stop("store") == 0
    sub.undeclare()
    recorded = _records(data, SAMPLES)
    counts = Counter(b.first_index for b in recorded)
    assert sorted(counts) == list(range(0, n_samples, 20)), "the recording is not complete"
    assert max(counts.values()) == 1
    assert sum(len(b.force_kg) for b in recorded) == n_samples


def test_acquire_does_not_wait_without_a_store_and_counts_what_a_store_never_confirmed(hub_endpoint):
    from services.acquire.service import StoreWatch, linger
    from shared.service import Health

    hub = bus.open_session(BusSettings(mode="router", listen=(hub_endpoint,), connect=()))
    try:
        stop = threading.Event()
        health = Health(hub, Settings(), "acquire")
        watch = StoreWatch(hub, KEYS["recorded"].expr(FARM, SCALE), stop, period_s=0.2)
        watch.start()
        time.sleep(0.5)
        assert watch.seen is False
        waited = threading.Thread(target=linger, args=(watch, 1000, 3600.0, stop, health))
        waited.start()
        waited.join(30)
        assert not waited.is_alive(), "waited for a store that was never there"
        assert "samples_unconfirmed" not in health.counters
        # a store answered once (it recorded 600 of 1000 samples) and then went away
        watch.seen, watch.last = True, m.Recorded(seq=0, t_ns=0, scale=SCALE, samples_end=600)
        assert linger(watch, 1000, 0.5, stop, health) is False
        assert health.counters["samples_unconfirmed"] == 400
        watch.last = m.Recorded(seq=0, t_ns=0, scale=SCALE, samples_end=1000)
        assert linger(watch, 1000, 0.5, stop, health) is True
        watch.close()
    finally:
        hub.close()
