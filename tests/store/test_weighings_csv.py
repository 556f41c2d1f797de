import csv
import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from conftest import KFINO  # noqa: E402

from services.store.weighings_csv import MAX_REASONS, PassRecord, group_by_tag, read_weighings_csv

KFINO_COLS = dict(tag_col="IDE", weight_col="Poids", time_col="Day")


def _write(tmp_path: Path, text: str, name: str = "w.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize(
    "name, n_rows, n_tags",
    [("spring1", 203, 1), ("merinos1", 397, 1), ("merinos2", 345, 1), ("lambs", 1296, 4)],
)
def test_kfino_files_import_completely_and_match_the_raw_rows(name, n_rows, n_tags):
    path = KFINO / f"{name}.csv"
    records, report = read_weighings_csv(path, **KFINO_COLS)
    assert report.n_rows == n_rows == report.n_imported == len(records)
    assert report.n_rejected == 0 and report.rejections == ()
    assert len({r.tag for r in records}) == n_tags
    # Independent oracle: the csv module and datetime, row by row.
    with open(path, newline="") as fh:
        raw = list(csv.DictReader(fh))
    for rec, row in zip(records, raw, strict=True):
        assert rec.tag == row["IDE"]
        assert rec.weight_kg == float(row["Poids"])
        when = dt.datetime.strptime(row["Day"], "%Y-%m-%d %H:%M:%S").replace(tzinfo=dt.UTC)
        assert rec.t_ns == int(when.timestamp()) * 1_000_000_000
    assert [r.source_row for r in records] == list(range(2, n_rows + 2))
    # The zeros are real failed passes: kept, not rejected.
    assert sum(r.weight_kg == 0.0 for r in records) == sum(float(r["Poids"]) == 0 for r in raw)


def test_kfino_first_pass_known_values():
    records, _ = read_weighings_csv(KFINO / "lambs.csv", **KFINO_COLS)
    assert records[0] == PassRecord("250017033503030", 1611837360 * 10**9, 53.0, 2)


def test_epoch_seconds_keep_nanoseconds_and_iso_offsets(tmp_path):
    p = _write(
        tmp_path,
        "tag,weight_kg,t\n"
        "A,612.5,1700000000.123456789\n"
        "B,598,2023-11-14T22:13:20Z\n"
        "C,601,2023-11-14 23:13:20+01:00\n"
        "D,600,2023-11-14 22:13:20\n",
    )
    records, report = read_weighings_csv(p)
    assert report.n_imported == 4
    assert records[0].t_ns == 1_700_000_000_123_456_789
    # Z, an explicit +01:00 and a naive time (taken as UTC) name the same instant.
    assert records[1].t_ns == records[2].t_ns == records[3].t_ns == 1_700_000_000 * 10**9
    assert records[0].weight_kg == 612.5


def test_explicit_time_format(tmp_path):
    p = _write(tmp_path, "tag,weight_kg,t\nA,600,14/11/2023 22:13\nB,600,2023-11-14 22:13:00\n")
    records, report = read_weighings_csv(p, time_format="%d/%m/%Y %H:%M")
    assert [r.tag for r in records] == ["A"]
    assert records[0].t_ns == 1_699_999_980 * 10**9
    assert report.n_rejected == 1 and report.rejections[0].row == 3
    assert "does not match format" in report.rejections[0].reason


def test_missing_headers_name_missing_and_present_columns(tmp_path):
    p = _write(tmp_path, "animal,weight_kg,when\nA,600,1\n")
    with pytest.raises(ValueError) as info:
        read_weighings_csv(p)
    msg = str(info.value)
    assert "'tag'" in msg and "'t'" in msg and "missing" in msg
    assert "'animal'" in msg and "'when'" in msg
    assert "'weight_kg'" not in msg.split(";")[0]


def test_empty_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="empty file"):
        read_weighings_csv(_write(tmp_path, ""))


def test_bad_rows_are_counted_with_row_numbers_never_raised(tmp_path):
    p = _write(
        tmp_path,
        "\ufeff tag , weight_kg ,t,extra\n"  # BOM and padded header names
        "A,600,1700000000,x\n"  # row 2 ok
        ",600,1700000001,x\n"  # row 3 empty tag
        "B,heavy,1700000002,x\n"  # row 4 weight not a number
        "C,nan,1700000003,x\n"  # row 5 NaN weight
        "D,601,yesterday,x\n"  # row 6 time unparsable
        "\n"  # row 7 blank: skipped, not counted
        "E,0,1700000004,x\n"  # row 8 zero weight: kept (a real failed pass)
        "F,inf,1700000005\n"  # row 9 infinite weight
        "G\n"  # row 10 too short
        "NEWCOW,655.5,1700000006,x\n",  # row 11 unknown tag: fine
    )
    records, report = read_weighings_csv(p)
    assert [r.tag for r in records] == ["A", "E", "NEWCOW"]
    assert [r.source_row for r in records] == [2, 8, 11]
    assert report.n_rows == 9 and report.n_imported == 3 and report.n_rejected == 6
    assert [r.row for r in report.rejections] == [3, 4, 5, 6, 9, 10]
    reasons = [r.reason for r in report.rejections]
    assert reasons[0] == "empty tag"
    assert "not a number" in reasons[1]
    assert "not finite" in reasons[2] and "not finite" in reasons[4]
    assert "neither seconds since the epoch nor an ISO date-time" in reasons[3]
    assert "field" in reasons[5]
    assert "6 rejected" in report.summary() and "row 3: empty tag" in report.summary()


def test_rejection_reasons_are_capped_but_counts_are_complete(tmp_path):
    lines = ["tag,weight_kg,t"] + [f"A,bad{i},1" for i in range(MAX_REASONS + 15)] + ["A,1,1"]
    records, report = read_weighings_csv(_write(tmp_path, "\n".join(lines) + "\n"))
    assert len(records) == 1
    assert report.n_rejected == MAX_REASONS + 15
    assert len(report.rejections) == MAX_REASONS
    assert report.rejections[-1].row == MAX_REASONS + 1


def test_custom_delimiter_and_quoted_multiline_field_counts_as_one_row(tmp_path):
    p = _write(tmp_path, 'tag;weight_kg;t;note\nA;600;1;"two\nlines"\nB;601;2;x\n')
    records, report = read_weighings_csv(p, delimiter=";")
    assert [(r.tag, r.source_row) for r in records] == [("A", 2), ("B", 3)]
    assert report.n_rejected == 0


def test_group_by_tag_gives_per_animal_arrays():
    records, _ = read_weighings_csv(KFINO / "lambs.csv", **KFINO_COLS)
    groups = group_by_tag(records)
    assert list(groups) == ["250017033503030", "250017033503074", "250017033503092", "250017033503096"]
    assert [g[0].size for g in groups.values()] == [101, 416, 213, 566]
    t, w = groups["250017033503030"]
    assert t[0] == 1611837360.0 and w[0] == 53.0
    assert t.dtype == np.float64 and np.all(np.diff(t) >= 0)
    assert group_by_tag([]) == {}
