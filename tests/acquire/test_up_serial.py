"""End to end on real serial traffic: the device emulator on pseudo-terminals, `walkweigh up` reading
them in the A&D protocol, and the weights compared with the simulator path."""

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from services.acquire.sources import sim_sessions
from services.pipeline import process_events
from shared import messages as m
from shared.config import Settings

SEED, COWS = 4, 4


def _sim_path_weights():
    (sess,) = list(sim_sessions(SEED, COWS, 1, 100.0, 1_700_000_000 * 10**9))
    t = sess.t_ns
    events = []
    tag_ns = sess.t0_ns + np.round(sess.tag_t_s * 1e9).astype(np.int64)
    k = 0
    for i in range(0, len(t), 20):
        j = min(i + 20, len(t))
        while k < len(tag_ns) and tag_ns[k] <= t[j - 1]:
            events.append(("tag", m.TagRead(seq=k, t_ns=int(tag_ns[k]), scale="s", tag=sess.tag_ids[k])))
            k += 1
        events.append(("samples", m.SampleBatch(seq=i, t_ns=int(t[i]), scale="s", rate_hz=100.0,
                                                sample_t_ns=t[i:j].tolist(), force_kg=sess.force_kg[i:j].tolist())))
    return {r.crossing.tag: r.weight_kg for r in process_events(events, Settings(), lambda tag: None)}, sess


def test_up_on_an_emulated_ad_indicator_and_reader_gives_the_simulator_weights(tmp_path, hub_endpoint):
    expected, sess = _sim_path_weights()
    emu = subprocess.Popen([sys.executable, "-m", "services.cli", "emulate", "--format", "ad", "--scale", "pty",
                            "--rfid", "pty", "--seed", str(SEED), "--cows", str(COWS), "--groups", "1",
                            "--wait-stdin", "--linger", "3"],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    up = None
    try:
        ports = dict(emu.stdout.readline().strip().split(": ") for _ in range(2))
        assert set(ports) == {"scale", "rfid"}
        duration = len(sess.force_kg) / sess.rate_hz
        up = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--scale", ports["scale"],
                               "--scale-format", "ad", "--rfid", ports["rfid"], "--json", "--hub", hub_endpoint,
                               "--data-dir", str(tmp_path / "data"), "--duration", str(duration + 120)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
        log = []

        def pump():
            for line in up.stderr:
                log.append(line)

        threading.Thread(target=pump, daemon=True).start()
        end = time.monotonic() + 90
        while not any("acquire is up" in line for line in log):
            assert time.monotonic() < end and up.poll() is None, "".join(log)[-3000:]
            time.sleep(0.1)
        time.sleep(1.0)
        emu.stdin.write("go\n")
        emu.stdin.flush()
        emu.wait(timeout=duration + 60)
        time.sleep(2.0)  # the last crossing closes on the empty platform
        up.send_signal(signal.SIGTERM)
        out, _ = up.communicate(timeout=120)
        assert up.returncode == 0, "".join(log)[-3000:]
    finally:
        for p in (emu, up):
            if p is not None and p.poll() is None:
                p.kill()
    got = {}
    for line in out.splitlines():
        if line.startswith("{"):
            rec = json.loads(line)
            got[rec["tag"]] = rec["weight_kg"]
    weighed = {tag for tag, kg in expected.items() if kg is not None}
    assert weighed, "the simulator path weighed nobody"
    for tag in weighed:
        assert got.get(tag) is not None, f"{tag} not weighed over serial: {got} vs {expected}"
        # A&D frames carry 0.01 kg and host timestamps jitter: the weights agree to well within 0.5 %.
        assert abs(got[tag] / expected[tag] - 1) < 0.005, (tag, got[tag], expected[tag])
    assert {t for t in got if t} <= set(sess.tag_ids)
