import json

import msgspec
import pytest

from shared import messages as m


def _examples():
    return [
        m.SampleBatch(seq=3, t_ns=10**18, scale="s1", rate_hz=100.0, sample_t_ns=[10**18, 10**18 + 10**7],
                      force_kg=[1.5, float("nan")], flags=[0, m.FLAG_MOTION], first_index=60),
        m.TagRead(seq=0, t_ns=10**18, scale="s1", tag="982000001088420", raw="LA 982 000001088420"),
        m.Crossing(seq=1, t_ns=5, scale="s1", index=1, tag=None, tag_source="none", t_on_ns=1, t_off_ns=5,
                   t_start_ns=2, t_end_ns=4, stages=["1", "2", "1"], crowded=False, status="ok",
                   reason="single", rate_hz=100.0, samples_kg=[600.0, 601.0]),
        m.Weight(seq=0, t_ns=5, scale="s1", crossing_index=1, tag="982000001088420", weight_kg=600.5,
                 uncertainty_kg=2.0, status="ok", method="mean"),
        m.DetectorTrace(seq=0, t_ns=1, scale="s1", sample_t_ns=[1], filtered_kg=[2.0], detector=[3.0]),
        m.Health(seq=0, t_ns=1, scale="s1", service="store", state="ok", detail="x", counters={"a": 1}),
        m.ReferenceWeight(seq=0, t_ns=0, tag="982000001088420", weight_kg=None, source="unknown"),
    ]


@pytest.mark.parametrize("msg", _examples(), ids=lambda x: type(x).__name__)
def test_round_trip_and_schema(msg):
    data = m.encode(msg)
    back = m.decode(type(msg), data)
    assert m.encode(back) == data
    schema = json.loads(m.schema_json(type(msg)))
    assert schema["title"] == type(msg).SCHEMA
    assert type(msg).SCHEMA.startswith("walkweigh.") and "/" in type(msg).SCHEMA
    body = schema["$defs"][type(msg).__name__]
    assert {"seq", "t_ns"} <= set(body["required"])


def test_every_type_is_registered_by_unique_schema_name():
    names = [t.SCHEMA for t in m.MESSAGE_TYPES]
    assert len(set(names)) == len(names)
    assert all(m.BY_SCHEMA[n].SCHEMA == n for n in names)


def test_wrong_payload_is_a_validation_error():
    with pytest.raises(msgspec.ValidationError):
        m.decode(m.Weight, b'{"seq": 0, "t_ns": 1}')
    with pytest.raises(msgspec.DecodeError):
        m.decode(m.Weight, b"\xff\x00garbage")


def test_weight_record_is_the_process_contract():
    w = m.Weight(seq=0, t_ns=1_700_000_123_456_000_000, scale="s", crossing_index=0, tag=None,
                 weight_kg=None, uncertainty_kg=float("nan"), status="unweighable", method="harmonic")
    rec = w.as_record()
    assert list(rec) == ["tag", "t", "weight_kg", "status", "method", "uncertainty_kg"]
    assert rec["t"] == pytest.approx(1_700_000_123.456)
    assert rec["weight_kg"] is None and rec["uncertainty_kg"] is None
    json.dumps(rec, allow_nan=False)
