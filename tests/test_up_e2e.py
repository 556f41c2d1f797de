"""End to end: `walkweigh up` as real processes on a loopback Zenoh hub, then the files it left."""

import json
import sqlite3
import subprocess
import sys

from conftest import official_message_class
from mcap.reader import make_reader

from services.acquire.sources import sim_sessions
from shared.config import Settings
from shared.keys import KEYS

SEED, COWS = 11, 8


def test_up_weighs_every_simulated_cow_and_records_everything(tmp_path, hub_endpoint):
    data = tmp_path / "data"
    cp = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", "--speed", "20", "--seed", str(SEED),
         "--cows", str(COWS), "--groups", "1", "--duration", "240", "--json",
         "--hub", hub_endpoint, "--data-dir", str(data)],
        capture_output=True, text=True, timeout=400, stdin=subprocess.DEVNULL)
    assert cp.returncode == 0, cp.stderr[-3000:]
    # the segment service tells the technician what it learned of the scale (its log)
    assert "segmenter learned: " in cp.stderr and "one-plateau tolerances" in cp.stderr
    # and keeps it for its next start, in the data folder
    from services.segment.stream import read_learned_file

    kept = read_learned_file(data / "segmenter-demo-scale1.json")
    assert kept is not None and kept["read_phases"], "the segment service kept nothing it learned"
    printed = [json.loads(line) for line in cp.stdout.splitlines() if line.startswith("{")]

    (sess,) = list(sim_sessions(SEED, COWS, 1, 100.0, 0))
    true_kg = {c.tag: c.weight_kg for c in sess.cows}
    # Weighable: alone with four legs for at least the segmenter's minimum (thesis: 1 s).
    min_alone_s = Settings().segment.min_alone_s
    weighable = {c.tag: c.weight_kg for c in sess.cows
                 if any(b - a >= min_alone_s for a, b in c.alone_full_s)}
    assert weighable, "the simulated group has no weighable cow"

    con = sqlite3.connect(data / "walkweigh.sqlite")
    rows = con.execute("SELECT tag, weight_kg, status, crossing_index FROM weighings").fetchall()
    con.close()
    assert len(rows) == len(printed)
    stored = {}
    for tag, kg, _status, _ in rows:
        if kg is not None:
            stored.setdefault(tag, []).append(kg)
    for tag, kg in weighable.items():
        assert tag in stored, f"cow {tag} ({kg:.0f} kg) got no weight: {rows}"
    for tag, kgs in stored.items():
        assert tag in true_kg, f"a weight for a tag that never crossed: {tag}"
        for kg in kgs:
            assert abs(kg / true_kg[tag] - 1) < 0.03, (tag, kg, true_kg[tag])
    assert len({r[3] for r in rows}) == len(rows), "a crossing was weighed twice"

    (rec,) = sorted((data / "recordings").glob("*.mcap"))
    samples_key = KEYS["samples"].expr("demo", "scale1")
    with open(rec, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "the recording was not finished"
        topics = {c.topic for c in summary.channels.values()}
        assert {samples_key, KEYS["tags"].expr("demo", "scale1"), KEYS["crossings"].expr("demo", "scale1"),
                KEYS["weights"].expr("demo", "scale1")} <= topics
        # The store records raw samples as protobuf: decoded from the file's own schema by the
        # official library.
        batches, classes = [], {}
        for sch, ch, msg in reader.iter_messages(topics=[samples_key], log_time_order=False):
            assert (sch.encoding, ch.message_encoding) == ("protobuf", "protobuf")
            if sch.id not in classes:
                classes[sch.id] = official_message_class(sch.data, sch.name)
            batches.append(classes[sch.id].FromString(msg.data))
    assert [b.seq for b in batches] == list(range(len(batches))), "sequence gap in raw samples"
    index = 0
    for b in batches:
        assert b.first_index == index
        index += len(b.force_kg)
    assert index == len(sess.force_kg), "raw samples lost"
