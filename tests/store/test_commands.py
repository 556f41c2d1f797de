"""cows / export / weighings import through the real command line, on the kfino passes and truth."""

import csv
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from services.cli import main
from services.simtools import reference_herd
from services.store.db import Database
from services.store.pg import TempPostgres
from shared import bus
from shared import messages as m
from tests.store.test_store_service import WEIGHTS, _System

cli = main

from conftest import KFINO, wait_for  # noqa: E402

DAY = 86400
#: Simulator and replay speed of the replay test (see the report on --max).
SPEED = "20"


def _import(data_dir, name, *extra):
    return main(["weighings", "import", str(KFINO / name), "--tag-col", "IDE", "--weight-col", "Poids",
                 "--time-col", "Day", "--data-dir", str(data_dir), *extra])


def _kfino_rows(name):
    with open(KFINO / name, newline="") as f:
        return list(csv.DictReader(f))


def test_kfino_import_is_idempotent_and_shows_progress(tmp_path, capsys):
    assert _import(tmp_path, "lambs.csv") == 0
    out, err = capsys.readouterr()
    assert "1296 of 1296 rows imported" in out and "1296 new weighing(s)" in out
    assert "importing rows: 1296/1296" in err
    assert _import(tmp_path, "lambs.csv") == 0
    assert "0 new weighing(s)" in capsys.readouterr().out


def test_export_has_every_pass_once_with_its_flag(tmp_path, capsys):
    assert _import(tmp_path, "lambs.csv") == 0
    out = tmp_path / "e.csv"
    assert main(["export", "--csv", str(out), "--data-dir", str(tmp_path)]) == 0
    assert "1296 passes" in capsys.readouterr().out
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    src = _kfino_rows("lambs.csv")
    assert Counter((r["tag"], float(r["weight_kg"])) for r in rows) == \
        Counter((r["IDE"], float(r["Poids"])) for r in src)
    assert {r["source"] for r in rows} == {"import"}
    # every 0 kg pass (a failed weighing) is an outlier; most passes are accepted
    zeros = [r for r in rows if float(r["weight_kg"]) == 0.0]
    assert len(zeros) == 205 and all(r["flag"] == "outlier" for r in zeros)
    ok = [r for r in rows if r["flag"] == "ok"]
    assert 0.3 < len(ok) / len(rows) < 1.0
    # the filtered weight of an accepted pass is a lamb's weight, near the pass itself
    for r in ok:
        assert 15 < float(r["smoothed_kg"]) < 70
        assert abs(float(r["weight_kg"]) - float(r["smoothed_kg"])) < 0.2 * float(r["smoothed_kg"])


def test_cows_lists_the_herd_and_one_cow(tmp_path, capsys):
    assert _import(tmp_path, "lambs.csv") == 0
    capsys.readouterr()
    assert main(["cows", "--data-dir", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    tags = sorted({r["IDE"] for r in _kfino_rows("lambs.csv")})
    lines = out.splitlines()[1:]
    assert [line.split()[0] for line in lines] == tags
    assert "filtering cows: 4/4" in err
    assert main(["cows", "--json", "--data-dir", str(tmp_path)]) == 0
    herd = m.decode(m.HerdLatest, capsys.readouterr().out.encode())
    assert [c.tag for c in herd.cows] == tags
    for c in herd.cows:
        assert 20 < c.latest_kg < 70 and c.latest_day.startswith("2021-")
    tag = tags[1]
    assert main(["cows", tag, "--json", "--data-dir", str(tmp_path)]) == 0
    hist = m.decode(m.CowHistory, capsys.readouterr().out.encode())
    assert hist.passes == sum(r["IDE"] == tag for r in _kfino_rows("lambs.csv"))
    assert [d.day for d in hist.days] == sorted({d.day for d in hist.days})
    assert sum(d.passes for d in hist.days) == hist.passes - hist.outliers
    assert hist.latest_kg == hist.days[-1].weight_kg
    assert main(["cows", tag, "--passes", "--data-dir", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert text.count(" outlier ") == hist.outliers
    assert main(["cows", "250000000000000", "--data-dir", str(tmp_path)]) == 1
    assert "no cow 250000000000000" in capsys.readouterr().err


def _truth_csv(path, seed=3):
    """Two cows, 3 passes a day for 20 days: A steady at 600 kg, B losing 1.5 %/day from day 12."""
    rng = np.random.default_rng(seed)
    t0 = 1_765_000_000 - 1_765_000_000 % DAY
    lines = ["cow;when;kg"]
    for day in range(20):
        for k in range(3):
            t = t0 + day * DAY + 6 * 3600 + k * 4 * 3600
            b = 600.0 * (1 - 0.015 * max(0, day - 12))
            lines.append(f"A;{t};{600 + rng.normal(0, 5):.1f}")
            lines.append(f"B;{t};{b + rng.normal(0, 5):.1f}")
        lines.append(f"B;{t0 + day * DAY + 7 * 3600};0")  # a failed pass every day
    path.write_text("\n".join(lines) + "\n")


def test_a_losing_cow_is_alerted_and_a_steady_one_is_not(tmp_path, capsys):
    f = tmp_path / "truth.csv"
    _truth_csv(f)
    assert main(["weighings", "import", str(f), "--tag-col", "cow", "--weight-col", "kg", "--time-col",
                 "when", "--delimiter", ";", "--data-dir", str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["cows", "--data-dir", str(tmp_path)]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[1:]}
    assert "LOSS" in lines["B"] and "LOSS" not in lines["A"]
    assert main(["cows", "--json", "--data-dir", str(tmp_path)]) == 0
    cows = {c.tag: c for c in m.decode(m.HerdLatest, capsys.readouterr().out.encode()).cows}
    assert abs(cows["A"].trend_kg_per_day) < 1.5
    assert -11 < cows["B"].trend_kg_per_day < -7  # 1.5 % of 600 kg = 9 kg/day
    assert cows["A"].alert is None and cows["B"].alert.loss_fraction > 0.05
    assert abs(cows["A"].latest_kg - 600) < 10


def test_import_errors_are_clear(tmp_path, capsys):
    assert main(["weighings", "import", str(KFINO / "lambs.csv"), "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "missing column" in err and "'IDE'" in err
    assert main(["weighings", "import", str(tmp_path / "nope.csv"), "--data-dir", str(tmp_path)]) == 2
    assert "nope.csv" in capsys.readouterr().err


@pytest.fixture(scope="module")
def postgres():
    with TempPostgres() as pg:
        yield pg


def test_the_commands_work_on_postgresql(postgres, tmp_path, capsys):
    url = postgres.fresh_database("commands")
    cfg = ["--cfg", f"store.database={url}"]
    assert _import(tmp_path, "spring1.csv", *cfg) == 0
    assert "203 new weighing(s)" in capsys.readouterr().out
    assert not (tmp_path / "walkweigh.sqlite").exists()
    assert main(["cows", "--json", "--data-dir", str(tmp_path), *cfg]) == 0
    herd = m.decode(m.HerdLatest, capsys.readouterr().out.encode())
    assert [c.tag for c in herd.cows] == ["250016286863027"]
    assert 30 < herd.cows[0].latest_kg < 75
    out = tmp_path / "e.csv"
    assert main(["export", "--csv", str(out), "--data-dir", str(tmp_path), *cfg]) == 0
    assert len(out.read_text().splitlines()) == 204
    json.loads(m.encode(herd))  # the reply is plain JSON


@pytest.fixture
def system(tmp_path, hub_endpoint):
    s = _System(tmp_path, hub_endpoint)
    yield s
    s.close()


def test_replay_gives_the_live_weights(system):
    """A live run, then its recording replayed through fresh services and processed offline."""
    seed, cows = 11, 4
    live, again = system.folder / "live", system.folder / "again"
    for d in (live, again):
        db = Database(d / "walkweigh.sqlite")
        for tag, kg in reference_herd(seed, cows).items():
            db.set_reference(tag, kg)
        db.close()
    weights: list[m.Weight] = []
    sub = bus.subscribe(system.hub, WEIGHTS, m.Weight, lambda k, w: weights.append(w))

    def run(data_dir: Path, source_args: tuple[str, ...]) -> list[tuple]:
        weights.clear()
        for name in ("store", "segment", "estimate"):
            system.start(name, data_dir=data_dir)
        wait_for(system.store_ready, 60, "the store")
        src = system.start(*source_args, data_dir=data_dir)
        assert src.wait(120) == 0, system.log(source_args[0])

        def stored():
            db = Database(data_dir / "walkweigh.sqlite")
            try:
                return db.weighings()
            finally:
                db.close()

        wait_for(lambda: weights and len(stored()) == len(weights) and len(weights) >= cows - 1, 60,
              f"the weights of {data_dir.name}")
        for name in ("estimate", "segment", "store"):
            assert system.stop(name) == 0, system.log(name)
        return [(w.tag, w.t_ns, w.crossing_index, w.status, w.weight_kg) for w in stored()]

    first = run(live, ("acquire", "--source", "sim", "--seed", str(seed), "--cows", str(cows),
                       "--groups", "1", "--speed", SPEED))
    (rec,) = (live / "recordings").glob("*.mcap")
    second = run(again, ("cli", "replay", str(rec), "--speed", SPEED))
    sub.undeclare()
    assert second == first, "replay must give exactly the live weights"
    out = system.folder / "offline.jsonl"
    herd = system.folder / "herd.csv"
    herd.write_text("tag,reference_weight_kg\n" + "".join(
        f"{tag},{kg!r}\n" for tag, kg in reference_herd(seed, cows).items()))
    assert cli(["process", str(rec), "--herd", str(herd), "--out", str(out)]) == 0
    offline = [json.loads(line) for line in out.read_text().splitlines()]
    # `process` prints weights rounded to 0.01 kg (shared.messages.weight_record)
    assert [(r["tag"], r["status"], r["weight_kg"]) for r in offline] == \
        [(t, s, None if kg is None else round(kg, 2)) for t, _, _, s, kg in first]


def test_cows_tag_plot_draws_a_png(tmp_path, capsys):
    from services.cli import main as cli_main

    data = tmp_path / "d"
    assert cli_main(["weighings", "import", str(KFINO / "spring1.csv"), "--tag-col", "IDE", "--weight-col", "Poids",
                     "--time-col", "Day", "--data-dir", str(data)]) == 0
    png = tmp_path / "cow.png"
    assert cli_main(["cows", "250016286863027", "--plot", str(png), "--data-dir", str(data)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert cli_main(["cows", "999999999999999", "--plot", str(png), "--data-dir", str(data)]) == 1
