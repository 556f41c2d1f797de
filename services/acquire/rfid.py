"""Parsing of ISO 11784/11785 animal tag reads as RFID readers print them.

Readers for FDX-B and HDX ear tags print one read per line, in vendor-specific layouts. All are
reduced to the 15-digit ISO form ``CCCNNNNNNNNNNNN`` (3-digit country or manufacturer code, 12-digit
national identification number):

=================================  ===========================================
``982 000001088420``               plain ISO, with or without the space
``LA 982 000001088420``            Allflex (two-letter read type prefix)
``A 00000 0 982 000001088420``     TIRIS (flags and reserved field first)
``A0000000964000000123456``        Datamars (``A`` + 7 flag digits + 15)
``964 000000123456``               Datamars short form
``8000F5A0001109A4``               the 64-bit code in hex, either bit order
=================================  ===========================================

An STX (and ETX) around the line is ignored. The 64-bit code numbers its bits 1-64 as ISO 11784
does: bit 1 animal flag, 2-15 reserved, 16 data block flag, 17-26 country code, 27-64 national ID.
Readers that dump the bits in transmission order (least significant first) print the bit-reversed
word; ``bit_order="auto"`` takes the order whose reserved bits are zero and country code valid.

Impossible codes are rejected with a counted reason: country code > 999, national ID >
274877906943 (38 bits), an all-zero code (what some readers print for "nothing read"), wrong digit
count, unrecognised layout.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field

from services.acquire.frames import LineSplitter

__all__ = [
    "MAX_COUNTRY",
    "MAX_NATIONAL_ID",
    "TAG_STYLES",
    "RfidParser",
    "TagDeduplicator",
    "TagError",
    "TagRead",
    "format_tag",
    "parse_tag_line",
]

#: Largest valid country / manufacturer code (10 bits allow 1023; ISO uses 3 digits).
MAX_COUNTRY = 999
#: Largest national ID: 38 bits.
MAX_NATIONAL_ID = (1 << 38) - 1  # 274877906943

TAG_STYLES: tuple[str, ...] = ("iso", "compact", "allflex", "tiris", "datamars", "hex", "hex_lsb")


@dataclass(frozen=True)
class TagRead:
    """One decoded tag read.

    Attributes
    ----------
    tag : str
        The 15-digit ISO form: country code (3 digits) then national ID (12 digits).
    country : int
        Country or manufacturer code, 0-999.
    national_id : int
        National identification number, 0-274877906943.
    animal : bool or None
        ISO animal-application flag when the layout carries it (hex), else None.
    raw : str
        The line as the reader printed it, STX/ETX and line end removed (kept for the
        recording; not part of equality).

    """

    tag: str
    country: int
    national_id: int
    animal: bool | None = None
    raw: str = field(default="", compare=False)


class TagError(ValueError):
    """A line that is not a valid tag read; ``reason`` is the counted rejection reason."""

    def __init__(self, reason: str, line: str) -> None:
        super().__init__(f"{reason}: {line!r}")
        self.reason = reason


def _make(country: int, national: int, line: str, animal: bool | None = None) -> TagRead:
    if country > MAX_COUNTRY:
        raise TagError("country_out_of_range", line)
    if national > MAX_NATIONAL_ID:
        raise TagError("national_id_out_of_range", line)
    if country == 0 and national == 0:
        raise TagError("zero_code", line)  # no transponder has it: the reader read nothing
    return TagRead(f"{country:03d}{national:012d}", country, national, animal, line)


_ISO = re.compile(r"^(?:[A-Z]{2}\s+)?(\d{3})[\s_-]?(\d{12})$")
_TIRIS = re.compile(r"^[A-Z]\s+\d{5}\s+\d\s+(\d{3})\s+(\d{12})$")
_DATAMARS = re.compile(r"^[A-Z]\d{7}(\d{3})(\d{12})$")
_HEX = re.compile(r"^(?:0[xX])?([0-9A-Fa-f]{16})$")
# Digits-only shapes that resemble a tag but have the wrong number of digits.
_DIGITS = re.compile(r"^(?:[A-Z]{1,2}\s*)?[\d\s_-]+$")


def _reverse64(v: int) -> int:
    return int(f"{v:064b}"[::-1], 2)


def _fields(v: int) -> tuple[bool, int, int, int]:
    """Animal flag, reserved bits 2-15, country, national ID of an MSB-first 64-bit word."""
    return bool(v >> 63), (v >> 49) & 0x3FFF, (v >> 38) & 0x3FF, v & MAX_NATIONAL_ID


def parse_tag_line(line: str | bytes, bit_order: str = "auto") -> TagRead:
    """Parse one line printed by an RFID reader.

    Parameters
    ----------
    line : str or bytes
        One line, terminators and an optional STX/ETX included or not.
    bit_order : {"auto", "msb", "lsb"}
        Bit order of a 64-bit hex code: ``msb`` has ISO bit 1 as the most significant bit.

    Returns
    -------
    TagRead
        The decoded tag.

    Raises
    ------
    TagError
        With ``reason`` one of ``bad_length``, ``country_out_of_range``,
        ``national_id_out_of_range``, ``unrecognised``, ``not_ascii``.

    """
    if bit_order not in ("auto", "msb", "lsb"):
        raise ValueError(f"bit_order must be 'auto', 'msb' or 'lsb', got {bit_order!r}")
    if isinstance(line, bytes):
        try:
            line = line.decode("ascii")
        except UnicodeDecodeError:
            raise TagError("not_ascii", repr(line)) from None
    text = line.strip(" \t\r\n\x02\x03")
    for pattern in (_ISO, _TIRIS, _DATAMARS):
        m = pattern.match(text)
        if m:
            return _make(int(m.group(1)), int(m.group(2)), text)
    m = _HEX.match(text)
    if m:
        v = int(m.group(1), 16)
        candidates = {"msb": [v], "lsb": [_reverse64(v)], "auto": [v, _reverse64(v)]}[bit_order]
        parsed = [_fields(c) for c in candidates]
        if bit_order == "auto":
            # A genuine code has its reserved bits zero; prefer the order where they are.
            good = [f for f in parsed if f[1] == 0 and f[2] <= MAX_COUNTRY]
            parsed = good or parsed
        animal, _, country, national = parsed[0]
        return _make(country, national, text, animal)
    if _DIGITS.match(text):
        raise TagError("bad_length", text)
    raise TagError("unrecognised", text)


def format_tag(tag: str, style: str = "iso") -> bytes:
    """Print a 15-digit tag as a reader of the given style would (for the emulator).

    Parameters
    ----------
    tag : str
        15 digits: country code then national ID.
    style : str
        One of ``TAG_STYLES``.

    Returns
    -------
    bytes
        One line ending in CR LF.

    Raises
    ------
    ValueError
        A tag that is not 15 digits or is out of range, or an unknown style.

    """
    if len(tag) != 15 or not tag.isdigit():
        raise ValueError(f"tag must be 15 digits, got {tag!r}")
    country, national = int(tag[:3]), int(tag[3:])
    if national > MAX_NATIONAL_ID:
        raise ValueError(f"national ID {national} exceeds {MAX_NATIONAL_ID}")
    if style == "iso":
        text = f"{tag[:3]} {tag[3:]}"
    elif style == "compact":
        text = tag
    elif style == "allflex":
        text = f"LA {tag[:3]} {tag[3:]}"
    elif style == "tiris":
        text = f"A 00000 0 {tag[:3]} {tag[3:]}"
    elif style == "datamars":
        text = f"A0000000{tag}"
    elif style in ("hex", "hex_lsb"):
        v = (1 << 63) | (country << 38) | national
        text = f"{v if style == 'hex' else _reverse64(v):016X}"
    else:
        raise ValueError(f"unknown tag style {style!r}; expected one of {TAG_STYLES}")
    return text.encode("ascii") + b"\r\n"


class RfidParser:
    """Streaming parser: byte chunks in, tag reads out, rejections counted by reason.

    Parameters
    ----------
    bit_order : {"auto", "msb", "lsb"}
        See ``parse_tag_line``.
    max_len : int
        Longest line kept, bytes; longer ones are counted as ``overlong``.

    Attributes
    ----------
    frames_ok : int
        Lines decoded into tag reads.
    rejects : collections.Counter
        Rejected lines by reason.
    discarded_bytes : int
        Bytes dropped inside over-long lines.

    """

    name = "rfid"

    def __init__(self, bit_order: str = "auto", max_len: int = 128) -> None:
        if bit_order not in ("auto", "msb", "lsb"):
            raise ValueError(f"bit_order must be 'auto', 'msb' or 'lsb', got {bit_order!r}")
        self.bit_order = bit_order
        self._lines = LineSplitter(max_len)
        self.frames_ok = 0
        self.rejects: Counter[str] = Counter()
        self.discarded_bytes = 0

    @property
    def n_rejected(self) -> int:
        """Total number of rejected lines, all reasons."""
        return sum(self.rejects.values())

    def feed(self, chunk: bytes) -> list[TagRead]:
        """Consume a chunk of bytes and return the tag reads it completes."""
        out: list[TagRead] = []
        before = self._lines.overlong
        for line in self._lines.feed(chunk):
            if not line.strip(b" \t\x02\x03"):
                continue  # STX/ETX alone on a line carries nothing
            try:
                out.append(parse_tag_line(line, self.bit_order))
            except TagError as err:
                self.rejects[err.reason] += 1
        self.rejects["overlong"] += self._lines.overlong - before
        if not self.rejects["overlong"]:
            del self.rejects["overlong"]
        self.discarded_bytes = self._lines.discarded_bytes
        self.frames_ok += len(out)
        return out


class TagDeduplicator:
    """Fold repeated reads of one tag into one.

    A reader reports a tag many times while it stays in the field. A read is new when the same tag
    was not read in the previous ``window_s`` seconds; every repeat extends the window (a cow
    standing at the antenna stays one read however long she stands).

    Parameters
    ----------
    window_s : float
        Folding window, seconds (>= 0; 0 keeps every read).

    """

    def __init__(self, window_s: float) -> None:
        if not window_s >= 0:
            raise ValueError(f"window_s must be >= 0, got {window_s}")
        self.window_ns = round(window_s * 1e9)
        self._last: dict[str, int] = {}
        self.n_folded = 0

    def accept(self, tag: str, t_ns: int) -> bool:
        """Return True when this read of ``tag`` at ``t_ns`` (ns) is a new presence.

        Times must be non-decreasing (they come from one monotonic host clock).
        """
        last = self._last.get(tag)
        self._last[tag] = t_ns
        if len(self._last) > 1024:
            # Forget tags not seen within the window so memory stays bounded over a milking.
            self._last = {k: v for k, v in self._last.items() if t_ns - v <= self.window_ns}
        if last is not None and self.window_ns > 0 and t_ns - last <= self.window_ns:
            self.n_folded += 1
            return False
        return True
