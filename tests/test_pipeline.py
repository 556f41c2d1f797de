"""import-csv and process through the real command line, on simulated sessions and bad files."""

import json
import re
import subprocess
import sys

import pytest

from services.cli import main
from shared import messages as m
from shared.recording import read_records


def _sim(tmp_path, seed=5, cows=6):
    out = tmp_path / "sim"
    assert main(["sim", "--seed", str(seed), "--cows", str(cows), "--out", str(out)]) == 0
    return out


def test_import_then_process_weighs_the_herd(tmp_path):
    sim = _sim(tmp_path)
    rec = tmp_path / "rec.mcap"
    assert main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"),
                 "--out", str(rec)]) == 0
    records = list(read_records(rec))
    batches = [r.decode() for r in records if r.schema == m.SampleBatch.SCHEMA]
    n_rows = sum(1 for _ in open(sim / "samples.csv")) - 1
    assert sum(len(b.force_kg) for b in batches) == n_rows
    assert [b.first_index for b in batches] == [100 * i for i in range(len(batches))]
    out = tmp_path / "w.jsonl"
    assert main(["process", str(rec), "--herd", str(sim / "herd.csv"), "--out", str(out)]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert rows, "no crossing found"
    for r in rows:
        assert list(r) == ["tag", "t", "weight_kg", "status", "method", "uncertainty_kg"]
    truth = {c["tag"]: c for c in json.loads((sim / "truth.json").read_text())}
    for r in rows:
        if r["weight_kg"] is not None and r["tag"] in truth:
            assert abs(r["weight_kg"] / truth[r["tag"]]["weight_kg"] - 1) < 0.05


def _rewritten_weighs_as_the_original(tmp_path, sim, rewrite):
    """Weights of ``sim``'s session as simulated and with its samples file rows rewritten
    (``rewrite(t_text, kg_text) -> row``), each through import-csv and process; asserts both
    find the same crossings with the same tags and weigh at least three, within 1 kg."""
    lines = (sim / "samples.csv").read_text().splitlines()
    changed = tmp_path / "changed.csv"
    changed.write_text("t,force_kg\n" + "".join(
        rewrite(t, x) + "\n" for t, x in (line.split(",") for line in lines[1:])))
    got = []
    for name, samples in (("original", sim / "samples.csv"), ("changed", changed)):
        rec, out = tmp_path / f"{name}.mcap", tmp_path / f"{name}.jsonl"
        assert main(["import-csv", "--samples", str(samples), "--rfid", str(sim / "rfid.csv"),
                     "--out", str(rec)]) == 0
        assert main(["process", str(rec), "--herd", str(sim / "herd.csv"), "--out", str(out)]) == 0
        got.append([json.loads(line) for line in out.read_text().splitlines()])
    assert [r["tag"] for r in got[1]] == [r["tag"] for r in got[0]]
    weighed = [(a, b) for a, b in zip(*got, strict=True) if a["weight_kg"]]
    assert len(weighed) >= 3
    for a, b in weighed:
        assert b["weight_kg"] == pytest.approx(a["weight_kg"], abs=1.0)


def test_times_coarser_than_the_sample_rate_are_spread_and_weigh_as_the_exact_ones(tmp_path, capsys):
    # a 200 Hz session whose times are printed to 0.01 s: every other time repeats. Each repeat
    # was a gap to the segmenter, and not one crossing was found.
    sim = tmp_path / "sim"
    assert main(["sim", "--seed", "3", "--cows", "5", "--rate", "200", "--out", str(sim)]) == 0
    _rewritten_weighs_as_the_original(tmp_path, sim, lambda t, x: f"{float(t):.2f},{x}")
    assert "sample time(s) repeated the one before" in capsys.readouterr().err


@pytest.mark.parametrize("offset_kg", [-60.0, 40.0, 150.0, 600.0])
def test_a_zero_offset_from_the_start_weighs_as_without(tmp_path, offset_kg):
    # an indicator not zeroed (dirt on the platform, a tare off, the platform's dead weight):
    # the zero starts at the steady level the recording begins with and the tracking follows
    # the empty platform, so the weights are those of the zeroed signal. Above 50 kg (the
    # empty threshold) the platform looked occupied from the start, and nothing was weighed.
    sim = _sim(tmp_path, seed=5, cows=8)
    _rewritten_weighs_as_the_original(tmp_path, sim, lambda t, x: f"{t},{float(x) + offset_kg:.3f}")


def test_repeated_times_are_spread_to_the_next_time_and_a_gap_stays_a_gap():
    import numpy as np

    from services.pipeline import spread_repeated_times

    t = np.array([0, 10, 10, 20, 20, 30, 5000, 5000, 5010])
    out, moved = spread_repeated_times(t)
    assert moved == 3 and np.all(np.diff(out) > 0)
    assert out.tolist()[:6] == [0, 10, 15, 20, 25, 30]
    assert out[6] == 5000 and out[7] - out[6] < 20  # spread by a sample period, not into the gap
    same, moved = spread_repeated_times(np.arange(0, 50, 10))
    assert moved == 0 and same.tolist() == list(range(0, 50, 10))


def test_process_gives_the_same_weights_twice_and_on_stdout(tmp_path):
    sim = _sim(tmp_path, seed=8, cows=4)
    rec = tmp_path / "rec.mcap"
    main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"),
          "--out", str(rec)])
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    main(["process", str(rec), "--out", str(a)])
    main(["process", str(rec), "--out", str(b)])
    assert a.read_text() == b.read_text()
    cp = subprocess.run([sys.executable, "-m", "services.cli", "process", str(rec)],
                        capture_output=True, text=True, timeout=120)
    assert cp.returncode == 0 and cp.stdout == a.read_text()


def test_process_gives_the_same_output_on_json_and_protobuf_samples(tmp_path):
    """Recordings made before the protobuf form (samples as JSON) weigh exactly as new ones."""
    from shared.recording import McapWriter

    sim = _sim(tmp_path, seed=11, cows=5)
    lines = (sim / "samples.csv").read_text().splitlines()
    for i in range(7, len(lines), 997):  # some invalid samples: NaN in one form, null in the other
        lines[i] = lines[i].split(",")[0] + ",nan"
    (sim / "samples.csv").write_text("\n".join(lines) + "\n")
    new, old = tmp_path / "pb.mcap", tmp_path / "json.mcap"
    assert main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"),
                 "--out", str(new)]) == 0
    records = list(read_records(new))
    assert {r.message_encoding for r in records if r.schema == m.SampleBatch.SCHEMA} == {"protobuf"}
    assert any(x is None for r in records if r.schema == m.SampleBatch.SCHEMA for x in r.decode().force_kg)
    with McapWriter(old) as w:
        for r in records:
            w.write(r.topic, r.schema, m.encode(r.decode()), r.log_time_ns, r.publish_time_ns)
    assert {r.message_encoding for r in read_records(old)} == {"json"}
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    assert main(["process", str(new), "--herd", str(sim / "herd.csv"), "--out", str(a)]) == 0
    assert main(["process", str(old), "--herd", str(sim / "herd.csv"), "--out", str(b)]) == 0
    assert a.read_text() and a.read_text() == b.read_text()


def _herd(path):
    return {line.split(",")[0]: float(line.split(",")[1]) for line in path.read_text().splitlines()[1:]}


def _fed_batch_by_batch(rec, herd, learned_state=None):
    """The crossings of a recording through the core as the live service feeds it: batch by batch."""
    import numpy as np

    from services.segment.stream import SegmentStream
    from shared.config import Settings
    from shared.recording import raw_inputs

    s = Settings().segment
    live = SegmentStream(s.min_alone_s, s.long_crossing_s, herd.get, learned_state=learned_state)
    found = []
    for msg in raw_inputs(rec):
        if isinstance(msg, m.SampleBatch):
            found += live.samples(np.asarray(msg.sample_t_ns, np.int64), np.asarray(msg.force_kg, float),
                                  m.batch_rate_hz(msg))
        else:
            found += live.tag(msg.t_ns, msg.tag)
    return found + live.flush(), live


def test_process_gives_exactly_the_crossings_of_the_live_segmenter_fed_batch_by_batch(tmp_path):
    """``process`` feeds the segmenter large chunks; the live service feeds it one batch at a time."""
    import dataclasses

    import numpy as np

    from services.pipeline import process_file
    from shared.config import Settings

    sim = _sim(tmp_path, seed=9, cows=8)
    rec = tmp_path / "rec.mcap"
    main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"),
          "--out", str(rec)])
    herd = _herd(sim / "herd.csv")
    offline = process_file(rec, Settings(), herd, None)
    found, _ = _fed_batch_by_batch(rec, herd)
    assert len(found) >= 6 and sum(len(c.samples_kg) > 0 for c in found) >= 4
    assert len(offline) == len(found)
    for a, b in zip((r.crossing for r in offline), found, strict=True):
        for f in dataclasses.fields(a):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if isinstance(va, np.ndarray):
                assert np.array_equal(va, vb), f.name
            else:
                assert va == vb, f.name


@pytest.mark.parametrize("header", ["time,force\n", "t,force_kg,extra\n", "\n"])
def test_wrong_sample_header_is_a_clear_error(tmp_path, capsys, header):
    s = tmp_path / "s.csv"
    s.write_text(header + "1,2\n")
    assert main(["import-csv", "--samples", str(s), "--out", str(tmp_path / "o.mcap")]) == 2
    err = capsys.readouterr().err
    assert "expected exactly 't,force_kg'" in err


def test_bad_rows_are_counted_not_fatal(tmp_path, capsys):
    s = tmp_path / "s.csv"
    s.write_text("t,force_kg\n1700000000.00,1\n1700000000.01,nan\nabc,1\n1700000000.005,3\n"
                 "1700000000.02,inf\n1700000000.03,4\n")
    r = tmp_path / "r.csv"
    r.write_text("t,tag\n1700000000.01,982000001088420\n1700000000.02,\nx,982\n"
                 "1700000000.03,000000000000000\n1700000000.04,0.0\n1700000000.05,NULL\n")
    out = tmp_path / "o.mcap"
    assert main(["import-csv", "--samples", str(s), "--rfid", str(r), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "time goes backwards" in err and "unparsable row" in err
    assert "rejected 4 row(s): empty tag (none, null or zero" in err  # an RFID log's "no tag"
    batches = [x.decode() for x in read_records(out) if x.schema == m.SampleBatch.SCHEMA]
    forces = [f for b in batches for f in b.force_kg]
    assert forces == [1.0, None, None, 4.0]
    tags = [x.decode().tag for x in read_records(out) if x.schema == m.TagRead.SCHEMA]
    assert tags == ["982000001088420"]


def test_process_of_missing_or_garbage_file(tmp_path, capsys):
    assert main(["process", str(tmp_path / "none.mcap")]) == 2
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"garbage" * 10)
    assert main(["process", str(bad)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_process_command_imports_neither_the_viewer_nor_scipy_signal(tmp_path):
    """Start-up is part of a day's process time: rerun and scipy.signal cost a second of it."""
    sim = _sim(tmp_path, seed=8, cows=2)
    rec = tmp_path / "rec.mcap"
    main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"),
          "--out", str(rec)])
    code = ("import sys; from services.cli import main; "
            f"rc = main(['process', {str(rec)!r}, '--out', {str(tmp_path / 'w.jsonl')!r}]); "
            "print(rc, sorted(m for m in ('rerun', 'scipy.signal', 'scipy.integrate') "
            "if m in sys.modules))")
    cp = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert cp.stdout.split("\n")[0] == "0 []", cp.stdout + cp.stderr
    assert (tmp_path / "w.jsonl").read_text()


def test_process_without_a_herd_file_weighs_crowded_passes_with_her_earlier_weighings(tmp_path):
    """As the store live, a cow's reference is her latest good weighings, else the herd file.

    Three milkings of eight cows and no herd file: a crowded pass needs a reference, so before
    the ``ReferenceBook`` every crowded pass was refused ("no reference weight"); now one in a
    later milking is weighed once she has been weighed alone.
    """
    from services.pipeline import process_file
    from shared.config import Settings

    out = tmp_path / "sim"
    assert main(["sim", "--seed", "3", "--cows", "8", "--groups", "3", "--out", str(out)]) == 0
    rec = tmp_path / "rec.mcap"
    assert main(["import-csv", "--samples", str(out / "samples.csv"), "--rfid", str(out / "rfid.csv"),
                 "--out", str(rec)]) == 0
    truth = {c["tag"]: c["weight_kg"] for c in json.loads((out / "truth.json").read_text())}
    results = process_file(rec, Settings(), {}, None)
    weighed_before: set[str] = set()
    with_reference = 0
    for r in results:
        c = r.crossing
        if c.tag in weighed_before:
            assert not c.reason.startswith("no reference weight"), c.reason
        if r.weight_kg is not None and c.tag is not None:
            assert abs(r.weight_kg / truth[c.tag] - 1) < 0.03, (c.tag, r.weight_kg, truth[c.tag])
            with_reference += not c.reason.startswith("no reference weight")
            if r.status == "ok":
                weighed_before.add(c.tag)
    assert with_reference >= 3, "no pass was weighed with a reference learned from the recording"


@pytest.mark.parametrize("extra, where", [([], "after her step-on"),
                                          (["--set", "antenna_x_m=0.6"], "as the cow steps on")])
def test_process_tells_what_the_segmenter_learned_of_the_scale(tmp_path, capsys, extra, where):
    # The technician sees where the antenna was found to read and the one-plateau
    # tolerances in force at the end, learned from the recording itself.
    sim = tmp_path / "sim"
    assert main(["sim", "--seed", "5", "--cows", "12", "--out", str(sim), *extra]) == 0
    rec = tmp_path / "rec.mcap"
    assert main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"),
                 "--out", str(rec)]) == 0
    capsys.readouterr()
    assert main(["process", str(rec), "--herd", str(sim / "herd.csv"), "--out",
                 str(tmp_path / "w.jsonl")]) == 0
    err = capsys.readouterr().err
    (line,) = [x for x in err.splitlines() if x.startswith("segmenter learned: ")]
    assert f"antenna reads {where} (phase " in line, line
    assert re.search(r"one-plateau tolerances \d+\.\d% \(halves\) / \d+\.\d% \(flatness\) "
                     r"from [1-9]\d* lone pass\(es\) and episode leader", line), line


def _recording(tmp_path, seed, cows, *sim_args):
    """A simulated session imported as a recording, and its HERD.csv."""
    sim = tmp_path / f"sim{seed}"
    assert main(["sim", "--seed", str(seed), "--cows", str(cows), "--out", str(sim), *sim_args]) == 0
    rec = tmp_path / f"rec{seed}.mcap"
    assert main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"),
                 "--out", str(rec)]) == 0
    return rec, sim / "herd.csv"


def test_process_starts_from_what_a_segmenter_learned_and_keeps_what_it_learns(tmp_path, capsys):
    # --learned-to keeps the state at the end; --learned-from starts from such a file (or the
    # segment service's): the crossings are exactly those of the core started from it.
    from services.segment.stream import read_learned_file

    fs = ["--set", "front_share=0.6"]
    first, herd1 = _recording(tmp_path, 5, 12, *fs)
    second, herd2 = _recording(tmp_path, 9, 8, *fs)
    kept, kept2 = tmp_path / "learned.json", tmp_path / "after.json"
    assert main(["process", str(first), "--herd", str(herd1), "--out", str(tmp_path / "1.jsonl"),
                 "--learned-to", str(kept)]) == 0
    state = read_learned_file(kept)
    assert state is not None and state["read_phases"] and state["lone_swing"]
    capsys.readouterr()

    def leaders(err: str) -> int:
        (line,) = [x for x in err.splitlines() if x.startswith("segmenter learned: ")]
        return int(re.search(r"from (\d+) episode leader", line).group(1))

    assert main(["process", str(second), "--herd", str(herd2), "--out", str(tmp_path / "cold.jsonl")]) == 0
    cold = leaders(capsys.readouterr().err)
    out = tmp_path / "warm.jsonl"
    assert main(["process", str(second), "--herd", str(herd2), "--out", str(out),
                 "--learned-from", str(kept), "--learned-to", str(kept2)]) == 0
    warm = leaders(capsys.readouterr().err)
    assert warm == min(25, cold + len(state["read_phases"])) > cold
    after = read_learned_file(kept2)

    found, live = _fed_batch_by_batch(second, _herd(herd2), learned_state=state)
    printed = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(found) == len(printed) >= 6
    assert [round(c.t_off_ns / 1e9, 6) for c in found] == [round(p["t"], 6) for p in printed]
    assert [c.tag for c in found] == [p["tag"] for p in printed]
    assert live.learned_state() == after


@pytest.mark.parametrize("content, message", [(None, "does not exist"),
                                              ("{not json", "not a segmenter learned-state file"),
                                              ('{"version": 1, "read_phases": [7]}',
                                               "read_phases holds 7")])
def test_process_refuses_a_learned_state_it_cannot_read(tmp_path, capsys, content, message):
    rec, herd = _recording(tmp_path, 5, 4)
    bad = tmp_path / "learned.json"
    if content is not None:
        bad.write_text(content)
    assert main(["process", str(rec), "--herd", str(herd), "--learned-from", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "walkweigh process: " in err and message in err and str(bad) in err, err
