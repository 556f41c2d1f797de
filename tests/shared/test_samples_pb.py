"""The protobuf form of recorded sample batches: exact round trip, the official library agrees,
both forms read back, bad bytes are counted and never crash a reader."""

import math
import struct

import numpy as np
import pytest
from conftest import official_message_class
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from shared import messages as m
from shared import samples_pb as pb
from shared.keys import KEYS
from shared.recording import (
    McapWriter,
    ReadReport,
    SampleArrays,
    raw_inputs,
    read_records,
    recover,
    transcode_for_recording,
)

TOPIC = KEYS["samples"].expr("hof", "w1")
INT64 = st.integers(-(2**63), 2**63 - 1)
FORCE = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True))


def official_class():
    """The message class the official protobuf library builds from our FileDescriptorSet."""
    return official_message_class(pb.FILE_DESCRIPTOR_SET, pb.SCHEMA_NAME)


@st.composite
def batches(draw, n_max=30):
    n = draw(st.integers(0, n_max))
    flags = draw(st.one_of(st.just([]), st.lists(st.integers(0, 2**32 - 1), min_size=n, max_size=n)))
    return m.SampleBatch(
        seq=draw(INT64), t_ns=draw(INT64), scale=draw(st.text(max_size=12)),
        rate_hz=draw(st.floats(min_value=1e-300, allow_infinity=False)),
        sample_t_ns=draw(st.lists(INT64, min_size=n, max_size=n)),
        force_kg=draw(st.lists(FORCE, min_size=n, max_size=n)), flags=flags,
        first_index=draw(INT64))


def _finite_or_none(b: m.SampleBatch) -> list[float | None]:
    return [x if x is not None and math.isfinite(x) else None for x in b.force_kg]


@given(batches())
def test_round_trip_is_exact_and_equals_the_json_round_trip(b):
    back = pb.decode(pb.encode(b))
    assert back.seq == b.seq and back.t_ns == b.t_ns and back.first_index == b.first_index
    assert back.scale == b.scale and back.rate_hz == b.rate_hz
    assert back.sample_t_ns == b.sample_t_ns and back.flags == b.flags
    assert back.force_kg == _finite_or_none(b)  # NaN and inf: None, as JSON null
    # What the bus JSON would decode to: the protobuf record holds the same batch.
    assert back == m.decode(m.SampleBatch, m.encode(b))


@given(batches())
def test_decode_fields_gives_the_arrays_of_the_batch(b):
    f = pb.decode_fields(pb.encode(b))
    assert f.sample_t_ns.dtype == np.int64 and f.force_kg.dtype == np.float64
    assert f.sample_t_ns.tolist() == b.sample_t_ns
    want = [math.nan if x is None or not math.isfinite(x) else x for x in b.force_kg]
    np.testing.assert_array_equal(f.force_kg, np.array(want, dtype=np.float64))
    assert f.flags.tolist() == b.flags
    assert not f.sample_t_ns.flags.writeable  # a view of the message bytes


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(batches())
def test_the_official_protobuf_library_reads_every_field_as_we_wrote_it(b):
    o = official_class().FromString(pb.encode(b))
    assert (o.seq, o.t_ns, o.scale, o.rate_hz, o.first_index) == (b.seq, b.t_ns, b.scale, b.rate_hz,
                                                                 b.first_index)
    assert list(o.sample_t_ns) == b.sample_t_ns and list(o.flags) == b.flags
    assert [x if math.isfinite(x) else None for x in o.force_kg] == _finite_or_none(b)
    assert all(math.isnan(x) for x, y in zip(o.force_kg, _finite_or_none(b), strict=True) if y is None)
    # and the other way: what the official library writes, we read
    assert pb.decode(o.SerializeToString()) == pb.decode(pb.encode(b))


def test_the_schema_is_a_file_descriptor_set_of_the_documented_message():
    from google.protobuf import descriptor_pb2

    (f,) = descriptor_pb2.FileDescriptorSet.FromString(pb.FILE_DESCRIPTOR_SET).file
    assert f.package == "walkweigh.v1" and f.syntax == "proto3"
    (msg,) = f.message_type
    assert f"{f.package}.{msg.name}" == pb.SCHEMA_NAME
    T = descriptor_pb2.FieldDescriptorProto
    got = {(x.name, x.number, x.type, x.label == T.LABEL_REPEATED) for x in msg.field}
    assert got == {("seq", 1, T.TYPE_INT64, False), ("t_ns", 2, T.TYPE_SFIXED64, False),
                   ("scale", 3, T.TYPE_STRING, False), ("rate_hz", 4, T.TYPE_DOUBLE, False),
                   ("sample_t_ns", 5, T.TYPE_SFIXED64, True), ("force_kg", 6, T.TYPE_DOUBLE, True),
                   ("flags", 7, T.TYPE_FIXED32, True), ("first_index", 8, T.TYPE_INT64, False)}
    # the fields the module's docstring declares, in its .proto text
    for x in msg.field:
        assert f"{x.name} = {x.number};" in pb.__doc__


def test_unpacked_repeated_fields_and_unknown_fields_are_read():
    b = m.SampleBatch(seq=1, t_ns=5, scale="w1", rate_hz=100.0, sample_t_ns=[7, 8], force_kg=[1.5, None],
                      flags=[1, 2], first_index=3)
    unpacked = (b"\x08\x01" + b"\x11" + struct.pack("<q", 5) + b"\x1a\x02w1" + b"\x21" + struct.pack("<d", 100.0)
                + b"".join(b"\x29" + struct.pack("<q", t) for t in (7, 8))
                + b"\x31" + struct.pack("<d", 1.5) + b"\x31" + struct.pack("<d", math.nan)
                + b"".join(b"\x3d" + struct.pack("<I", x) for x in (1, 2))
                + b"\x98\x06\x2a"  # unknown field 99, varint
                + b"\x40\x03")
    assert pb.decode(unpacked) == b


def test_what_protobuf_cannot_hold_is_recorded_as_json(tmp_path):
    big = m.SampleBatch(seq=2**64 - 1, t_ns=10, scale="w1", rate_hz=100.0, sample_t_ns=[10], force_kg=[1.0])
    late = m.SampleBatch(seq=1, t_ns=10, scale="w1", rate_hz=100.0, sample_t_ns=[2**63], force_kg=[1.0])
    neg_flag = m.SampleBatch(seq=2, t_ns=10, scale="w1", rate_hz=100.0, sample_t_ns=[10], force_kg=[1.0],
                             flags=[-1])
    ok = m.SampleBatch(seq=3, t_ns=10, scale="w1", rate_hz=100.0, sample_t_ns=[10], force_kg=[1.0])
    for b in (big, late, neg_flag):
        with pytest.raises(ValueError):
            pb.encode(b)
    path = tmp_path / "mixed.mcap"
    with McapWriter(path) as w:
        for b in (big, late, neg_flag, ok):
            w.write_message(TOPIC, b)
    recs = list(read_records(path))
    assert [r.message_encoding for r in recs] == ["json", "json", "json", "protobuf"]
    assert [r.decode() for r in recs] == [big, late, neg_flag, ok]


def _write_bad(path, payloads):
    """A recording with one good protobuf batch, then each payload on the protobuf channel."""
    good = m.SampleBatch(seq=0, t_ns=10**18, scale="w1", rate_hz=100.0,
                         sample_t_ns=[10**18 + k * 10**7 for k in range(5)], force_kg=[1.0] * 5)
    with McapWriter(path) as w:
        w.write_message(TOPIC, good)
        for i, data in enumerate(payloads):
            w.write(TOPIC, m.SampleBatch.SCHEMA, data, 10**18 + i, 10**18 + i, i, encoding="protobuf")
    return good


GOOD = pb.encode(m.SampleBatch(seq=4, t_ns=10**18, scale="w1", rate_hz=100.0,
                               sample_t_ns=[10**18 + k * 10**7 for k in range(20)],
                               force_kg=[600.0 + k for k in range(20)], flags=[1] * 20, first_index=80))


@settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cuts=st.lists(st.integers(0, len(GOOD) - 1), min_size=1, max_size=5),
       garbage=st.lists(st.binary(max_size=64), max_size=5),
       flips=st.lists(st.tuples(st.integers(0, len(GOOD) - 1), st.integers(0, 7)), max_size=3))
def test_cut_garbage_and_flipped_payloads_are_counted_not_a_crash(tmp_path_factory, cuts, garbage, flips):
    flipped = bytearray(GOOD)
    for pos, bit in flips:
        flipped[pos] ^= 1 << bit
    payloads = [GOOD[:c] for c in cuts] + garbage + [bytes(flipped)]
    path = tmp_path_factory.mktemp("bad") / "bad.mcap"
    _write_bad(path, payloads)
    decoded = []
    for data in payloads:
        try:
            decoded.append(pb.decode(data))
        except pb.DecodeError:
            pass
    # a decodable payload is input when of the first scale with samples; the others are counted
    wanted = 1 + sum(1 for b in decoded if b.scale == "w1" and b.sample_t_ns)
    for arrays in (False, True):
        report = ReadReport()
        got = list(raw_inputs(path, report, arrays=arrays))
        assert report.skipped == len(payloads) - len(decoded)
        assert len(got) == wanted
        assert all(isinstance(g, SampleArrays if arrays else m.SampleBatch) for g in got)


@given(st.binary(max_size=200))
def test_any_bytes_decode_or_raise_decode_error(data):
    try:
        b = pb.decode(data)
    except pb.DecodeError:
        return
    assert len(b.sample_t_ns) == len(b.force_kg)


def test_every_cut_of_a_message_is_rejected():
    for cut in range(len(GOOD)):
        try:
            b = pb.decode(GOOD[:cut])
        except pb.DecodeError:
            continue
        # a cut on a field boundary is a valid shorter message: it must still be consistent
        assert len(b.sample_t_ns) == len(b.force_kg)


def test_raw_inputs_read_json_and_protobuf_batches_alike(tmp_path):
    batches_ = [m.SampleBatch(seq=i, t_ns=10**18 + i * 10**9, scale="w1", rate_hz=100.0,
                              sample_t_ns=[10**18 + i * 10**9 + k * 10**7 for k in range(10)],
                              force_kg=[None if k == 4 else 600.0 + k for k in range(10)],
                              flags=[k % 3 for k in range(10)], first_index=10 * i) for i in range(6)]
    old, new = tmp_path / "json.mcap", tmp_path / "pb.mcap"
    with McapWriter(old) as w:
        for b in batches_:
            w.write(TOPIC, b.SCHEMA, m.encode(b), b.t_ns, b.t_ns, b.seq)  # as recordings were made before
    with McapWriter(new) as w:
        for b in batches_:
            w.write_message(TOPIC, b)
    assert {r.message_encoding for r in read_records(old)} == {"json"}
    assert {r.message_encoding for r in read_records(new)} == {"protobuf"}
    assert list(raw_inputs(old)) == list(raw_inputs(new)) == batches_
    a_old, a_new = list(raw_inputs(old, arrays=True)), list(raw_inputs(new, arrays=True))
    assert len(a_old) == len(a_new) == len(batches_)
    for x, y in zip(a_old, a_new, strict=True):
        assert (x.scale, x.rate_hz) == (y.scale, y.rate_hz)
        np.testing.assert_array_equal(x.t_ns, y.t_ns)
        np.testing.assert_array_equal(x.force_kg, y.force_kg)
    assert [r.decode() for r in read_records(new)] == batches_
    # recover keeps each message in its encoding
    fixed = tmp_path / "fixed.mcap"
    assert recover(new, fixed)[0] == len(batches_)
    assert [(r.message_encoding, r.data) for r in read_records(fixed)] == [
        (r.message_encoding, r.data) for r in read_records(new)]
    with open(fixed, "rb") as f:
        (sch,) = make_reader(f).get_summary().schemas.values()
    assert (sch.name, sch.encoding, sch.data) == (pb.SCHEMA_NAME, "protobuf", pb.FILE_DESCRIPTOR_SET)


def test_the_store_transcodes_good_batches_and_keeps_anything_else_as_it_came():
    b = m.SampleBatch(seq=1, t_ns=5, scale="w1", rate_hz=100.0, sample_t_ns=[5, 6], force_kg=[None, 2.5])
    encoding, data = transcode_for_recording(b.SCHEMA, m.encode(b))
    assert encoding == "protobuf" and pb.decode(data) == b
    tag = m.TagRead(seq=1, t_ns=5, scale="w1", tag="982000000000001")
    bad = b'{"seq": 2, "t_ns": 5, "scale": "w1", "rate_hz": 100.0, "sample_t_ns": [1], "force_kg": []}'
    huge = m.encode(m.SampleBatch(seq=2**64 - 1, t_ns=5, scale="w1", rate_hz=1.0, sample_t_ns=[], force_kg=[]))
    for schema, payload in ((tag.SCHEMA, m.encode(tag)), (b.SCHEMA, bad), (b.SCHEMA, b"not json"),
                            (b.SCHEMA, huge)):
        assert transcode_for_recording(schema, payload) == ("json", payload)
