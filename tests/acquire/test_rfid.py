import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.acquire.rfid import (
    MAX_NATIONAL_ID,
    TAG_STYLES,
    RfidParser,
    TagDeduplicator,
    TagError,
    TagRead,
    format_tag,
    parse_tag_line,
)

EXPECTED = TagRead("982000001088420", 982, 1088420)


@pytest.mark.parametrize(
    "line",
    [
        "982 000001088420",
        "982000001088420",
        "LA 982 000001088420",
        "A 00000 0 982 000001088420",
        "A0000000982000001088420",
        "\x02982 000001088420\r\n",
        "\x02LA 982 000001088420\x03\r",
        b"982 000001088420\r\n",
    ],
)
def test_vendor_layouts(line):
    assert parse_tag_line(line) == EXPECTED


def test_raw_line_is_kept():
    r = parse_tag_line("\x02LA 982 000001088420\x03\r\n")
    assert r.raw == "LA 982 000001088420"


def test_datamars_examples():
    assert parse_tag_line("A0000000964000000123456").tag == "964000000123456"
    assert parse_tag_line("964 000000123456") == TagRead("964000000123456", 964, 123456)


def test_hex_both_bit_orders_hand_computed():
    # animal flag bit 1 (MSB), country 982 in bits 17-26, national ID 1088420 in bits 27-64
    v = (1 << 63) | (982 << 38) | 1088420
    msb = f"{v:016X}"
    assert msb == "8000F58000109BA4"  # 982 = 0x3D6 << 38, 1088420 = 0x109BA4
    lsb = "25D9080001AF0001"  # the same 64 bits, least significant first
    for text, order in ((msb, "msb"), (lsb, "lsb"), (msb, "auto"), (lsb, "auto")):
        r = parse_tag_line(text, order)
        assert (r.tag, r.animal) == ("982000001088420", True)
    assert parse_tag_line("0x" + msb.lower()).tag == "982000001088420"
    # the wrong explicit order gives another code: auto's reserved-bits test is what picks right
    assert parse_tag_line(msb, "lsb").tag == "032000028246017"
    with pytest.raises(ValueError, match="bit_order"):
        parse_tag_line(msb, "middle")


def test_hex_country_out_of_range():
    v = (1 << 63) | (1000 << 38) | 5
    with pytest.raises(TagError) as err:
        parse_tag_line(f"{v:016X}", "msb")
    assert err.value.reason == "country_out_of_range"


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        ("982 00000108842", "bad_length"),
        ("98200000108842000", "bad_length"),
        ("982999999999999", "national_id_out_of_range"),
        ("hello", "unrecognised"),
        ("982 00000108842X", "unrecognised"),
        (b"\xff\xfe", "not_ascii"),
        ("000000000000000", "zero_code"),  # a reader's "nothing read"
        ("000 000000000000", "zero_code"),
        ("0000000000000000", "zero_code"),  # the same, as a 64-bit hex word
    ],
)
def test_rejections(line, reason):
    with pytest.raises(TagError) as err:
        parse_tag_line(line)
    assert err.value.reason == reason


def test_max_national_id_boundary():
    assert MAX_NATIONAL_ID == 274877906943
    assert parse_tag_line("999274877906943").national_id == MAX_NATIONAL_ID
    with pytest.raises(TagError):
        parse_tag_line("999274877906944")


@pytest.mark.parametrize("style", TAG_STYLES)
def test_format_round_trip(style):
    rng = random.Random(3)
    for _ in range(200):
        tag = f"{rng.randrange(1000):03d}{rng.randrange(MAX_NATIONAL_ID + 1):012d}"
        assert parse_tag_line(format_tag(tag, style)).tag == tag


def test_format_tag_errors():
    with pytest.raises(ValueError, match="15 digits"):
        format_tag("12345")
    with pytest.raises(ValueError, match="exceeds"):
        format_tag("982999999999999")
    with pytest.raises(ValueError, match="style"):
        format_tag("982000001088420", "morse")


def test_streaming_parser_chunks_and_counts():
    stream = (
        b"\x02982 000001088420\r\n"
        b"garbage line\r\n"
        b"\r\n"
        b"LA 964 000000123456\r\n"
        + b"9" * 300
        + b"\r\n"
        + b"A 00000 0 982 000001088420\r\n"
    )
    whole = RfidParser()
    expected = [r.tag for r in whole.feed(stream)]
    assert expected == ["982000001088420", "964000000123456", "982000001088420"]
    assert whole.rejects == {"unrecognised": 1, "overlong": 1}
    rng = random.Random(11)
    for _ in range(30):
        p = RfidParser()
        cuts = sorted(rng.randrange(len(stream)) for _ in range(rng.randrange(1, 40)))
        got = []
        prev = 0
        for c in cuts + [len(stream)]:
            got += [r.tag for r in p.feed(stream[prev:c])]
            prev = c
        assert got == expected and p.rejects == whole.rejects
    with pytest.raises(ValueError, match="bit_order"):
        RfidParser("middle")


def test_deduplicator_folds_within_sliding_window():
    d = TagDeduplicator(2.0)
    s = 1_000_000_000
    a, b = "982000001088420", "964000000123456"
    assert d.accept(a, 0)
    assert not d.accept(a, 1 * s)
    assert not d.accept(a, int(2.9 * s))  # the repeat at 1 s extended the window
    assert d.accept(b, 3 * s)
    assert d.accept(a, 5 * s)  # 2.1 s after the last read of a
    assert d.n_folded == 2
    keep_all = TagDeduplicator(0.0)
    assert keep_all.accept(a, 0) and keep_all.accept(a, 0)
    with pytest.raises(ValueError, match="window_s"):
        TagDeduplicator(-1.0)


def test_deduplicator_memory_is_bounded():
    d = TagDeduplicator(1.0)
    for i in range(5000):
        assert d.accept(f"{i:015d}", i * 10_000_000_000)
    assert len(d._last) <= 1025


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=300), cuts=st.lists(st.integers(0, 300), max_size=6))
def test_fuzz_parser_never_crashes_and_counts(data, cuts):
    p = RfidParser()
    out = []
    prev = 0
    for c in sorted(c for c in cuts if c <= len(data)) + [len(data)]:
        out += p.feed(data[prev:c])
        prev = c
    assert p.frames_ok == len(out)
    for r in out:
        assert len(r.tag) == 15 and r.tag.isdigit()
        assert r.country <= 999 and r.national_id <= MAX_NATIONAL_ID


@settings(max_examples=300, deadline=None)
@given(text=st.text(max_size=40))
def test_fuzz_parse_tag_line_raises_only_tag_error(text):
    try:
        r = parse_tag_line(text)
    except TagError as err:
        assert err.reason in {
            "bad_length",
            "country_out_of_range",
            "national_id_out_of_range",
            "unrecognised",
        }
    else:
        assert int(r.tag[:3]) == r.country and int(r.tag[3:]) == r.national_id
