import json
import os
import struct

import pytest
from conftest import official_message_class
from mcap.exceptions import McapError
from mcap.reader import make_reader

from shared import messages as m
from shared import samples_pb
from shared.keys import KEYS
from shared.recording import McapWriter, ReadReport, RotatingRecorder, read_records, recover

TOPIC = KEYS["samples"].expr("hof", "w1")


def _batch(i: int) -> m.SampleBatch:
    t0 = 1_700_000_000 * 10**9 + i * 10**8
    return m.SampleBatch(seq=i, t_ns=t0, scale="w1", rate_hz=100.0,
                         sample_t_ns=[t0 + k * 10**7 for k in range(10)],
                         force_kg=[float(i + k) for k in range(10)], first_index=10 * i)


def test_written_file_reads_back_with_the_mcap_reader(tmp_path):
    path = tmp_path / "a.mcap"
    with McapWriter(path) as w:
        for i in range(50):
            w.write_message(TOPIC, _batch(i))
        w.write_message(KEYS["tags"].expr("hof", "w1"),
                        m.TagRead(seq=0, t_ns=1, scale="w1", tag="982000001088420"))
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 51
        schemas = {s.name: s for s in summary.schemas.values()}
        # Sample batches in protobuf (schema: a FileDescriptorSet), everything else JSON.
        assert set(schemas) == {samples_pb.SCHEMA_NAME, m.TagRead.SCHEMA}
        assert schemas[samples_pb.SCHEMA_NAME].encoding == "protobuf"
        assert schemas[m.TagRead.SCHEMA].encoding == "jsonschema"
        json.loads(schemas[m.TagRead.SCHEMA].data)
        msgs = list(reader.iter_messages(topics=[TOPIC]))
        assert len(msgs) == 50
        sch, ch, msg = msgs[7]
        assert ch.message_encoding == "protobuf"
        assert official_message_class(sch.data, sch.name).FromString(msg.data).first_index == 70
        assert msg.log_time == _batch(7).t_ns and msg.sequence == 7
        (tag,) = reader.iter_messages(topics=[KEYS["tags"].expr("hof", "w1")])
        assert tag[1].message_encoding == "json" and json.loads(tag[2].data)["tag"] == "982000001088420"


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_fast_chunk_parser_gives_what_the_mcap_reader_gives(tmp_path, compression):
    """read_records parses chunks itself (speed); mcap's reader is the reference."""
    from mcap.writer import CompressionType, Writer

    path = tmp_path / "many.mcap"
    tags = KEYS["tags"].expr("hof", "w1")
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096, compression=CompressionType[compression.upper()])
        w.start()
        sid = w.register_schema(m.SampleBatch.SCHEMA, "jsonschema", m.schema_json(m.SampleBatch))
        tid = w.register_schema(m.TagRead.SCHEMA, "jsonschema", m.schema_json(m.TagRead))
        cs = w.register_channel(TOPIC, "json", sid)
        ct = w.register_channel(tags, "json", tid)
        cf = w.register_channel("/foreign", "cbor", 0)
        for i in range(300):
            b = _batch(i)
            w.add_message(cs, log_time=b.t_ns + 7, data=m.encode(b), publish_time=b.t_ns, sequence=i)
            if i % 7 == 0:
                w.add_message(ct, log_time=b.t_ns, publish_time=b.t_ns - 5, sequence=i, data=m.encode(
                    m.TagRead(seq=i, t_ns=b.t_ns, scale="w1", tag="982000001088420")))
            if i % 50 == 0:
                w.add_message(cf, log_time=i, publish_time=i, data=bytes([i % 256]) * i)
        w.finish()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert len(summary.chunk_indexes) > 10
        want = [(c.topic, s.name if s else "", msg.log_time, msg.publish_time, bytes(msg.data),
                 c.message_encoding)
                for s, c, msg in make_reader(f).iter_messages(log_time_order=False)]
    report = ReadReport()
    got = [(r.topic, r.schema, r.log_time_ns, r.publish_time_ns, r.data, r.message_encoding)
           for r in read_records(path, report=report)]
    assert got == want and not report.truncated
    assert [g for g in got if g[0] == tags] == [
        (r.topic, r.schema, r.log_time_ns, r.publish_time_ns, r.data, r.message_encoding)
        for r in read_records(path, topics=[tags])]


def test_killed_writer_loses_at_most_the_unflushed_part(tmp_path):
    path = tmp_path / "killed.mcap"
    w = McapWriter(path)
    for i in range(100):
        w.write_message(TOPIC, _batch(i))
        if i % 10 == 9:
            w.flush()
    w.write_message(TOPIC, _batch(100))
    # The process dies here: no finish(), no footer. Simulate by copying the bytes on disk.
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data)
    with open(cut, "rb") as f, pytest.raises((McapError, struct.error, EOFError)):
        make_reader(f).get_summary().statistics  # noqa: B018
    rep = ReadReport()
    got = [r.decode() for r in read_records(cut, report=rep)]
    assert rep.truncated
    assert [b.seq for b in got] == list(range(100))
    n, rep2 = recover(cut, tmp_path / "fixed.mcap")
    assert n == 100 and rep2.truncated
    with open(tmp_path / "fixed.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 100


def test_garbage_and_half_files(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="not an MCAP file"):
        list(read_records(bad))
    good = tmp_path / "g.mcap"
    with McapWriter(good) as w:
        for i in range(30):
            w.write_message(TOPIC, _batch(i))
            w.flush()
    data = good.read_bytes()
    for frac in (0.3, 0.5, 0.9):
        part = tmp_path / f"p{frac}.mcap"
        part.write_bytes(data[: int(len(data) * frac)])
        rep = ReadReport()
        seqs = [r.decode().seq for r in read_records(part, report=rep)]
        assert rep.truncated and seqs == list(range(len(seqs)))


def test_rotation_by_size_and_time(tmp_path):
    now = [0.0]
    rec = RotatingRecorder(tmp_path, "w1", rotate_s=10.0, rotate_bytes=4000, flush_s=0.5,
                           clock=lambda: now[0])
    for i in range(40):
        b = _batch(i)
        rec.write(TOPIC, b.SCHEMA, m.encode(b), b.t_ns, b.t_ns, b.seq)
        now[0] += 0.1
    n_size = len(rec.files)
    assert n_size >= 2
    now[0] += 11.0
    b = _batch(40)
    rec.write(TOPIC, b.SCHEMA, m.encode(b), b.t_ns, b.t_ns, b.seq)
    rec.close()
    assert len(rec.files) == n_size + 1
    seqs = [r.decode().seq for f in rec.files for r in read_records(f)]
    assert seqs == list(range(41))
    assert all(os.path.getsize(f) > 0 for f in rec.files)


def test_raw_inputs_order_by_time_also_with_a_time_beyond_int64(tmp_path):
    from shared.recording import SampleArrays, raw_inputs

    path = tmp_path / "odd.mcap"
    tags = KEYS["tags"].expr("hof", "w1")
    with McapWriter(path) as w:
        odd = m.TagRead(seq=0, t_ns=2**70, scale="w1", tag="982000000000009")  # its MCAP times are sane
        w.write(tags, odd.SCHEMA, m.encode(odd), 5, 5, 0)
        for i in (3, 1, 2):
            w.write_message(TOPIC, _batch(i))
        w.write_message(tags, m.TagRead(seq=1, t_ns=_batch(2).t_ns, scale="w1", tag="982000000000001"))
    for arrays in (False, True):
        got = list(raw_inputs(path, arrays=arrays))
        b = "SampleArrays" if arrays else "SampleBatch"
        assert [type(g).__name__ for g in got] == [b, "TagRead", b, b, "TagRead"]
        firsts = [int(g.t_ns[0]) if isinstance(g, SampleArrays) else g.t_ns for g in got]
        assert firsts[:4] == [_batch(1).t_ns, _batch(2).t_ns, _batch(2).t_ns, _batch(3).t_ns]
        assert got[-1].t_ns == 2**70


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_a_flipped_bit_in_a_chunk_never_gives_a_changed_sample(tmp_path, compression):
    """Packed floats have no redundancy: a flipped bit is still a valid force. The chunk CRC is
    checked, so a damaged chunk gives no message (counted as truncation), never an altered one."""
    import random

    from mcap.writer import CompressionType, Writer

    from shared.recording import encode_for_recording, raw_inputs

    path = tmp_path / "good.mcap"
    sid_name, sid_data = samples_pb.SCHEMA_NAME, samples_pb.FILE_DESCRIPTOR_SET
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2048, compression=CompressionType[compression.upper()])
        w.start()
        cid = w.register_channel(TOPIC, "protobuf", w.register_schema(sid_name, "protobuf", sid_data))
        for i in range(200):
            b = _batch(i)
            enc, data = encode_for_recording(b)
            assert enc == "protobuf"
            w.add_message(cid, log_time=b.t_ns, publish_time=b.t_ns, sequence=i, data=data)
        w.finish()
    good = path.read_bytes()
    with open(path, "rb") as f:
        chunks = [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length)
                  for c in make_reader(f).get_summary().chunk_indexes]
    rng = random.Random(3)
    bad = tmp_path / "bad.mcap"
    damaged = 0
    for _ in range(150):
        a, b = rng.choice(chunks)
        pos = rng.randrange(a + 40, b)  # the chunk's data, past its header fields
        buf = bytearray(good)
        buf[pos] ^= 1 << rng.randrange(8)
        bad.write_bytes(bytes(buf))
        report = ReadReport()
        got = list(raw_inputs(bad, report, arrays=True))
        damaged += report.truncated
        for batch in got:
            i = (int(batch.t_ns[0]) - 1_700_000_000 * 10**9) // 10**8
            assert batch.force_kg.tolist() == _batch(int(i)).force_kg, "a changed sample came through"
    assert damaged > 100, "the flips did not reach the chunks"
