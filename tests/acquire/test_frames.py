import math
import random
import tomllib
from datetime import UTC, datetime, timedelta, timezone

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.acquire.calibration import (
    Calibration,
    calibrate_span,
    calibrate_zero,
    load_calibration,
    save_calibration,
)
from services.acquire.frames import (
    FORMATS,
    MAX_ABS_KG,
    RESOLUTION_KG,
    UNIT_TO_KG,
    LineSplitter,
    Reading,
    ToledoParser,
    format_frame,
    make_parser,
    toledo_checksum,
)


def feed_all(parser, data, splits=None):
    if splits is None:
        return parser.feed(data)
    out = []
    prev = 0
    for cut in sorted(splits) + [len(data)]:
        out += parser.feed(data[prev:cut])
        prev = cut
    return out


# ---------------------------------------------------------------- line


def test_line_kg_and_units():
    p = make_parser("line")
    out = p.feed(b"12.5\r\n-3\n  0.25 kg\r1000 g\n2 lb\r\n0.5t\n")
    assert [r.weight_kg for r in out] == pytest.approx([12.5, -3.0, 0.25, 1.0, 0.90718474, 500.0])
    assert all(r.stable and not r.overload and not r.net for r in out)
    assert p.frames_ok == 6 and p.n_rejected == 0


def test_line_rejects_are_counted_by_reason():
    p = make_parser("line")
    out = p.feed(b"abc\n12.5 furlong\n1e5\nnan\n7\n")
    assert [r.weight_kg for r in out] == [7.0]
    assert p.rejects == {"not_a_number": 3, "unknown_unit": 1}


def test_implausible_numbers_are_rejected_not_published():
    p = make_parser("line")
    assert p.feed(b"1" * 60 + b"\n" + b"-2000000\n999999.5\n") == [
        Reading(999999.5, True, False, False)
    ]
    assert p.rejects == {"implausible": 2}
    q = make_parser("line", (0.0, 1.0))
    assert q.feed(b"9" * 50 + b"\n") == [] and q.rejects == {"implausible": 1}


def test_line_counts_with_calibration_tuple_and_object():
    class Cal:
        offset_counts = 1000.0
        kg_per_count = 0.02

    for cal in [(1000.0, 0.02), Cal()]:
        p = make_parser("line", cal)
        out = p.feed(b"1000\r\n6000\r\n-1000\r\n12.5\r\n")
        assert [r.raw_counts for r in out] == [1000, 6000, -1000]
        assert [r.weight_kg for r in out] == pytest.approx([0.0, 100.0, -40.0])
        assert p.rejects == {"not_counts": 1}


def test_line_bad_calibration_and_calibration_on_other_format():
    with pytest.raises(ValueError, match="kg_per_count"):
        make_parser("line", (0.0, 0.0))
    with pytest.raises(ValueError, match="raw counts"):
        make_parser("ad", (0.0, 1.0))
    with pytest.raises(ValueError, match="unknown scale format"):
        make_parser("nope")


def test_line_overlong_is_dropped_whole():
    p = make_parser("line")
    out = p.feed(b"1" * 200 + b"5\n42\n")
    assert [r.weight_kg for r in out] == [42.0]
    assert p.rejects == {"overlong": 1}
    assert p.discarded_bytes == 201


def test_line_splitter_cr_lf_split_across_chunks():
    s = LineSplitter()
    assert s.feed(b"ab\r") == [b"ab"]
    assert s.feed(b"\ncd") == []
    assert s.feed(b"\r\n") == [b"cd"]
    with pytest.raises(ValueError, match="max_len"):
        LineSplitter(0)


# ---------------------------------------------------------------- A&D


def test_ad_byte_exact():
    p = make_parser("ad")
    out = p.feed(
        b"ST,GS,+0012.34kg\r\n"
        b"US,NT,-0001.50kg\r\n"
        b"ST,GS,+0027.22lb\r\n"
        b"ST,GS,+1234.5  g\r\n"
        b"OL,GS,+99999.E+19\r\n"
        b"ST,+0100.00kg\r\n"
    )
    assert out[0] == Reading(12.34, True, False, False)
    assert out[1] == Reading(-1.5, False, False, True)
    assert out[2].weight_kg == pytest.approx(27.22 * 0.45359237)
    assert out[3].weight_kg == pytest.approx(1.2345)
    assert out[4].overload and math.isnan(out[4].weight_kg) and not out[4].stable
    assert out[5] == Reading(100.0, True, False, False)
    assert p.n_rejected == 0


def test_ad_rejects():
    p = make_parser("ad")
    out = p.feed(
        b"ST,TR,+0010.00kg\r\n"  # tare display, not a live weight
        b"QT,+0000012PC\r\n"  # counting mode
        b"ST,GS,+99999.E+19\r\n"  # overload marker without OL header
        b"ST,GS,+0012.34furlong\r\n"
        b"XX,GS,+0012.34kg\r\n"
        b"ST,GS,+0012.34kg\r\n"
    )
    assert out == [Reading(12.34, True, False, False)]
    assert p.rejects["tare_frame"] == 1
    assert p.rejects["count_mode"] == 1
    assert p.rejects["not_a_number"] == 1
    assert p.n_rejected == 5


# ---------------------------------------------------------------- SMA


def test_sma_byte_exact():
    p = make_parser("sma")
    frames = (
        b"\n 1G      12.345kg \r"
        b"\nZ1G       0.000kg \r"
        b"\n 1NM   -512.300kg \r"
        b"\n 1G     100.000lb \r"
        b"\nO1G  ----------kg \r"
        b"\nU1G     -99.000kg \r"
    )
    out = p.feed(frames)
    assert out[0] == Reading(12.345, True, False, False)
    assert out[1] == Reading(0.0, True, False, False)
    assert out[2] == Reading(-512.3, False, False, True)
    assert out[3].weight_kg == pytest.approx(45.359237)
    assert out[4].overload and math.isnan(out[4].weight_kg)
    assert out[5].overload and out[5].weight_kg == -99.0
    assert p.n_rejected == 0


def test_sma_rejects_error_status_tare_and_bad_length():
    p = make_parser("sma")
    out = p.feed(
        b"\nE1G      12.345kg \r"
        b"\n 1T      12.345kg \r"
        b"\n 1G     12.345kg \r"  # one weight character short
        b"\n 1G      12.345kg \r"
    )
    assert out == [Reading(12.345, True, False, False)]
    assert p.rejects["error_status"] == 1
    assert p.rejects["tare_frame"] == 1
    assert p.rejects["bad_length"] >= 1


# ---------------------------------------------------------------- Toledo


def toledo(swa, swb, swc, weight, tare, cks=True):
    body = bytes([2, swa, swb, swc]) + weight + tare + b"\r"
    return body + (bytes([toledo_checksum(body)]) if cks else b"")


def test_toledo_checksum_definition():
    body = b"\x02401012345000000\r"
    c = toledo_checksum(body)
    assert (sum(body) + c) & 0x7F == 0
    assert 0 <= c < 128


def test_toledo_byte_exact_decimal_point_sign_units_flags():
    # SWA 0x34: bit5, increment x2 (bits 3-4 = 10), decimal code 100 -> XXXX.XX
    # SWB 0x30: bit5, kg; 0x33: net and negative; 0x38: motion, lb (bit 4 clear); 0x34: range
    p = ToledoParser(checksum=True)
    data = (
        toledo(0x34, 0x30, 0x20, b"012345", b"000000")
        + toledo(0x34, 0x33, 0x20, b"000150", b"001000")
        + toledo(0x32, 0x28, 0x20, b"000220", b"000000")  # decimal code 010: integer, lb
        + toledo(0x28, 0x30, 0x20, b"000045", b"000000")  # code 000: x100
        + toledo(0x34, 0x34, 0x20, b"999999", b"000000")
    )
    out = p.feed(data)
    assert out[0] == Reading(123.45, True, False, False, tare_kg=0.0)
    assert out[1].weight_kg == pytest.approx(-1.5) and out[1].net and out[1].tare_kg == 10.0
    assert out[2].weight_kg == pytest.approx(220 * 0.45359237) and not out[2].stable
    assert out[3].weight_kg == 4500.0
    assert out[4].overload
    assert p.n_rejected == 0


def test_toledo_without_checksum_and_learning():
    frames = [
        toledo(0x34, 0x30, 0x20, f"{i:06d}".encode(), b"000000", cks=False) for i in (1, 2, 3)
    ]
    # Learning needs the byte after the first CR; once learned, frames complete at their CR.
    lone = ToledoParser()
    assert lone.feed(frames[0]) == [] and lone.checksum is None
    for mode, expected in ((False, [0.01, 0.02, 0.03, 0.01]), (None, [0.01, 0.02, 0.03, 0.01])):
        p = ToledoParser(checksum=mode)
        out = p.feed(b"".join(frames) + frames[0])
        assert [r.weight_kg for r in out] == pytest.approx(expected)
        assert p.n_rejected == 0
    assert p.checksum is False  # learned
    p = ToledoParser()
    frames = [toledo(0x34, 0x30, 0x20, f"{i:06d}".encode(), b"000000") for i in (1, 2, 3)]
    assert len(p.feed(b"".join(frames))) == 3 and p.checksum is True


def test_toledo_bad_checksum_and_parity_bit_and_resync():
    good = toledo(0x34, 0x30, 0x20, b"012345", b"000000")
    bad = bytearray(good)
    bad[-1] ^= 0x01
    p = ToledoParser(checksum=True)
    # noise with a spurious STX before a good frame; the bad-checksum frame is counted
    out = p.feed(b"\x99\x02zz" + bytes(bad) + good)
    assert [r.weight_kg for r in out] == [123.45]
    assert p.rejects["bad_checksum"] == 1
    assert p.discarded_bytes > 0
    # 7E1 indicator read as 8N1: bit 7 of status bytes set by parity is ignored
    odd = bytearray(good)
    odd[1] |= 0x80
    odd[-1] = toledo_checksum(bytes(odd[:-1]))
    assert ToledoParser(checksum=True).feed(bytes(odd))[0].weight_kg == 123.45


def test_toledo_bad_status_bits():
    p = ToledoParser(checksum=True)
    assert p.feed(toledo(0x14, 0x30, 0x20, b"012345", b"000000")) == []  # bit 5 clear
    assert p.feed(toledo(0x24, 0x30, 0x20, b"012345", b"000000")) == []  # increment 00
    assert p.feed(toledo(0x34, 0x30, 0x20, b"01a345", b"000000")) == []
    assert p.rejects == {"bad_status": 2, "not_a_number": 1}


# ---------------------------------------------------------------- Rinstrum


def test_rinstrum_byte_exact():
    p = make_parser("rinstrum")
    out = p.feed(
        b"\x02 0012.34G\x03"
        b"\x02-   1.50N\x03"
        b"\x02+  10.00M\x03"
        b"\x02 -------O\x03"
        b"\x02-------U\x03"  # malformed (sign missing): 10 bytes
        b"\x02  999.99E\x03"
        b"\x02 0012.34G\x03"
    )
    assert out[0] == Reading(12.34, True, False, False)
    assert out[1] == Reading(-1.5, True, False, True)
    assert out[2] == Reading(10.0, False, False, False)
    assert out[3].overload and math.isnan(out[3].weight_kg)
    assert out[-1] == Reading(12.34, True, False, False)
    assert len(out) == 5
    assert p.rejects["error_status"] == 1
    assert p.n_rejected >= 2


def test_rinstrum_unit_parameter():
    from services.acquire.frames import RinstrumParser

    assert RinstrumParser("lb").feed(b"\x02  100.00G\x03")[0].weight_kg == pytest.approx(45.359237)
    with pytest.raises(ValueError, match="unit"):
        RinstrumParser("stone")


# ---------------------------------------------------------------- round trips and streaming


def readings_strategy(fmt):
    weight = st.floats(-999.0, 9999.0, allow_nan=False)
    if fmt == "line":
        return st.builds(Reading, weight, st.just(True), st.just(False), st.just(False))
    return st.builds(Reading, weight, st.booleans(), st.booleans(), st.booleans())


def same(fmt, a, b):
    assert b.overload == a.overload
    if a.overload:
        return
    assert abs(b.weight_kg - a.weight_kg) <= RESOLUTION_KG[fmt] / 2 + 1e-9
    assert b.stable == a.stable
    if not (fmt == "rinstrum" and not a.stable):  # Rinstrum's M status hides gross/net
        assert b.net == a.net


@pytest.mark.parametrize("fmt", FORMATS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip_within_resolution(fmt, data):
    readings = data.draw(st.lists(readings_strategy(fmt), min_size=1, max_size=20))
    stream = b"".join(format_frame(fmt, r) for r in readings)
    splits = data.draw(st.lists(st.integers(0, len(stream)), max_size=10))
    p = make_parser(fmt)
    out = feed_all(p, stream, splits)
    assert len(out) == len(readings)
    for a, b in zip(readings, out, strict=True):
        same(fmt, a, b)
    assert p.n_rejected == 0 and p.discarded_bytes == 0


@pytest.mark.parametrize("fmt", FORMATS)
def test_chunking_gives_same_readings_with_noise(fmt):
    rng = random.Random(7)
    parts = []
    for i in range(200):
        parts.append(format_frame(fmt, Reading(i * 1.25, i % 3 == 0, False, False)))
        if i % 17 == 0:
            parts.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 30))))
    stream = b"".join(parts)
    whole = make_parser(fmt)
    expected = whole.feed(stream)
    assert len(expected) > 150  # noise costs a few frames at most
    for _ in range(20):
        p = make_parser(fmt)
        cuts = [rng.randrange(len(stream)) for _ in range(rng.randrange(1, 200))]
        assert feed_all(p, stream, cuts) == expected
        assert p.rejects == whole.rejects
        assert p.frames_ok == whole.frames_ok


@pytest.mark.parametrize("fmt", FORMATS)
@settings(max_examples=150, deadline=None)
@given(data=st.binary(max_size=400), cuts=st.lists(st.integers(0, 400), max_size=8))
def test_fuzz_no_crash_and_no_unflagged_nonsense(fmt, data, cuts):
    p = make_parser(fmt)
    out = feed_all(p, data, [c for c in cuts if c <= len(data)])
    assert p.frames_ok == len(out)
    for r in out:
        assert isinstance(r, Reading)
        assert math.isfinite(r.weight_kg) or r.overload
        assert not abs(r.weight_kg) > MAX_ABS_KG
    assert len(p._buf if hasattr(p, "_buf") else p._lines._buf) <= 400


@pytest.mark.parametrize("fmt", FORMATS)
@settings(max_examples=100, deadline=None)
@given(noise=st.binary(min_size=1, max_size=200))
def test_fuzz_every_rejection_counted(fmt, noise):
    # Noise followed by enough good frames: every noise byte is either accounted for as a
    # rejected frame or discarded, never silently turned into a reading.
    good = format_frame(fmt, Reading(50.0, True, False, False))
    p = make_parser(fmt)
    if fmt in ("line", "ad"):
        noise = noise.replace(b"\r", b"").replace(b"\n", b"") + b"\r\n"
    out = p.feed(noise + good * 3)
    extra = [r for r in out if r.weight_kg != 50.0 or r.overload]
    accounted = p.n_rejected + p.discarded_bytes
    assert len(out) - len(extra) >= 2
    # anything that was not one of the good frames was noise that must have been counted
    assert accounted > 0 or len(extra) > 0 or noise.strip() == b""
    # the parser never returns more readings than frames it accepted
    assert p.frames_ok == len(out)


def test_format_frame_errors():
    with pytest.raises(ValueError, match="finite"):
        format_frame("ad", Reading(math.nan, True, False, False))
    with pytest.raises(ValueError, match="does not fit"):
        format_frame("toledo", Reading(123456.0, True, False, False))
    with pytest.raises(ValueError, match="unknown"):
        format_frame("x", Reading(1.0, True, False, False))
    assert format_frame("line", Reading(0.0, True, False, False, raw_counts=-42)) == b"-42\r\n"
    assert set(UNIT_TO_KG) == {"kg", "g", "t", "lb"}


# ---------------------------------------------------------------- calibration (raw counts)
# (calibration.py has no test file of its own in this tree; its tests live beside the parser
# that applies it)

T0 = datetime(2026, 12, 14, 6, 30, tzinfo=UTC)
T1 = datetime(2026, 12, 14, 6, 45, 12, tzinfo=UTC)


def test_zero_then_span_recovers_a_linear_cell():
    rng = np.random.default_rng(5)
    true_offset, true_scale = 81234.0, 0.0125  # counts, kg per count
    empty = true_offset + rng.normal(0, 3, 500)
    loaded = true_offset + 600.0 / true_scale + rng.normal(0, 3, 500)
    cal = calibrate_zero(empty, now=T0)
    assert cal.span_t is None and cal.kg_per_count == 1.0 and cal.zero_t == T0
    cal = calibrate_span(loaded, 600.0, cal, now=T1)
    assert cal.offset_counts == pytest.approx(true_offset, abs=0.5)
    assert cal.kg_per_count == pytest.approx(true_scale, rel=1e-4)
    assert (cal.zero_t, cal.span_t) == (T0, T1)
    assert cal.to_kg(true_offset + 400.0 / true_scale) == pytest.approx(400.0, abs=0.05)
    # re-zeroing keeps the span
    rezero = calibrate_zero(empty + 20, cal, now=T1)
    assert rezero.kg_per_count == cal.kg_per_count and rezero.span_t == T1
    assert rezero.offset_counts == pytest.approx(cal.offset_counts + 20)
    # the line parser applies it to raw counts
    p = make_parser("line", cal)
    [r] = p.feed(f"{round(true_offset + 400.0 / true_scale)}\r\n".encode())
    assert r.weight_kg == pytest.approx(400.0, abs=0.05)


def test_reversed_cell_gives_negative_scale():
    cal = calibrate_span([900.0, 900.0], 100.0, Calibration(1000.0, 1.0))
    assert cal.kg_per_count == pytest.approx(-1.0)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: calibrate_zero([1.0]), "at least 2"),
        (lambda: calibrate_zero([1.0, float("nan")]), "finite"),
        (lambda: calibrate_span([5.0, 5.0], 0.0, Calibration(0.0, 1.0)), "known_kg"),
        (lambda: calibrate_span([5.0, 5.0], 10.0, Calibration(5.0, 1.0)), "equal the zero"),
        (lambda: Calibration(0.0, 0.0), "kg_per_count"),
        (lambda: Calibration(float("inf"), 1.0), "offset_counts"),
        (lambda: Calibration(0.0, 1.0, datetime(2026, 1, 1)), "timezone-aware"),
    ],
)
def test_validation(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_toml_round_trip_preserves_other_sections(tmp_path):
    path = tmp_path / "walkweigh.toml"
    path.write_text(
        '# farm settings\n[bus]\nendpoint = "tcp/127.0.0.1:7447"\n\n'
        "[acquire.calibration]\noffset_counts = 1.0\nkg_per_count = 2.0\n\n"
        "[store]\npath = \"w.db\"\n"
    )
    cal = Calibration(81234.5, 0.0125, T0, T1.astimezone(timezone(timedelta(hours=1))))
    save_calibration(path, cal, "acquire.calibration")
    doc = tomllib.loads(path.read_text())
    assert doc["bus"]["endpoint"] == "tcp/127.0.0.1:7447"
    assert doc["store"]["path"] == "w.db"
    assert path.read_text().startswith("# farm settings\n")
    assert path.read_text().count("[acquire.calibration]") == 1
    back = load_calibration(path, "acquire.calibration")
    assert back == Calibration(81234.5, 0.0125, T0, T1)
    # save again: still one table, values replaced
    save_calibration(path, Calibration(3.0, 1e-5), "acquire.calibration")
    assert path.read_text().count("[acquire.calibration]") == 1
    back = load_calibration(path, "acquire.calibration")
    assert back == Calibration(3.0, 1e-5) and back.zero_t is None


def test_new_file_and_errors(tmp_path):
    path = tmp_path / "new.toml"
    save_calibration(path, Calibration(-12.25, 3.5e-7, T0))
    assert load_calibration(path) == Calibration(-12.25, 3.5e-7, T0)
    with pytest.raises(KeyError, match="no \\[other\\]"):
        load_calibration(path, "other")
    with pytest.raises(ValueError, match="section"):
        save_calibration(path, Calibration(0.0, 1.0), "bad section]")
    with pytest.raises(FileNotFoundError):
        load_calibration(tmp_path / "missing.toml")
    path.write_text("[calibration]\noffset_counts = 1.0\n")
    with pytest.raises(KeyError, match="kg_per_count"):
        load_calibration(path)


# ---------------------------------------------------------------- purity


def test_parsers_import_without_io_libraries():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "for m in ('serial', 'zenoh', 'mcap', 'rerun'):\n"
        "    sys.modules[m] = None  # any import of these now raises ImportError\n"
        "import services.acquire.frames, services.acquire.rfid\n"
        "import services.acquire.clock, services.acquire.calibration\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"
