"""A restarted segment or estimate loses no weight and doubles none.

``walkweigh up`` runs the four services as real processes on a loopback Zenoh hub; mid-session
segment (or estimate) is killed with SIGKILL and up restarts it with backoff. The store is up
all along, so its recording holds every raw sample and tag read: ``walkweigh process`` on it
(the same cores, offline) says which crossings the session had. Each must have exactly one
weighing in the database and one printed weight, whatever the kill cost. Waits are liveness
bounds only, never assertions on how long something took.
"""

from __future__ import annotations

import json
import os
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
from services.pipeline import process_file
from services.simtools import reference_herd
from shared.config import Settings

ROOT = Path(__file__).resolve().parents[1]
# Three milkings of 8 cows, 240 simulated seconds: at --speed 20 about 12 s, so a service that
# is killed at the first weight is down (backoff, start-up) while several crossings close.
SEED, COWS, GROUPS, SPEED = 11, 8, 3, 20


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
    """``walkweigh up`` as a child process; its printed weights collected as they come."""

    def __init__(self, folder: Path, hub: str) -> None:
        self.data = folder / "data"
        self.err_path = folder / "up.err"
        argv = [sys.executable, "-m", "services.cli", "up", "--speed", str(SPEED), "--seed", str(SEED),
                "--groups", str(GROUPS), "--cows", str(COWS), "--json", "--duration", "240",
                "--hub", hub, "--data-dir", str(self.data)]
        self._err = open(self.err_path, "w")  # noqa: SIM115 - closed in wait()
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._err, text=True,
                                     stdin=subprocess.DEVNULL, cwd=ROOT,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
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

    def kill_child(self, name: str) -> None:
        """SIGKILL the service ``name`` and wait until up has started a new one."""
        p = _child(self.proc.pid, name)
        assert p is not None, f"no {name} child of up:\n{self.log()[-3000:]}"
        os.kill(p.pid, signal.SIGKILL)
        _wait(lambda: (c := _child(self.proc.pid, name)) is not None and c.pid != p.pid, 60,
              f"up to restart {name}")


def _weighings(data: Path) -> list[tuple]:
    con = sqlite3.connect(data / "walkweigh.sqlite")
    try:
        return con.execute("SELECT tag, t_ns, crossing_index, weight_kg, status FROM weighings "
                           "ORDER BY t_ns").fetchall()
    finally:
        con.close()


@pytest.mark.parametrize("victim", ["segment", "estimate"])
def test_kill_9_and_restart_every_crossing_gets_one_weight(tmp_path, hub_endpoint, victim):
    up = _Up(tmp_path, hub_endpoint)
    try:
        # Mid-session: the first weight is out, most crossings are still to come.
        _wait(lambda: len(up.printed) >= 1 or up.proc.poll() is not None, 120, "the first weight")
        assert up.proc.poll() is None, up.log()[-3000:]
        up.kill_child(victim)
    finally:
        rc = up.wait()
    log = up.log()
    assert rc == 0, log[-3000:]
    assert f"{victim} exited with code -9: restarting" in log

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

    # What up printed: each crossing once, none missing.
    printed = Counter(round(p["t"], 3) for p in up.printed)
    assert sorted(printed) == sorted(round(t / 1e9, 3) for t in expected), "printed weights differ"
    assert all(n == 1 for n in printed.values()), f"a weight printed twice: {printed}"
