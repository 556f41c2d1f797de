"""The replay source reads recordings as process does: time order, foreign and bad messages skipped."""

from services.acquire.sources import Samples, TagEvent, recorded
from shared import messages as m
from shared.keys import KEYS
from shared.recording import McapWriter

T0 = 1_700_000_000 * 10**9


def test_replay_source_skips_what_is_not_walkweigh_input(tmp_path):
    path = tmp_path / "r.mcap"
    s_key, t_key = KEYS["samples"].expr("hof", "w1"), KEYS["tags"].expr("hof", "w1")
    with McapWriter(path) as w:
        for i in (1, 0):  # written out of order: replayed in time order
            ts = [T0 + (10 * i + k) * 10**7 for k in range(10)]
            w.write_message(s_key, m.SampleBatch(seq=i, t_ns=ts[0], scale="w1", rate_hz=100.0, sample_t_ns=ts,
                                                 force_kg=[1.0] * 10, first_index=10 * i))
        w.write_message(t_key, m.TagRead(seq=0, t_ns=T0 + 5 * 10**7, scale="w1", tag="982000001088420"))
        # A payload that is not what its schema says, and a schema that is not ours.
        w.write(s_key, m.SampleBatch.SCHEMA, b'{"seq": 9, "t_ns": 1}', T0, T0)
        w.write(t_key, m.TagRead.SCHEMA, b"not json", T0, T0)
    events = list(recorded(path))
    kinds = [type(e) for e in events]
    assert kinds == [TagEvent, Samples, Samples]
    assert [int(e.t_ns[0]) for e in events if isinstance(e, Samples)] == [T0, T0 + 10 * 10**7]
