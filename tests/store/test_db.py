import sqlite3

import pytest

from services.store.db import MIGRATIONS, Database, Weighing, read_herd_csv


def _w(i, tag="982000000000001", kg=600.0, status="ok"):
    return Weighing(tag=tag, t_ns=1_700_000_000 * 10**9 + i * 10**9, scale="w1", crossing_index=i,
                    weight_kg=kg, uncertainty_kg=1.5, method="mean", status=status)


def test_schema_is_migrated_and_wal(tmp_path):
    db = Database(tmp_path / "d" / "w.sqlite")
    assert db.schema_version == len(MIGRATIONS)
    db.close()
    con = sqlite3.connect(tmp_path / "d" / "w.sqlite")
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"weighings", "cows", "herd_imports"} <= tables
    con.close()
    assert Database(tmp_path / "d" / "w.sqlite").schema_version == len(MIGRATIONS)


def test_a_weight_received_twice_is_stored_once(tmp_path):
    db = Database(tmp_path / "w.sqlite")
    assert db.add_weighings([_w(0), _w(1)]) == 2
    assert db.add_weighings([_w(1), _w(2)]) == 1
    assert [w.crossing_index for w in db.weighings()] == [0, 1, 2]


def test_reference_weight_prefers_recent_history_over_the_herd_file(tmp_path):
    db = Database(tmp_path / "w.sqlite")
    assert db.reference_weight("982000000000001") == (None, "unknown")
    db.set_reference("982000000000001", 640.0)
    assert db.reference_weight("982000000000001") == (640.0, "herd")
    db.add_weighings([_w(0, kg=600.0), _w(1, kg=610.0), _w(2, kg=900.0), _w(3, kg=None, status="unweighable"),
                      _w(4, kg=1.0, status="low_confidence")])
    assert db.reference_weight("982000000000001") == (610.0, "history")


def test_herd_file(tmp_path):
    f = tmp_path / "herd.csv"
    f.write_text("tag,reference_weight_kg\n982000000000001,612.5\n,600\n982000000000002,abc\n"
                 "982000000000003,-4\n982000000000004,nan\n982000000000005,700\n")
    refs, problems = read_herd_csv(f)
    assert refs == {"982000000000001": 612.5, "982000000000005": 700.0}
    assert len(problems) == 4 and problems[0].startswith("row 3")
    db = Database(tmp_path / "w.sqlite")
    assert db.import_herd(f)[0] == 2
    assert db.reference_weight("982000000000005") == (700.0, "herd")
    bad = tmp_path / "bad.csv"
    bad.write_text("cow,kg\n1,2\n")
    with pytest.raises(ValueError, match="lacks column.*tag.*header is cow,kg"):
        read_herd_csv(bad)


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "w.sqlite"
    Database(path).close()
    con = sqlite3.connect(path)
    con.execute(f"PRAGMA user_version={len(MIGRATIONS) + 1}")
    con.commit()
    con.close()
    with pytest.raises(RuntimeError, match="newer than this walkweigh"):
        Database(path)
