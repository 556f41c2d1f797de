"""An independent reader opens our recordings: the TypeScript @mcap/core run by node.

Needs ``npm ci --prefix tests/store/js`` once (scripts/test does it).
"""

import json
import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from shared import messages as m
from shared import samples_pb
from shared.recording import McapWriter, ReadReport, encode_for_recording, read_records, recover

JS = Path(__file__).parent / "js"
SCALE = "s1"


def _node(path):
    if not (JS / "node_modules" / "@mcap" / "core").is_dir():
        pytest.fail(f"@mcap/core is not installed: run `npm ci --prefix {JS}`")
    return subprocess.run(["node", str(JS / "read_mcap.js"), str(path)], capture_output=True, text=True,
                          timeout=60)


def _messages(n):
    """A bit of every kind of traffic: batches, tags, a weight, health."""
    out = []
    for i in range(n):
        t = 1_765_000_000 * 10**9 + i * 200_000_000
        out.append((f"walkweigh/demo/{SCALE}/raw/samples", m.SampleBatch(
            seq=i, t_ns=t, scale=SCALE, rate_hz=100.0, sample_t_ns=[t + k * 10**7 for k in range(20)],
            force_kg=[None if k == 3 else 600.0 + k for k in range(20)], flags=[], first_index=20 * i)))
        if i % 10 == 0:
            out.append((f"walkweigh/demo/{SCALE}/raw/tags", m.TagRead(
                seq=i // 10, t_ns=t, scale=SCALE, tag="982000001088420", raw="982 000001088420")))
            out.append((f"walkweigh/demo/{SCALE}/weights", m.Weight(
                seq=i // 10, t_ns=t, scale=SCALE, crossing_index=i // 10, tag="982000001088420",
                weight_kg=612.5, uncertainty_kg=1.25, status="ok", method="mean")))
            out.append((f"walkweigh/demo/{SCALE}/health/store", m.Health(
                seq=i // 10, t_ns=t, scale=SCALE, service="store", state="ok", detail="x",
                counters={"recorded": i})))
    return out


def _like_protobufjs(b: m.SampleBatch) -> dict:
    """A batch as protobufjs's ``toObject(..., {longs: String})`` gives it, NaN as JSON null."""
    return {"seq": str(b.seq), "t_ns": str(b.t_ns), "scale": b.scale, "rate_hz": b.rate_hz,
            "sample_t_ns": [str(t) for t in b.sample_t_ns], "force_kg": b.force_kg, "flags": b.flags,
            "first_index": str(b.first_index)}


def _python_view(path):
    by_topic = {}
    for rec in read_records(path):
        msg = rec.decode()
        if rec.message_encoding == "protobuf":
            schema, first = samples_pb.SCHEMA_NAME, _like_protobufjs(msg)
        else:
            schema, first = rec.schema, json.loads(rec.data)
        t = by_topic.setdefault(rec.topic, {"count": 0, "schema": schema, "encoding": rec.message_encoding,
                                            "sequences": [], "first": first})
        t["count"] += 1
        t["sequences"].append(msg.seq)
    return by_topic


def _assert_same(node_out, path, sequences=True):
    seen = json.loads(node_out)
    assert seen["profile"] == "walkweigh"
    py = _python_view(path)
    assert set(seen["topics"]) == set(py)
    # The raw samples are protobuf, decoded by node from the file's own FileDescriptorSet.
    assert seen["topics"][f"walkweigh/demo/{SCALE}/raw/samples"]["messageEncoding"] == "protobuf"
    for topic, t in seen["topics"].items():
        if py[topic]["encoding"] == "protobuf":
            assert t["schemaEncoding"] == "protobuf" and t["messageEncoding"] == "protobuf"
        else:
            assert t["schemaEncoding"] == "jsonschema" and t["messageEncoding"] == "json"
            m.decode(m.BY_SCHEMA[t["schema"]], json.dumps(t["first"]).encode())
        assert t["schema"] == t["schemaTitle"] == py[topic]["schema"]
        assert t["count"] == py[topic]["count"]
        if sequences:  # the MCAP record sequence carries the message seq
            assert sorted(t["sequences"]) == sorted(py[topic]["sequences"])
        assert t["first"] == py[topic]["first"]


def test_node_reads_a_complete_recording(tmp_path):
    path = tmp_path / "rec.mcap"
    with McapWriter(path, chunk_size=4096) as w:
        for topic, msg in _messages(200):
            w.write_message(topic, msg)
    cp = _node(path)
    assert cp.returncode == 0, cp.stderr
    _assert_same(cp.stdout, path)
    assert json.loads(cp.stdout)["topics"][f"walkweigh/demo/{SCALE}/raw/samples"]["count"] == 200


_KILLED_WRITER = """
import sys, time
from shared.recording import McapWriter
from tests.store.test_mcap_node import _messages
w = McapWriter(sys.argv[1])
for k, (topic, msg) in enumerate(_messages(300)):
    w.write_message(topic, msg)
    if k == 200:
        w.flush()
print("flushed", flush=True)
time.sleep(60)
"""


def test_node_reads_what_recover_makes_of_a_killed_writer(tmp_path):
    path = tmp_path / "killed.mcap"
    root = Path(__file__).resolve().parents[2]
    p = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], stdout=subprocess.PIPE,
                         text=True, cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
    try:
        assert p.stdout.readline().strip() == "flushed"
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    report = ReadReport()
    kept = list(read_records(path, report=report))
    assert report.truncated
    flushed = _messages(300)[:201]
    assert [r.data for r in kept] == [encode_for_recording(msg)[1] for _, msg in flushed]
    assert _node(path).returncode != 0  # no footer: the indexed reader refuses it, hence recover
    fixed = tmp_path / "fixed.mcap"
    n, rep = recover(path, fixed)
    assert n == len(flushed) and rep.truncated
    cp = _node(fixed)
    assert cp.returncode == 0, cp.stderr
    # shared.recording.recover does not copy the MCAP sequence field (the payload keeps seq)
    _assert_same(cp.stdout, fixed, sequences=False)
    counts = Counter(topic for topic, _ in flushed)
    assert {k: v["count"] for k, v in json.loads(cp.stdout)["topics"].items()} == dict(counts)
