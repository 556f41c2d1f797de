"""The herd database, run against both engines: a SQLite file and a throwaway PostgreSQL server."""

import itertools
import sqlite3

import pytest

from services.store.db import MIGRATIONS, PG_MIGRATIONS, Database, Weighing, read_herd_csv
from services.store.pg import TempPostgres

_names = itertools.count()


@pytest.fixture(scope="module")
def postgres():
    """One server for the module; each test gets a fresh database on it."""
    with TempPostgres() as pg:
        yield pg


@pytest.fixture(params=["sqlite", "postgresql"])
def target(request, tmp_path):
    """A ``store.database`` value for an empty database of either engine."""
    if request.param == "sqlite":
        return str(tmp_path / "d" / "w.sqlite")
    pg = request.getfixturevalue("postgres")
    return pg.fresh_database(f"t{next(_names)}")


def _w(i, tag="982000000000001", kg=600.0, status="ok", t0=1_700_000_000):
    return Weighing(tag=tag, t_ns=t0 * 10**9 + i * 10**9, scale="w1", crossing_index=i,
                    weight_kg=kg, uncertainty_kg=1.5, method="mean", status=status)


def test_both_engines_have_every_migration():
    assert len(PG_MIGRATIONS) == len(MIGRATIONS)


def test_schema_is_migrated_and_reopened(target):
    db = Database(target)
    assert db.schema_version == len(MIGRATIONS)
    assert db.postgres == target.startswith("postgresql://")
    db.close()
    again = Database(target)
    assert again.schema_version == len(MIGRATIONS)
    again.close()


def test_sqlite_is_in_wal_mode(tmp_path):
    Database(tmp_path / "d" / "w.sqlite").close()
    con = sqlite3.connect(tmp_path / "d" / "w.sqlite")
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"weighings", "cows", "herd_imports"} <= tables
    con.close()


def test_a_weight_received_twice_is_stored_once(target):
    db = Database(target)
    assert db.add_weighings([_w(0), _w(1)]) == 2
    assert db.add_weighings([_w(1), _w(2)]) == 1
    assert db.add_weighings([]) == 0
    assert [w.crossing_index for w in db.weighings()] == [0, 1, 2]
    assert db.count_weighings() == 3


def test_weighings_round_trip_every_field(target):
    db = Database(target)
    w = Weighing(tag=None, t_ns=1_765_000_000_123_456_789, scale="w2", crossing_index=2**40,
                 weight_kg=None, uncertainty_kg=None, method="fuzzy", status="unweighable",
                 crowded=True, recording="w2-20261214.mcap", source="import")
    db.add_weighings([w, _w(5, kg=612.25)])
    assert db.weighings() == [_w(5, kg=612.25), w]
    assert db.weighings(source="import") == [w]
    assert db.weighings(tag="982000000000001", since_ns=_w(5).t_ns) == [_w(5, kg=612.25)]
    assert db.weighings(since_ns=_w(6).t_ns) == [w]


def test_latest_weighings_and_tags(target):
    db = Database(target)
    db.add_weighings([_w(0, kg=600.0), _w(1, kg=605.0), _w(2, kg=None, status="unweighable"),
                      _w(3, tag="982000000000002", kg=700.0)])
    db.set_reference("982000000000009", 500.0)
    latest = db.latest_weighings()
    assert {t: w.weight_kg for t, w in latest.items()} == {"982000000000001": 605.0,
                                                           "982000000000002": 700.0}
    assert db.tags() == ["982000000000001", "982000000000002", "982000000000009"]


def test_reference_weight_prefers_recent_history_over_the_herd_file(target):
    db = Database(target)
    assert db.reference_weight("982000000000001") == (None, "unknown")
    db.set_reference("982000000000001", 640.0)
    assert db.reference_weight("982000000000001") == (640.0, "herd")
    db.set_reference("982000000000001", 645.0)
    assert db.herd_reference("982000000000001") == 645.0
    db.add_weighings([_w(0, kg=600.0), _w(1, kg=610.0), _w(2, kg=900.0), _w(3, kg=None, status="unweighable"),
                      _w(4, kg=1.0, status="low_confidence")])
    assert db.reference_weight("982000000000001") == (610.0, "history")


def test_herd_file(tmp_path, target):
    f = tmp_path / "herd.csv"
    f.write_text("tag,reference_weight_kg\n982000000000001,612.5\n,600\n982000000000002,abc\n"
                 "982000000000003,-4\n982000000000004,nan\n982000000000005,700\n")
    refs, problems = read_herd_csv(f)
    assert refs == {"982000000000001": 612.5, "982000000000005": 700.0}
    assert len(problems) == 4 and problems[0].startswith("row 3")
    db = Database(target)
    assert db.import_herd(f)[0] == 2
    assert db.reference_weight("982000000000005") == (700.0, "herd")
    bad = tmp_path / "bad.csv"
    bad.write_text("cow,kg\n1,2\n")
    with pytest.raises(ValueError, match="lacks column.*tag.*header is cow,kg"):
        read_herd_csv(bad)


def test_a_failed_transaction_stores_nothing(target):
    db = Database(target)
    db.add_weighings([_w(0)])
    broken = Weighing(tag="x", t_ns=None, scale="w1", crossing_index=9, weight_kg=1.0,  # type: ignore[arg-type]
                      uncertainty_kg=None, method="mean", status="ok")
    with pytest.raises(Exception, match="(?i)not.null"):
        db.add_weighings([_w(1), broken])
    assert [w.crossing_index for w in db.weighings()] == [0]
    assert db.add_weighings([_w(1)]) == 1


def test_newer_schema_is_refused(target):
    Database(target).close()
    if target.startswith("postgresql://"):
        import psycopg

        with psycopg.connect(target, autocommit=True) as con:
            con.execute("UPDATE schema_version SET version = %s", (len(MIGRATIONS) + 1,))
    else:
        con = sqlite3.connect(target)
        con.execute(f"PRAGMA user_version={len(MIGRATIONS) + 1}")
        con.commit()
        con.close()
    with pytest.raises(RuntimeError, match="newer than this walkweigh"):
        Database(target)


def test_password_is_not_shown(postgres):
    db = Database(postgres.url)
    assert db.describe() == postgres.url
    db.close()
    secret = postgres.url.replace("walkweigh@", "walkweigh:hunter2@")
    assert "hunter2" not in Database(secret).describe()


def test_the_offline_reference_book_gives_the_stores_reference_after_the_same_weighings(tmp_path):
    """``process`` (ReferenceBook) and the live store share one rule (``reference_of``)."""
    from services.pipeline import ReferenceBook

    tag = "982000000000001"
    db = Database(str(tmp_path / "w.sqlite"))
    db.set_reference(tag, 640.0)
    book = ReferenceBook({tag: 640.0})
    assert book(tag) == db.reference_weight(tag)[0] == 640.0
    assert book("982000000000002") is None
    weighings = [(600.0, "ok"), (None, "unweighable"), (1.0, "low_confidence"), (610.0, "ok"),
                 (900.0, "ok"), (605.0, "ok"), (620.0, "ok"), (615.0, "ok"), (630.0, "ok")]
    seen = []
    for i, (kg, status) in enumerate(weighings):
        w = _w(i, tag=tag, kg=kg, status=status)
        db.add_weighings([w])
        book.record(tag, kg, status)
        seen.append(book(tag))
        assert book(tag) == db.reference_weight(tag)[0], (i, book(tag), db.reference_weight(tag))
    # once weighed, the median of her good weighings (not the herd file's), then of her latest five
    assert seen[:3] == [600.0, 600.0, 600.0] and seen[4] == 610.0 and seen[-1] == 620.0
