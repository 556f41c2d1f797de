"""walkweigh evaluate (thesis §7.5 protocol) and walkweigh train, through the real command line."""

import json

import pytest

from services.acquire.simulator import CowTruth
from services.cli import main
from services.evaluation import _owner


def _cow(tag, on, off, alone):
    return CowTruth(tag=tag, weight_kg=600.0, t_on_s=on, t_off_s=off, alone_full_s=alone, kind="crowded",
                    sequence=None, speed_m_s=0.5, tag_read_times_s=(on + 1,))


def test_a_weight_belongs_to_the_pass_whose_alone_stretch_it_covers():
    cows = [_cow("a", 0.0, 6.0, ((1.0, 3.0),)), _cow("b", 4.0, 10.0, ((6.0, 8.0),)), _cow("c", 12.0, 15.0, ())]
    assert _owner(cows, 1.5, 2.5) == 0
    assert _owner(cows, 2.8, 6.8) == 1, "the larger overlap with an alone stretch decides"
    assert _owner(cows, 12.5, 13.5) == 2, "never alone: the one cow on the platform then"
    assert _owner(cows, 4.2, 4.8) is None, "two cows on, neither alone: nobody's"
    assert _owner(cows, 10.5, 11.5) is None


def test_evaluate_prints_thesis_tables_and_scores_the_default(capsys):
    assert main(["evaluate", "--groups", "2", "--methods", "cycles,mean", "--seed", "1001"]) == 0
    out = capsys.readouterr().out
    assert "thesis §7.5 protocol: 2 groups of 6 cows x 3 passes" in out
    assert out.count("\nMPE [%]") == 2 and out.count("\nAPE [%]") == 2
    assert "single" in out and "crowded" in out and "fast" in out and "slow" in out
    assert main(["evaluate", "--groups", "2", "--methods", "cycles", "--seed", "1001", "--json"]) == 0
    (s,) = json.loads(capsys.readouterr().out)
    assert s["passes"] == 36
    weighed, weighable = s["weighed_of_weighable"]
    assert weighable > 0 and weighed / weighable > 0.8
    any_weight, n = s["weighed_of_weighable_any"]
    assert n == weighable and weighed <= any_weight <= weighable
    assert s["wrong_cow_weights"] == 0, "a weight was given to a cow it was not taken from"
    assert s["weighed_of_never_alone"][0] == 0, "a cow never alone on the platform got a weight"
    mpe, ape = s["all"]
    assert ape < 1.0 and mpe < 10.0


def test_evaluate_rejects_unknown_methods(capsys):
    assert main(["evaluate", "--methods", "cycles,bogus"]) == 2
    assert "unknown method(s) bogus" in capsys.readouterr().err


def test_sim_at_a_rate_the_simulator_cannot_run_writes_nothing(tmp_path, capsys):
    # 25 Hz: the platform's 15 Hz ringing is above the Nyquist frequency
    assert main(["sim", "--rate", "25", "--out", str(tmp_path / "sim")]) != 0
    assert "Nyquist" in capsys.readouterr().err
    assert not (tmp_path / "sim").exists()


@pytest.mark.parametrize(("item", "message"), [
    ("bogus=1", "no simulator parameter 'bogus'"),
    ("antenna_x_m", "expected NAME=VALUE"),
    ("antenna_x_m=abc", "'abc' is not a number"),
    ("group_size=2.5", "'2.5' is not an integer"),
    ("rate_hz=50", "use --rate"),
    ("p_stop=2", "p_stop must be in [0, 1]"),
])
def test_sim_refuses_a_wrong_parameter_and_writes_nothing(tmp_path, capsys, item, message):
    assert main(["sim", "--set", item, "--out", str(tmp_path / "sim")]) != 0
    assert message in capsys.readouterr().err
    assert not (tmp_path / "sim").exists()


def test_sim_physics_and_parameters_reach_the_files(tmp_path):
    # the physics sweep's variants through the CLI path an outside session takes: the tag
    # read when the front hooves step on comes earlier than with the antenna mid-platform
    def reads(*extra):
        out = tmp_path / "_".join(extra or ("default",)).replace("=", "-")
        assert main(["sim", "--seed", "7", "--cows", "6", *extra, "--out", str(out)]) == 0
        return [float(line.split(",")[0]) for line in (out / "rfid.csv").read_text().splitlines()[1:]], out
    base, out0 = reads()
    early, _ = reads("--set", "antenna_x_m=0.6")
    assert len(early) == len(base) and all(e < b for e, b in zip(early, base, strict=True))
    # alt physics: its 15 kg zero offset shows on the empty platform at the start
    _, out1 = reads("--physics", "alt")
    first = [float(line.split(",")[1]) for line in (out1 / "samples.csv").read_text().splitlines()[1:51]]
    assert 10.0 < sum(first) / len(first) < 20.0
    first0 = [float(line.split(",")[1]) for line in (out0 / "samples.csv").read_text().splitlines()[1:51]]
    assert abs(sum(first0) / len(first0)) < 3.0


def test_train_from_recordings_and_static_weights_then_weigh_with_the_models(tmp_path, capsys):
    sim = tmp_path / "sim"
    assert main(["sim", "--seed", "31", "--cows", "12", "--groups", "2", "--out", str(sim)]) == 0
    rec = tmp_path / "rec.mcap"
    assert main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"),
                 "--out", str(rec)]) == 0
    truth = json.loads((sim / "truth.json").read_text())
    static = tmp_path / "static.csv"
    static.write_text("tag,reference_weight_kg\n" + "".join(f"{c['tag']},{c['weight_kg']:.1f}\n" for c in truth))
    models = tmp_path / "models"
    assert main(["train", str(rec), "--static", str(static), "--out", str(models)]) == 0
    assert (models / "mlp_default.json").is_file() and (models / "fuzzy_trained.json").is_file()
    out = tmp_path / "w.jsonl"
    assert main(["process", str(rec), "--herd", str(sim / "herd.csv"), "--method", "mlp",
                 "--cfg", f"estimate.models_dir={models}", "--out", str(out)]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    true_kg = {c["tag"]: c["weight_kg"] for c in truth}
    weighed = [r for r in rows if r["weight_kg"] is not None and r["tag"] in true_kg]
    # A cow that stood still is averaged plainly (thesis §7.3); every other weight is the MLP's.
    assert weighed and all(r["method"] in ("mlp", "mean") for r in weighed)
    assert sum(r["method"] == "mlp" for r in weighed) > len(weighed) / 2
    errors = sorted(abs(r["weight_kg"] / true_kg[r["tag"]] - 1) for r in weighed)
    assert errors[len(errors) // 2] < 0.03
    shipped = tmp_path / "shipped.jsonl"
    assert main(["process", str(rec), "--herd", str(sim / "herd.csv"), "--method", "mlp", "--out", str(shipped)]) == 0
    assert shipped.read_text() != out.read_text(), "the trained models were not used"


def test_train_with_no_known_cow_is_a_clear_error(tmp_path, capsys):
    sim = tmp_path / "sim"
    main(["sim", "--seed", "32", "--cows", "4", "--out", str(sim)])
    rec = tmp_path / "rec.mcap"
    main(["import-csv", "--samples", str(sim / "samples.csv"), "--rfid", str(sim / "rfid.csv"), "--out", str(rec)])
    static = tmp_path / "static.csv"
    static.write_text("tag,reference_weight_kg\n999000000000001,600\n")
    assert main(["train", str(rec), "--static", str(static), "--out", str(tmp_path / "m")]) == 2
    assert "usable crossings" in capsys.readouterr().err


def test_a_warm_protocol_starts_each_session_from_what_the_ones_before_taught():
    # run_protocol(warm=True), as physics_sweep.py --warm: a scale that weighs all day. With
    # 60 % on the front legs, a new segmenter per session judges a session's first cows by
    # our herd's swing; carried over, the swing of the sessions before.
    import dataclasses

    from services.acquire.simulator import SimParams
    from services.evaluation import run_protocol, score
    from shared.config import Settings

    params = dataclasses.replace(SimParams(), front_share=0.6)
    got = {}
    for warm in (False, True):
        result = run_protocol(1, ["cycles"], Settings(), params, groups=4, warm=warm)
        got[warm] = score(result, "cycles", 4)["weighed_of_weighable_any"]
    assert got[True][1] == got[False][1]  # the same passes
    assert got[True][0] > got[False][0], got
