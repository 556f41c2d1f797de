"""Bad input: fuzzed CSV imports, damaged and foreign MCAP files, NaN/inf floods, clock jumps.

The contract (DESIGN.md): bad input gets a clear ``ValueError`` or a counted rejection, never
another exception, never a weight made of garbage.
"""

from __future__ import annotations

import io
import json
import math
import random
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, Writer

from services.acquire import sources
from services.acquire.service import AcquirePublisher
from services.acquire.sources import sim_sessions
from services.pipeline import (
    ImportReport,
    import_csv,
    process_events,
    process_file,
    raw_events,
    read_rfid_csv,
    read_samples_csv,
)
from services.simtools import reference_herd
from shared import bus
from shared import messages as m
from shared.config import BusSettings, Settings
from shared.keys import KEYS
from shared.recording import McapWriter, ReadReport, encode_for_recording, read_records

FARM, SCALE = "demo", "scale1"
SEED, COWS = 5, 4
FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _tmpfile(data: bytes) -> Path:
    f = tempfile.NamedTemporaryFile(delete=False, suffix=".csv")  # noqa: SIM115 - path returned
    f.write(data)
    f.close()
    return Path(f.name)


# --------------------------------------------------------------------------- CSV import

_cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(2**70), 2**70).map(str),
    st.sampled_from(["", " ", "nan", "-inf", "1e400", "1e-400", "0x10", "1_000", "١٢", "\x00",
                     "982000123456789", "null", "None", "0", '"1"', "1,5", "\ufeff1"]),
    st.text(max_size=12),
)
_row = st.lists(_cell, min_size=0, max_size=4).map(",".join)


def _count_rows(text: str) -> int:
    # Lines as a text file yields them (universal newlines), not str.splitlines (which also
    # splits on \x1e, \u2028 and the like).
    lines = io.StringIO(text, newline=None).readlines()[1:]
    return sum(1 for ln in lines if ln.strip())


@FUZZ
@given(data=st.binary(max_size=400))
def test_random_bytes_give_a_value_error_or_counted_rows(data):
    path = _tmpfile(data)
    try:
        for reader in (read_samples_csv, read_rfid_csv):
            report = ImportReport()
            try:
                reader(path, report)
            except ValueError as exc:
                assert str(exc)
    finally:
        path.unlink()


@FUZZ
@given(header=st.text(max_size=30), rows=st.lists(_row, max_size=20))
def test_random_headers_are_refused_with_a_clear_message(header, rows):
    text = "\n".join([header, *rows]) + "\n"
    path = _tmpfile(text.encode("utf-8", "surrogatepass"))
    try:
        try:
            read_samples_csv(path, ImportReport())
        except ValueError as exc:
            assert "header" in str(exc) or "UTF-8" in str(exc) or str(path) in str(exc)
    finally:
        path.unlink()


@FUZZ
@given(rows=st.lists(_row, max_size=40), tag_rows=st.lists(_row, max_size=10))
def test_random_rows_are_imported_or_counted(rows, tag_rows, tmp_path_factory):
    folder = tmp_path_factory.mktemp("csv")
    s_path, r_path, out = folder / "s.csv", folder / "r.csv", folder / "out.mcap"
    s_text = "t,force_kg\n" + "\n".join(rows) + "\n"
    r_text = "t,tag\n" + "\n".join(tag_rows) + "\n"
    s_path.write_bytes(s_text.encode("utf-8", "surrogatepass"))
    r_path.write_bytes(r_text.encode("utf-8", "surrogatepass"))
    try:
        report = import_csv(s_path, r_path, out, FARM, SCALE)
    except ValueError as exc:
        assert str(exc)
        return
    # Every non-blank row is either imported or counted as rejected (non-finite forces are
    # kept as NaN samples and counted too).
    kept_nan = report.rejected.get("force not finite (kept as NaN)", 0)
    rejected = sum(report.rejected.values()) - kept_nan
    assert report.samples + report.tags + rejected == _count_rows(s_text) + _count_rows(r_text)
    back = list(read_records(out))
    assert sum(len(r.decode().force_kg) for r in back if r.schema == m.SampleBatch.SCHEMA) == report.samples
    assert sum(1 for r in back if r.schema == m.TagRead.SCHEMA) == report.tags


# --------------------------------------------------------------------------- MCAP reading

def _small_recording(path: Path, chunk_size: int = 2048) -> list[tuple[str, bytes]]:
    """A short simulated session as acquire would publish it, in small chunks."""
    (sess,) = list(sim_sessions(SEED, COWS, 1, 100.0, 1_700_000_000 * 10**9))
    written = []
    with McapWriter(path, chunk_size=chunk_size) as w:
        seq = {"s": 0, "t": 0}
        index = 0
        for ev in sources.session_events(sess, 50):
            if isinstance(ev, sources.TagEvent):
                msg: m.Message = m.TagRead(seq=seq["t"], t_ns=ev.t_ns, scale=SCALE, tag=ev.tag, raw=ev.raw)
                key = KEYS["tags"].expr(FARM, SCALE)
                seq["t"] += 1
            else:
                msg = m.SampleBatch(seq=seq["s"], t_ns=int(ev.t_ns[0]), scale=SCALE, rate_hz=ev.rate_hz,
                                    sample_t_ns=ev.t_ns.tolist(), force_kg=ev.force_kg.tolist(),
                                    first_index=index)
                index += len(ev.t_ns)
                key = KEYS["samples"].expr(FARM, SCALE)
                seq["s"] += 1
            w.write_message(key, msg)
            written.append((key, encode_for_recording(msg)[1]))  # the bytes a recording holds
    return written


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "small.mcap"
    written = _small_recording(path)
    return path, written


def _read_all(path: Path) -> tuple[list[tuple[str, bytes]], ReadReport]:
    report = ReadReport()
    return [(r.topic, r.data) for r in read_records(path, report=report)], report


def _tiny_recording(path: Path) -> list[tuple[str, bytes]]:
    """A few messages in chunks of a few hundred bytes: every byte of it can be a cut point."""
    t0 = 1_700_000_000 * 10**9
    written = []
    with McapWriter(path, chunk_size=300) as w:
        for i in range(10):
            t = t0 + i * 10**8
            msg: m.Message = m.SampleBatch(seq=i, t_ns=t, scale=SCALE, rate_hz=100.0,
                                           sample_t_ns=[t + k * 10**7 for k in range(10)],
                                           force_kg=[600.0 + k for k in range(10)], first_index=10 * i)
            key = KEYS["samples"].expr(FARM, SCALE)
            if i % 5 == 2:
                msg = m.TagRead(seq=i, t_ns=t, scale=SCALE, tag="982000000000001", raw="r")
                key = KEYS["tags"].expr(FARM, SCALE)
            w.write_message(key, msg)
            written.append((key, encode_for_recording(msg)[1]))  # the bytes a recording holds
    return written


def test_truncated_at_every_cut_point_reads_a_prefix(tmp_path):
    path = tmp_path / "tiny.mcap"
    written = _tiny_recording(path)
    data = path.read_bytes()
    cut_file = tmp_path / "cut.mcap"
    longest = 0
    for cut in range(len(data) + 1):
        cut_file.write_bytes(data[:cut])
        try:
            got, report = _read_all(cut_file)
        except ValueError as exc:
            # Only a file cut inside its magic is not an MCAP file at all.
            assert cut < 8, (cut, exc)
            continue
        assert got == written[:len(got)], f"cut at {cut}: not a prefix of what was written"
        assert report.truncated == (cut < len(data)), cut
        assert len(got) >= longest, f"cut at {cut}: less read than from a shorter cut"
        longest = len(got)
    assert longest == len(written)


def test_process_reads_what_a_truncated_recording_holds(recording, tmp_path):
    path, written = recording
    data = path.read_bytes()
    cut_file = tmp_path / "cut.mcap"
    herd = reference_herd(SEED, COWS)
    (sess,) = list(sim_sessions(SEED, COWS, 1, 100.0, 0))
    true_kg = {c.tag: c.weight_kg for c in sess.cows}
    weighed = []
    for cut in np.linspace(8, len(data), 30).astype(int):
        cut_file.write_bytes(data[:cut])
        results = process_file(cut_file, Settings(), herd, None)
        for r in results:
            if r.weight_kg is not None and r.crossing.tag in true_kg:
                assert abs(r.weight_kg / true_kg[r.crossing.tag] - 1) < 0.05, (cut, r)
        weighed.append(sum(r.weight_kg is not None for r in results))
    assert weighed[-1] >= 1
    assert weighed == sorted(weighed) or max(weighed) - min(weighed) <= len(true_kg)


def test_flipped_bytes_never_crash_and_never_repeat_a_message(recording, tmp_path):
    path, written = recording
    data = path.read_bytes()
    rng = random.Random(8)
    bad = tmp_path / "flipped.mcap"
    herd = reference_herd(SEED, COWS)
    originals = set(written)
    for trial in range(300):
        buf = bytearray(data)
        for _ in range(rng.choice([1, 1, 2, 8])):
            pos = rng.randrange(len(buf))
            buf[pos] ^= 1 << rng.randrange(8)
        bad.write_bytes(bytes(buf))
        try:
            got, _ = _read_all(bad)
        except ValueError:
            continue
        # A damaged message may come out damaged, but no message comes out twice.
        same = [g for g in got if g in originals]
        assert len(same) == len(set(same)), f"trial {trial}: a message read twice"
        if trial % 10 == 0:
            results = process_file(bad, Settings(), herd, None)
            assert all(r.weight_kg is None or math.isfinite(r.weight_kg) for r in results)


def _foreign_file(path: Path) -> None:
    """A file by the plain ``mcap`` Writer: foreign schemas, other encodings, wrong payloads."""
    batch = m.SampleBatch(seq=0, t_ns=10**18, scale=SCALE, rate_hz=100.0,
                          sample_t_ns=[10**18 + i * 10**7 for i in range(100)],
                          force_kg=[650.0] * 100)
    tag = m.TagRead(seq=0, t_ns=10**18 + 5 * 10**8, scale=SCALE, tag="982000000000001", raw="x")
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="ros2", library="someone else")
        foreign = w.register_schema("foo.Bar", "jsonschema", b"{}")
        ros = w.register_schema(m.SampleBatch.SCHEMA, "ros2msg", b"float64 x")
        wrong = w.register_schema(m.SampleBatch.SCHEMA, "jsonschema", m.schema_json(m.SampleBatch))
        tags = w.register_schema(m.TagRead.SCHEMA, "jsonschema", m.schema_json(m.TagRead))
        channels = {
            "foreign": w.register_channel("/foo", "json", foreign),
            "cdr": w.register_channel("/cdr", "cdr", ros),
            "wrong": w.register_channel("walkweigh/demo/scale1/samples", "json", wrong),
            "noschema": w.register_channel("/raw", "protobuf", 0),
            "tags": w.register_channel("walkweigh/demo/scale1/tags", "json", tags),
        }
        w.add_message(channels["foreign"], 1, json.dumps({"a": 1}).encode(), 1)
        w.add_message(channels["cdr"], 2, b"\x00\x01\x00\x00" + bytes(8), 2)
        # A walkweigh schema name with a payload of another type, and one that is not JSON.
        w.add_message(channels["wrong"], 3, m.encode(tag), 3)
        w.add_message(channels["wrong"], 4, b"\xff\xfe not json", 4)
        w.add_message(channels["wrong"], 5, m.encode(batch), 5)
        w.add_message(channels["noschema"], 6, b"\x08\x01", 6)
        w.add_message(channels["tags"], 7, m.encode(batch), 7)
        w.add_message(channels["tags"], 8, m.encode(tag), 8)
        w.finish()


def test_foreign_schemas_and_encodings_are_skipped_and_counted(tmp_path):
    path = tmp_path / "foreign.mcap"
    _foreign_file(path)
    recs = list(read_records(path))
    assert len(recs) == 8
    report = ReadReport()
    events = list(raw_events(path, report))
    # The one good batch and the one good tag read; the other six are counted.
    assert sorted(k for k, _ in events) == ["samples", "tag"]
    assert report.skipped == 6, report
    results = process_file(path, Settings(), {}, None)
    assert all(r.weight_kg is None or math.isfinite(r.weight_kg) for r in results)


def test_process_command_on_a_foreign_file_exits_cleanly(tmp_path):
    from services.cli import main as cli

    path = tmp_path / "foreign.mcap"
    _foreign_file(path)
    out = tmp_path / "w.jsonl"
    assert cli(["process", str(path), "--out", str(out)]) == 0
    for line in out.read_text().splitlines():
        rec = json.loads(line)
        assert rec["weight_kg"] is None or math.isfinite(rec["weight_kg"])


def test_not_an_mcap_file_is_a_value_error(tmp_path):
    for data in (b"", b"\x89MCAP", b"hello world, not a recording at all", bytes(range(256))):
        p = tmp_path / "x.mcap"
        p.write_bytes(data)
        with pytest.raises(ValueError, match="not an MCAP file"):
            list(read_records(p))


# --------------------------------------------------------------------------- NaN, inf, clock jumps

def _session_batches(t_shift_ns=None, force_map=None, batch=50):
    """Events of one simulated session; ``t_shift_ns(t) -> t'`` and ``force_map(x) -> x'``."""
    (sess,) = list(sim_sessions(SEED, COWS, 1, 100.0, 1_700_000_000 * 10**9))
    t = sess.t_ns.copy() if t_shift_ns is None else t_shift_ns(sess.t_ns.copy())
    x = np.asarray(sess.force_kg, dtype=np.float64).copy()
    if force_map is not None:
        x = force_map(x)
    # Each tag read stays with the sample it came with, wherever the clock put that sample.
    tag_orig = sess.t0_ns + np.round(np.asarray(sess.tag_t_s) * 1e9).astype(np.int64)
    tag_idx = np.searchsorted(sess.t_ns, tag_orig).clip(0, len(t) - 1)
    events: list[tuple[str, m.Message]] = []
    k = 0
    for i in range(0, len(t), batch):
        j = min(i + batch, len(t))
        while k < len(tag_idx) and tag_idx[k] < j:
            events.append(("tag", m.TagRead(seq=k, t_ns=int(t[tag_idx[k]]), scale=SCALE,
                                            tag=sess.tag_ids[k])))
            k += 1
        events.append(("samples", m.SampleBatch(
            seq=i // batch, t_ns=int(t[i]), scale=SCALE, rate_hz=100.0, sample_t_ns=t[i:j].tolist(),
            force_kg=x[i:j].tolist(), first_index=i)))
    return sess, events


def _weights(events, stats=None):
    herd = reference_herd(SEED, COWS)
    return list(process_events(events, Settings(), herd.get, stats=stats))


def test_nan_and_inf_floods_give_no_weight_from_garbage():
    rng = np.random.default_rng(3)

    def flood(x):
        x = x.copy()
        n = len(x)
        # Long floods (seconds of NaN / +inf / -inf) and scattered single bad samples.
        for value, start in ((math.nan, 0.2), (math.inf, 0.5), (-math.inf, 0.8)):
            a = int(start * n)
            x[a:a + 300] = value
        x[rng.choice(n, 200, replace=False)] = math.nan
        return x

    sess, events = _session_batches(force_map=flood)
    stats: dict[str, int] = {}
    results = _weights(events, stats)
    true_kg = {c.tag: c.weight_kg for c in sess.cows}
    for r in results:
        if r.weight_kg is not None:
            assert math.isfinite(r.weight_kg)
            if r.crossing.tag in true_kg:
                assert abs(r.weight_kg / true_kg[r.crossing.tag] - 1) < 0.05
    assert stats["samples_not_finite"] >= 900 + 150
    # the scattered single ones are bridged (max_bridge_s), the floods are not
    assert 150 <= stats["samples_bridged"] <= 200


def test_all_nan_stream_gives_no_weight():
    sess, events = _session_batches(force_map=lambda x: np.full_like(x, math.nan))
    stats: dict[str, int] = {}
    results = _weights(events, stats)
    assert all(r.weight_kg is None for r in results)
    assert stats["samples_not_finite"] == len(sess.force_kg)


@pytest.mark.parametrize("jump_s", [3600.0, -3600.0])
def test_clock_jump_in_the_stream(jump_s):
    (sess,) = list(sim_sessions(SEED, COWS, 1, 100.0, 1_700_000_000 * 10**9))
    mid = len(sess.t_ns) // 2
    jump = int(jump_s * 1e9)
    _, events = _session_batches(t_shift_ns=lambda t: np.where(np.arange(len(t)) >= mid, t + jump, t))
    stats: dict[str, int] = {}
    results = _weights(events, stats)
    assert stats["gaps"] >= 1
    true_kg = {c.tag: c.weight_kg for c in sess.cows}
    for r in results:
        if r.weight_kg is not None and r.crossing.tag in true_kg:
            assert abs(r.weight_kg / true_kg[r.crossing.tag] - 1) < 0.05, r
    assert any(r.weight_kg is not None for r in results)


def test_acquire_publisher_drops_and_counts_samples_going_back_in_time(hub_endpoint):
    conf = BusSettings(mode="peer", listen=(hub_endpoint,), connect=())
    s = Settings()
    received: list[m.SampleBatch] = []
    got = threading.Event()
    with bus.open_session(conf) as session:
        sub = bus.subscribe(session, KEYS["samples"].expr(s.bus.farm, s.bus.scale), m.SampleBatch,
                            lambda k, b: (received.append(b), got.set()))
        from shared.service import Health

        health = Health(session, s, "acquire")
        pub = AcquirePublisher(session, s, health)
        t0 = 1_700_000_000 * 10**9
        step = 10**7
        hour = 3600 * 10**9
        t = t0 + step * np.arange(100, dtype=np.int64)
        batches = [
            t[:50],
            t[50:] + hour,                      # forward: kept, a gap for the segmenter
            t[50:] - hour,                      # backwards: dropped, counted
            # mixed: on after the last one published, back an hour, on again
            np.concatenate([t[:10] + hour + 100 * step, t[60:70] - hour, t[70:] + 2 * hour]),
        ]
        for b in batches:
            pub.publish(sources.Samples(b, np.full(len(b), 600.0), 100.0))
        expected_out = 50 + 50 + 0 + 40
        end = threading.Event()
        for _ in range(100):
            if sum(len(b.force_kg) for b in received) >= expected_out:
                break
            end.wait(0.05)
        sub.undeclare()
    assert health.counters["rejected_time_backwards"] == 50 + 10
    assert health.counters["samples_out"] == expected_out
    times = [t for b in received for t in b.sample_t_ns]
    assert len(times) == expected_out
    assert times == sorted(times)
    index = [b.first_index for b in received]
    assert index == [0, 50, 100]


@pytest.mark.parametrize("declared_hz", [200.0, 100.0])
def test_a_scale_at_twice_the_configured_rate_is_segmented_at_the_rate_it_has(declared_hz):
    # The indicator sends 200 Hz; its batches say 200 Hz (acquire measured it) or still the
    # configured 100 Hz. Either way the segmenter must work at the rate the timestamps show.
    (sess,) = list(sim_sessions(SEED, 6, 1, 200.0, 1_700_000_000 * 10**9))
    true_kg = {c.tag: c.weight_kg for c in sess.cows}
    events: list[tuple[str, m.Message]] = []
    index = 0
    for ev in sources.session_events(sess, 40):
        if isinstance(ev, sources.TagEvent):
            events.append(("tag", m.TagRead(seq=0, t_ns=ev.t_ns, scale=SCALE, tag=ev.tag)))
        else:
            events.append(("samples", m.SampleBatch(
                seq=0, t_ns=int(ev.t_ns[0]), scale=SCALE, rate_hz=declared_hz,
                sample_t_ns=ev.t_ns.tolist(), force_kg=ev.force_kg.tolist(), first_index=index)))
            index += len(ev.t_ns)
    assert m.batch_rate_hz(events[-1][1] if events[-1][0] == "samples" else events[-2][1]) == 200.0
    results = list(process_events(events, Settings(), reference_herd(SEED, 6).get))
    weighed = {r.crossing.tag: r.weight_kg for r in results if r.weight_kg is not None}
    # At the declared 100 Hz the segmenter weighed 2 of these 6 cows; at the seen rate, 4.
    assert len(weighed) >= 4, results
    for tag, kg in weighed.items():
        assert abs(kg / true_kg[tag] - 1) < 0.03, (tag, kg, true_kg[tag])


def test_batch_rate_is_the_declared_one_when_the_timestamps_agree_or_are_too_few():
    t0 = 10**18

    def batch(rate, step_ns, n):
        return m.SampleBatch(seq=0, t_ns=t0, scale=SCALE, rate_hz=rate,
                             sample_t_ns=[t0 + k * step_ns for k in range(n)], force_kg=[1.0] * n)

    assert m.batch_rate_hz(batch(100.0, 10_300_000, 20)) == 100.0
    assert m.batch_rate_hz(batch(100.0, 5_000_000, 20)) == 200.0
    assert m.batch_rate_hz(batch(100.0, 5_000_000, 3)) == 100.0
    assert m.batch_rate_hz(batch(100.0, 0, 20)) == 100.0
    with pytest.raises(ValueError, match="tolerance"):
        m.batch_rate_hz(batch(100.0, 1, 20), tolerance=0)
