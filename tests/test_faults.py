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

from services.acquire.sources import sim_sessions
from shared import messages as m
from shared.keys import KEYS
from shared.recording import read_records

ROOT = Path(__file__).resolve().parents[1]
SEED, COWS = 11, 8
FARM, SCALE = "demo", "scale1"


def _wait(cond, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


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

    def __init__(self, folder: Path, hub: str, *extra: str) -> None:
        self.data = folder / "data"
        self.err_path = folder / "up.err"
        argv = [sys.executable, "-m", "services.cli", "up", "--speed", "20", "--seed", str(SEED),
                "--groups", "1", "--cows", str(COWS), "--json", "--duration", "240",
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
        _wait(lambda: (c := _child(self.proc.pid, name)) is not None and c.pid != p.pid, 60,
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


@pytest.mark.parametrize("victim", ["store", "estimate", "segment", "acquire"])
def test_kill_9_a_service_during_a_session(tmp_path, hub_endpoint, victim):
    up = _Up(tmp_path, hub_endpoint)
    try:
        # Mid-session: the first weight is out, most cows are still to come.
        _wait(lambda: len(up.printed) >= 1 or up.proc.poll() is not None, 120, "the first weight")
        assert up.proc.poll() is None, up.log()[-3000:]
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
    if victim != "acquire":
        # Only acquire's death can lose raw samples; the store recovers what it missed from the
        # publishers' caches.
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
