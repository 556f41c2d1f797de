"""Faults of the running system: services killed with SIGKILL, the router restarting, a full
disk, a scale sending twice its configured rate.

Real processes on real loopback Zenoh; ``walkweigh up`` restarts a dead child with backoff.
Waits are liveness bounds only (a test fails with a message when one runs out), never
assertions on how long something took.
"""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import psutil
import pytest
from conftest import wait_for

from services.acquire import sources
from services.acquire.sources import sim_sessions
from services.pipeline import process_events
from shared import bus
from shared import messages as m
from shared.config import BusSettings, Settings
from shared.keys import KEYS
from shared.recording import read_records

ROOT = Path(__file__).resolve().parents[1]
SEED, COWS = 11, 8
FARM, SCALE = "demo", "scale1"


def _child(parent_pid: int, name: str) -> psutil.Process | None:
    """The live child process ``python -m services.<name>`` of ``parent_pid``."""
    try:
        kids = psutil.Process(parent_pid).children()
    except psutil.Error:
        return None
    for p in kids:
        try:
            if f"services.{name}" in p.cmdline() and p.status() != psutil.STATUS_ZOMBIE:
                return p
        except psutil.Error:
            continue
    return None


class _Up:
    """``walkweigh up`` as a child process; its weights collected as they are printed."""

    def __init__(self, folder: Path, hub: str, *extra: str, speed: float = 20, groups: int = 1,
                 seed: int = SEED, cows: int = COWS) -> None:
        self.data = folder / "data"
        self.err_path = folder / "up.err"
        argv = [sys.executable, "-m", "services.cli", "up", "--speed", str(speed), "--seed", str(seed),
                "--groups", str(groups), "--cows", str(cows), "--json", "--duration", "240",
                "--hub", hub, "--data-dir", str(self.data), *extra]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self._err = open(self.err_path, "w")  # noqa: SIM115 - closed in wait()
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._err, text=True,
                                     stdin=subprocess.DEVNULL, cwd=ROOT, env=env)
        self.printed: list[dict] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("{"):
                self.printed.append(json.loads(line))

    def wait(self, timeout_s: float = 300.0) -> int:
        try:
            rc = self.proc.wait(timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self._reader.join(10)
            self._err.close()
        return rc

    def log(self) -> str:
        return self.err_path.read_text()

    def kill_child(self, name: str) -> int:
        """SIGKILL the service ``name``; return its pid once up has started a new one."""
        p = _child(self.proc.pid, name)
        assert p is not None, f"no {name} child of up:\n{self.log()[-3000:]}"
        os.kill(p.pid, signal.SIGKILL)
        wait_for(lambda: (c := _child(self.proc.pid, name)) is not None and c.pid != p.pid, 60,
              f"up to restart {name}")
        return p.pid


def _weighings(data: Path) -> list[tuple]:
    con = sqlite3.connect(data / "walkweigh.sqlite")
    try:
        return con.execute("SELECT tag, t_ns, crossing_index, weight_kg, status FROM weighings "
                           "ORDER BY t_ns").fetchall()
    finally:
        con.close()


def _raw_batches(data: Path) -> list[m.SampleBatch]:
    key = KEYS["samples"].expr(FARM, SCALE)
    out = []
    for path in sorted((data / "recordings").glob("*.mcap")):
        if path.stat().st_size == 0:
            continue  # its writer was killed before it flushed even the file's header
        out += [r.decode() for r in read_records(path) if r.topic == key]
    return out


def _assert_no_weight_doubled(rows: list[tuple]) -> None:
    # Every simulated cow crosses once per milking group: a tag twice is a weight doubled; two
    # rows ending at the same instant are one crossing weighed twice.
    tags = Counter(r[0] for r in rows if r[0] is not None)
    assert all(n == 1 for n in tags.values()), f"a cow weighed twice: {tags}"
    ends = Counter(r[1] for r in rows)
    assert all(n == 1 for n in ends.values()), f"a crossing weighed twice: {rows}"


def _truth():
    (sess,) = list(sim_sessions(SEED, COWS, 1, 100.0, 0))
    return sess


@pytest.mark.parametrize("victim", ["store", "store-twice", "estimate", "segment", "acquire"])
def test_kill_9_a_service_during_a_session(tmp_path, hub_endpoint, victim):
    twice = victim == "store-twice"
    victim = victim.removesuffix("-twice")
    # Killed twice, the store must be back while acquire still runs (at 10x the session goes on
    # for seconds after the second restart): acquire's cache ends with it.
    up = _Up(tmp_path, hub_endpoint, *(["--speed", "10"] if twice else []))
    try:
        # Mid-session: the first weight is out, most cows are still to come.
        wait_for(lambda: len(up.printed) >= 1 or up.proc.poll() is not None, 120, "the first weight")
        assert up.proc.poll() is None, up.log()[-3000:]
        up.kill_child(victim)
        if twice:
            # Again within the restarted store's first second: what it fetched back from the
            # caches was not flushed yet, and must be fetched again.
            wait_for(lambda: "will not be recorded again" in up.log() or up.proc.poll() is not None, 60,
                  "the restarted store to read its recordings")
            time.sleep(0.3)
            up.kill_child(victim)
    finally:
        rc = up.wait()
    log = up.log()
    assert rc == 0, log[-3000:]
    assert f"{victim} exited with code -9: restarting" in log
    rows = _weighings(up.data)
    assert rows, log[-3000:]
    _assert_no_weight_doubled(rows)
    sess = _truth()
    true_kg = {c.tag: c.weight_kg for c in sess.cows}
    for tag, _, _, kg, _ in rows:
        if kg is not None and tag is not None:
            assert abs(kg / true_kg[tag] - 1) < 0.03, (tag, kg, true_kg[tag])
    batches = _raw_batches(up.data)
    index = Counter(i for b in batches for i in range(b.first_index, b.first_index + len(b.force_kg)))
    assert all(n == 1 for n in index.values()), "a raw sample recorded twice"
    times = sorted(t for b in batches for t in b.sample_t_ns)
    assert len(set(times)) == len(times), "a raw sample time recorded twice"
    if victim in ("segment", "estimate", "store"):
        # The store was up all along, or restarted while acquire's cache still held what it
        # had not flushed and what was published while it was down: it asks for that until
        # acquire answers (services/store/service.py), so the raw recording is complete.
        assert sorted(index) == list(range(len(sess.force_kg))), "raw samples lost"
        return
    # The restarted acquire continued the session on the first run's clock: the samples of the
    # time it was down are a counted gap in the index (none repeats, checked above), and the
    # session still runs to its end.
    found = re.search(r"restarted: continuing the sim timeline at sample index (\d+)", log)
    assert found, log[-3000:]
    resume = int(found.group(1))
    n = len(sess.force_kg)
    missing = set(range(n)) - set(index)
    assert missing, "acquire was down and no sample is missing: the restart replayed the past"
    assert max(missing) < resume, "samples after the resume point are missing"
    assert set(range(resume, n)) <= set(index)
    assert min(missing) > 0, "the first run's samples are missing"
    # The store found the hole, asked the restarted acquire for it and counted it lost.
    key = KEYS["samples"].expr(FARM, SCALE)
    assert f"samples {min(missing)} to {max(missing)} of {key} are lost" in log, log[-3000:]


class _Bus:
    """A router of the test's own, and services as child processes logging to files."""

    def __init__(self, folder: Path, hub: str) -> None:
        self.folder, self.hub = folder, hub
        self.router = self.open_router()
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: list = []

    def open_router(self):
        return bus.open_session(BusSettings(mode="router", listen=(self.hub,), connect=()))

    def start(self, name: str, *extra: str) -> subprocess.Popen:
        argv = [sys.executable, "-m", f"services.{name}", "--connect", self.hub,
                "--listen", "tcp/127.0.0.1:0", "--data-dir", str(self.folder / "data"), *extra]
        log = open(self.folder / f"{name}.log", "w")  # noqa: SIM115 - closed in close()
        self._logs.append(log)
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text()

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for f in self._logs:
            f.close()
        self.router.close()


@pytest.fixture
def system(tmp_path, hub_endpoint):
    s = _Bus(tmp_path, hub_endpoint)
    yield s
    s.close()


def _collect(session, key: str, kind, into: list):
    return bus.subscribe(session, key, kind, lambda k, msg: into.append(msg))


def _healthy(session, names: set[str], timeout_s: float) -> None:
    seen: set[str] = set()
    sub = bus.subscribe(session, KEYS["health"].expr(FARM, SCALE, service="*"), m.Health,
                        lambda k, h: seen.add(h.service))
    try:
        wait_for(lambda: names <= seen, timeout_s, f"health of {sorted(names - seen)}")
    finally:
        sub.undeclare()


def test_router_restart_the_pipeline_resumes_by_itself(system):
    for name in ("store", "estimate", "segment"):
        system.start(name)
    _healthy(system.router, {"store", "estimate", "segment"}, 60)
    system.start("acquire", "--speed", "20", "--seed", str(SEED), "--cows", str(COWS),
                 "--groups", "4")
    weights_before: list[m.Weight] = []
    sub = _collect(system.router, KEYS["weights"].expr(FARM, SCALE), m.Weight, weights_before)
    wait_for(lambda: len(weights_before) >= 2, 120, "weights through the first router")
    sub.undeclare()
    system.router.close()
    time.sleep(1.0)  # the router is down for a moment: services retry their connect endpoint
    system.router = system.open_router()
    weights_after: list[m.Weight] = []
    sub = _collect(system.router, KEYS["weights"].expr(FARM, SCALE), m.Weight, weights_after)
    wait_for(lambda: len(weights_after) >= 3 or system.procs["acquire"].poll() is not None, 120,
          "weights through the restarted router")
    assert len(weights_after) >= 3, (system.log("segment")[-2000:], system.log("acquire")[-2000:])
    last_before = max(w.t_ns for w in weights_before)
    assert all(w.t_ns > last_before for w in weights_after)
    sub.undeclare()
    for name in ("store", "estimate", "segment", "acquire"):
        assert system.procs[name].poll() in (None, 0), system.log(name)[-2000:]


def test_publisher_at_twice_the_configured_rate(system):
    # An indicator sending 200 Hz whose batches still say the configured 100 Hz.
    for name in ("estimate", "segment"):
        system.start(name)
    _healthy(system.router, {"estimate", "segment"}, 60)
    (sess,) = list(sim_sessions(SEED, 6, 1, 200.0, time.time_ns()))
    true_kg = {c.tag: c.weight_kg for c in sess.cows}
    weights: list[m.Weight] = []
    sub = _collect(system.router, KEYS["weights"].expr(FARM, SCALE), m.Weight, weights)
    health: list[m.Health] = []
    hsub = _collect(system.router, KEYS["health"].expr(FARM, SCALE, service="segment"), m.Health, health)
    pub_s = bus.open_session(BusSettings(connect=(system.hub,), listen=("tcp/127.0.0.1:0",)))
    try:
        samples = bus.Publisher(pub_s, KEYS["samples"].expr(FARM, SCALE), cache=0)
        tags = bus.Publisher(pub_s, KEYS["tags"].expr(FARM, SCALE), cache=0)
        assert samples.wait_matching(30)
        for kind, msg in _batches(sess, 100.0):
            if kind == "tag":
                tags.put(msg)
            else:
                samples.put(msg)
                time.sleep(0.002)  # a paced source: the segment's inbox is bounded
        system.procs["segment"].send_signal(signal.SIGTERM)  # closes the open crossing
        assert system.procs["segment"].wait(30) == 0, system.log("segment")[-2000:]
        wait_for(lambda: any(h.detail == "stopped" for h in health), 30, "segment to stop")
        wait_for(lambda: len(weights) >= 4, 30, "the weights")
    finally:
        sub.undeclare()
        hsub.undeclare()
        pub_s.close()
    assert "samples declared at 100 Hz arrive at 200 Hz" in system.log("segment")
    assert max(h.counters.get("rate_mismatch", 0) for h in health) == 1
    # The live segmenter at the rate it saw weighs exactly what the offline pipeline weighs
    # from batches that declare the true 200 Hz.
    offline = process_events(_batches(sess, 200.0), Settings(), lambda tag: None)
    expected = {(r.crossing.tag, round(r.weight_kg, 6)) for r in offline if r.weight_kg is not None}
    weighed = {(w.tag, round(w.weight_kg, 6)) for w in weights if w.weight_kg is not None}
    assert len(expected) >= 3
    assert weighed == expected
    for tag, kg in weighed:
        assert abs(kg / true_kg[tag] - 1) < 0.03, (tag, kg)


def _batches(sess, declared_hz: float) -> list[tuple[str, m.Message]]:
    out: list[tuple[str, m.Message]] = []
    index = 0
    for ev in sources.session_events(sess, 40):
        if isinstance(ev, sources.TagEvent):
            out.append(("tag", m.TagRead(seq=0, t_ns=ev.t_ns, scale=SCALE, tag=ev.tag)))
        else:
            out.append(("samples", m.SampleBatch(
                seq=0, t_ns=int(ev.t_ns[0]), scale=SCALE, rate_hz=declared_hz,
                sample_t_ns=ev.t_ns.tolist(), force_kg=ev.force_kg.tolist(), first_index=index)))
            index += len(ev.t_ns)
    return out


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MB filesystem (tmpfs, mounted as root), unmounted afterwards."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], check=True,
                   capture_output=True)
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False, capture_output=True)


def test_disk_full_under_the_store(system, small_disk):
    import numpy as np

    store = system.start("store", "--data-dir", str(small_disk))
    wait_for(lambda: bus.query(system.router, KEYS["herd_latest"].expr(FARM), m.HerdLatest, 0.5)
          is not None, 60, "the store's queryables")
    pub_s = bus.open_session(BusSettings(connect=(system.hub,), listen=("tcp/127.0.0.1:0",)))
    rng = np.random.default_rng(1)
    sent = 0
    try:
        samples = bus.Publisher(pub_s, KEYS["samples"].expr(FARM, SCALE), cache=0)
        assert samples.wait_matching(30)
        t0 = time.time_ns()
        # Noise compresses badly: about 5 MB of zstd chunks for a 2 MB disk.
        for i in range(600):
            t = t0 + i * 10 * 10**9
            samples.put(m.SampleBatch(seq=samples.next_seq(), t_ns=t, scale=SCALE, rate_hz=100.0,
                                      sample_t_ns=[t + k * 10**7 for k in range(1000)],
                                      force_kg=(600 + rng.standard_normal(1000)).tolist(),
                                      first_index=1000 * i))
            sent += 1
            time.sleep(0.01)
            if i % 20 == 0 and "No space left" in system.log("store"):
                break
        wait_for(lambda: "No space left" in system.log("store") or store.poll() is not None, 60,
              "the store to meet the full disk")
        time.sleep(1.0)
        # It is still up and answering; sent on a full disk, these are dropped, not a crash.
        for _ in range(20):
            t = time.time_ns()
            samples.put(m.SampleBatch(seq=samples.next_seq(), t_ns=t, scale=SCALE, rate_hz=100.0,
                                      sample_t_ns=[t], force_kg=[600.0], first_index=10**7))
        time.sleep(1.0)
        assert store.poll() is None, system.log("store")[-3000:]
        assert bus.query(system.router, KEYS["herd_latest"].expr(FARM), m.HerdLatest, 5.0) is not None
    finally:
        pub_s.close()
    log = system.log("store")
    assert "ERROR" in log and "No space left" in log, log[-3000:]
    assert "Traceback" not in log, log[-3000:]
    # What was written before the disk filled is readable.
    recorded = []
    for path in sorted((small_disk / "recordings").glob("*.mcap")):
        recorded += [r.decode() for r in read_records(path) if r.schema == m.SampleBatch.SCHEMA]
    assert recorded, "nothing readable"
    assert len(recorded) < sent
    index = [b.first_index for b in recorded]
    assert len(set(index)) == len(index)
    assert index == sorted(index)


def test_recorder_on_a_full_disk_drops_counts_and_resumes_when_space_returns(small_disk):
    import numpy as np

    from shared.recording import RotatingRecorder

    now = [0.0]
    rec = RotatingRecorder(small_disk / "recordings", "s", flush_s=0.5, retry_s=5.0,
                           clock=lambda: now[0])
    rng = np.random.default_rng(2)
    filler = small_disk / "filler"
    filler.write_bytes(rng.bytes(1_500_000))
    topic = KEYS["samples"].expr(FARM, SCALE)
    written = []
    i = 0
    while rec.error == "" and i < 2000:
        b = m.SampleBatch(seq=i, t_ns=i, scale=SCALE, rate_hz=100.0, sample_t_ns=list(range(200)),
                          force_kg=rng.standard_normal(200).tolist(), first_index=200 * i)
        if rec.write(topic, b.SCHEMA, m.encode(b), i, i, i):
            written.append(i)
        now[0] += 0.1
        i += 1
    assert "No space left" in rec.error
    before = rec.dropped
    assert not rec.write(topic, b.SCHEMA, m.encode(b), i, i, i)  # within retry_s: dropped
    assert rec.dropped == before + 1
    filler.unlink()
    now[0] += 5.0
    b = m.SampleBatch(seq=i, t_ns=i, scale=SCALE, rate_hz=100.0, sample_t_ns=[1], force_kg=[1.0],
                      first_index=10**6)
    assert rec.write(topic, b.SCHEMA, m.encode(b), i, i, i)
    now[0] += 1.0
    rec.tick()
    assert rec.error == ""
    rec.close()
    assert len(rec.files) >= 1
    got = [r.decode().seq for f in rec.files for r in read_records(f)]
    assert got == sorted(set(got))
    assert got[-1] == i
    assert set(got) <= set(written) | {i}
    assert len(got) >= 1


def test_weights_on_a_full_disk_do_not_kill_the_store_and_are_stored_when_space_returns(system, small_disk):
    import sqlite3

    store = system.start("store", "--data-dir", str(small_disk))
    wait_for(lambda: bus.query(system.router, KEYS["herd_latest"].expr(FARM), m.HerdLatest, 0.5)
          is not None, 60, "the store's queryables")
    filler = small_disk / "filler"
    with open(filler, "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        except OSError:
            pass
    pub_s = bus.open_session(BusSettings(connect=(system.hub,), listen=("tcp/127.0.0.1:0",)))
    try:
        weights = bus.Publisher(pub_s, KEYS["weights"].expr(FARM, SCALE), cache=0)
        assert weights.wait_matching(30)
        for i in range(200):
            weights.put(m.Weight(seq=weights.next_seq(), t_ns=time.time_ns(), scale=SCALE,
                                 crossing_index=i, tag=f"98200000000{i:04d}", weight_kg=600.0 + i,
                                 uncertainty_kg=1.0, status="ok", method="cycles", crowded=False))
            time.sleep(0.01)
        time.sleep(2.0)
        assert store.poll() is None, system.log("store")[-3000:]
        assert bus.query(system.router, KEYS["herd_latest"].expr(FARM), m.HerdLatest, 5.0) is not None
        os.unlink(filler)

        def stored() -> int:
            con = sqlite3.connect(small_disk / "walkweigh.sqlite")
            try:
                return con.execute("SELECT COUNT(*) FROM weighings").fetchone()[0]
            except sqlite3.Error:
                return -1
            finally:
                con.close()

        wait_for(lambda: stored() == 200, 30, "the kept weights written once space returned")
    finally:
        pub_s.close()
    log = system.log("store")
    assert "Traceback" not in log, log[-3000:]
    assert "cannot write weights" in log
