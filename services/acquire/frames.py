r"""Streaming parsers and encoders for weighing-indicator serial frames.

Every parser is an object with ``feed(chunk) -> list[Reading]``: it takes byte chunks split
anywhere (a frame may straddle any number of chunks) and returns the readings completed by that
chunk. Processing a stream in chunks of any size gives exactly the readings that processing it
whole gives. Nothing that fails validation is ever returned as a weight: every rejected frame is
counted in ``rejects`` under a reason, and bytes that belong to no frame candidate (noise before a
start byte) are counted in ``discarded_bytes``.

Formats (``make_parser(name)``):

``line``
    One ASCII number per line (``\\r``, ``\\n`` or ``\\r\\n``), optionally followed by a unit
    (``kg``, ``g``, ``t``, ``lb``); with a calibration the number is raw load-cell counts.
``ad``
    A&D style ``ST,GS,+0012.34kg\\r\\n``: header ST stable, US unstable, OL overload; GS gross,
    NT net, TR tare (a tare frame is not a live weight: counted as ``tare_frame``).
``sma``
    SMA level 1 ``\\n<s><r><n><m><f><xxxxxx.xxx><uuu>\\r`` (20 bytes).
``toledo``
    Mettler Toledo continuous output: STX, SWA, SWB, SWC, 6-digit weight, 6-digit tare, CR and an
    optional checksum byte.
``rinstrum``
    Rinstrum auto-output ``<STX><sign><weight, 7 chars><status><ETX>``.

All weights are converted to kilograms. The indicator's own resolution (``RESOLUTION_KG``) is what
``format_frame`` writes, so an encode/decode round trip reproduces a weight to within half of it.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import dataclass
from typing import Protocol

__all__ = [
    "FORMATS",
    "MAX_ABS_KG",
    "RESOLUTION_KG",
    "UNIT_TO_KG",
    "AdParser",
    "FrameParser",
    "LineParser",
    "LineSplitter",
    "Reading",
    "RinstrumParser",
    "SmaParser",
    "ToledoParser",
    "format_frame",
    "make_parser",
    "toledo_checksum",
]

#: Exact conversion factors to kilograms (the pound is defined as 0.45359237 kg).
UNIT_TO_KG: dict[str, float] = {"kg": 1.0, "g": 1e-3, "t": 1e3, "lb": 0.45359237}

#: Resolution in kg that ``format_frame`` writes for each format (kg units).
RESOLUTION_KG: dict[str, float] = {
    "line": 1e-3,
    "ad": 1e-2,
    "sma": 1e-3,
    "toledo": 1e-2,
    "rinstrum": 1e-2,
}

FORMATS: tuple[str, ...] = ("line", "ad", "sma", "toledo", "rinstrum")

#: Readings beyond +-this many kg are rejected as ``implausible``: no platform scale reads them,
#: so such a number is a misread (a 60-digit line, a Toledo x100 code on a noisy line).
MAX_ABS_KG = 1e6

_STX = 0x02
_ETX = 0x03
_CR = 0x0D
_LF = 0x0A


@dataclass(frozen=True)
class Reading:
    """One weight reading decoded from an indicator frame.

    Attributes
    ----------
    weight_kg : float
        Displayed weight in kg (negative allowed). ``nan`` only when ``overload`` is True and the
        indicator printed no number (over-range frames often carry dashes or ``E+19``).
    stable : bool
        False when the indicator flags motion. Formats without a motion flag (``line``) report
        True: the stability decision is left to the signal processing downstream.
    overload : bool
        Over capacity or under zero range: the weight must not be used.
    net : bool
        True for a net (tare subtracted) weight, False for gross.
    raw_counts : int or None
        Raw load-cell counts when the input was counts (``line`` with a calibration).
    tare_kg : float or None
        Tare in kg when the frame carries it (``toledo``).

    """

    weight_kg: float
    stable: bool
    overload: bool
    net: bool
    raw_counts: int | None = None
    tare_kg: float | None = None


class _Calibrationlike(Protocol):
    offset_counts: float
    kg_per_count: float


class FrameParser:
    """Common counters and interface of the streaming frame parsers.

    Attributes
    ----------
    name : str
        Format name as accepted by ``make_parser``.
    frames_ok : int
        Frames decoded into readings.
    rejects : collections.Counter
        Rejected frames by reason (e.g. ``"bad_checksum"``, ``"not_a_number"``).
    discarded_bytes : int
        Bytes that belonged to no frame candidate (noise between frames).

    """

    name = "?"

    def __init__(self) -> None:
        self.frames_ok = 0
        self.rejects: Counter[str] = Counter()
        self.discarded_bytes = 0

    @property
    def n_rejected(self) -> int:
        """Total number of rejected frames, all reasons."""
        return sum(self.rejects.values())

    def feed(self, chunk: bytes) -> list[Reading]:
        """Consume a chunk of bytes and return the readings it completes.

        Parameters
        ----------
        chunk : bytes
            Any number of bytes, split anywhere in the stream.

        Returns
        -------
        list of Reading
            Readings completed by this chunk, in stream order.

        """
        raise NotImplementedError

    def _reject(self, reason: str) -> None:
        self.rejects[reason] += 1

    def _accept(self, reading: Reading, out: list[Reading]) -> None:
        if abs(reading.weight_kg) > MAX_ABS_KG:
            self._reject("implausible")
            return
        self.frames_ok += 1
        out.append(reading)


class LineSplitter:
    """Split a byte stream into lines ended by CR, LF or CR LF.

    Empty lines (the second half of CR LF, or blank lines) are dropped silently. A line longer
    than ``max_len`` without a terminator is discarded and counted in ``overlong`` so that a
    stream with no line ends (baud mismatch) cannot grow memory without bound.

    Parameters
    ----------
    max_len : int
        Longest line kept, in bytes (> 0).

    """

    def __init__(self, max_len: int = 256) -> None:
        if max_len <= 0:
            raise ValueError(f"max_len must be > 0, got {max_len}")
        self.max_len = max_len
        self._buf = bytearray()
        self._skipping = False
        self.overlong = 0
        self.discarded_bytes = 0

    def feed(self, chunk: bytes) -> list[bytes]:
        """Return the complete non-empty lines ended within ``chunk`` (terminators removed)."""
        lines: list[bytes] = []
        start = 0
        n = len(chunk)
        while start < n:
            cut = _find_eol(chunk, start)
            if cut < 0:
                self._append(chunk[start:])
                break
            self._append(chunk[start:cut])
            if self._skipping:
                self._skipping = False
            elif self._buf:
                lines.append(bytes(self._buf))
            self._buf.clear()
            start = cut + 1
        return lines

    def _append(self, part: bytes) -> None:
        if self._skipping:
            self.discarded_bytes += len(part)
            return
        self._buf += part
        if len(self._buf) > self.max_len:
            # Drop the whole line, including the rest of it up to the next terminator: a
            # truncated line would parse as a different number.
            self.overlong += 1
            self.discarded_bytes += len(self._buf)
            self._buf.clear()
            self._skipping = True


def _find_eol(data: bytes, start: int) -> int:
    i = data.find(b"\n", start)
    j = data.find(b"\r", start)
    if i < 0:
        return j
    if j < 0:
        return i
    return min(i, j)


def _unit_factor(unit: str) -> float | None:
    return UNIT_TO_KG.get(unit.strip().lower().rstrip("s") if unit.strip() else "kg")


# A decimal number as indicators print it: optional sign, digits with at most one point, and
# optional embedded spaces between sign and digits ("-   12.5"). No exponent: E+19 is the A&D
# overload marker, never a weight.
_NUMBER = re.compile(rb"^\s*([+-]?)\s*(\d+\.?\d*|\.\d+)\s*$")


def _parse_decimal(field: bytes) -> float | None:
    m = _NUMBER.match(field)
    if m is None:
        return None
    value = float(m.group(2))
    return -value if m.group(1) == b"-" else value


class _LineBased(FrameParser):
    def __init__(self, max_len: int) -> None:
        super().__init__()
        self._lines = LineSplitter(max_len)

    def feed(self, chunk: bytes) -> list[Reading]:
        """Consume a chunk of bytes and return the readings it completes."""
        out: list[Reading] = []
        before = self._lines.overlong
        for line in self._lines.feed(chunk):
            self._parse_line(line, out)
        if self._lines.overlong != before:
            self.rejects["overlong"] += self._lines.overlong - before
        self.discarded_bytes = self._lines.discarded_bytes
        return out

    def _parse_line(self, line: bytes, out: list[Reading]) -> None:
        raise NotImplementedError


_LINE = re.compile(rb"^\s*([+-]?\s*(?:\d+\.?\d*|\.\d+))\s*([A-Za-z]*)\s*$")
_COUNTS = re.compile(rb"^\s*([+-]?\d+)\s*$")


class LineParser(_LineBased):
    """One number per line: kg (or another unit suffix), or raw counts with a calibration.

    Parameters
    ----------
    calibration : object with ``offset_counts`` and ``kg_per_count``, or (offset, kg_per_count)
        When given, each line is an integer count ``c`` and the weight is
        ``(c - offset_counts) * kg_per_count``; ``raw_counts`` carries ``c``.
    max_len : int
        Longest accepted line in bytes.

    """

    name = "line"

    def __init__(
        self,
        calibration: _Calibrationlike | tuple[float, float] | None = None,
        max_len: int = 64,
    ) -> None:
        super().__init__(max_len)
        if calibration is None:
            self._cal: tuple[float, float] | None = None
        else:
            if isinstance(calibration, tuple):
                offset, scale = calibration
            else:
                offset, scale = calibration.offset_counts, calibration.kg_per_count
            offset, scale = float(offset), float(scale)
            if not (math.isfinite(offset) and math.isfinite(scale)) or scale == 0.0:
                raise ValueError(
                    f"calibration needs finite offset and non-zero finite kg_per_count, "
                    f"got offset={offset}, kg_per_count={scale}"
                )
            self._cal = (offset, scale)

    def _parse_line(self, line: bytes, out: list[Reading]) -> None:
        if self._cal is not None:
            m = _COUNTS.match(line)
            if m is None:
                self._reject("not_counts")
                return
            counts = int(m.group(1).replace(b" ", b""))
            weight = (counts - self._cal[0]) * self._cal[1]
            self._accept(Reading(weight, True, False, False, raw_counts=counts), out)
            return
        m = _LINE.match(line)
        if m is None:
            self._reject("not_a_number")
            return
        factor = _unit_factor(m.group(2).decode("ascii"))
        if factor is None:
            self._reject("unknown_unit")
            return
        value = float(m.group(1).replace(b" ", b"")) * factor
        self._accept(Reading(value, True, False, False), out)


_AD = re.compile(
    rb"^(ST|US|OL|QT),(?:(GS|NT|TR),)?([^a-zA-Z]*?(?:E\+19)?)\s*([a-zA-Z]*)\s*$"
)


class AdParser(_LineBased):
    """A&D style ``ST,GS,+0012.34kg`` lines.

    Header ST stable, US unstable, OL overload (QT, a count-mode frame, is rejected as
    ``count_mode``); optional data type GS gross, NT net, TR tare.
    """

    name = "ad"

    def __init__(self, max_len: int = 64) -> None:
        super().__init__(max_len)

    def _parse_line(self, line: bytes, out: list[Reading]) -> None:
        m = _AD.match(line)
        if m is None:
            self._reject("bad_header" if not line[:3].rstrip(b",").isalpha() else "malformed")
            return
        header, kind, field, unit = m.groups()
        if header == b"QT":
            self._reject("count_mode")
            return
        if kind == b"TR":
            self._reject("tare_frame")
            return
        overload = header == b"OL"
        value = _parse_decimal(field)
        if value is None:
            if not overload:
                self._reject("not_a_number")
                return
            weight = math.nan
        else:
            factor = _unit_factor(unit.decode("ascii"))
            if factor is None:
                self._reject("unknown_unit")
                return
            weight = value * factor
        self._accept(Reading(weight, header == b"ST", overload, kind == b"NT"), out)


class _FixedFrames(FrameParser):
    """Frames that begin with a start byte and have a fixed length.

    A candidate that fails validation costs only its start byte: the scan resumes at the next
    byte, so a genuine frame hidden behind a spurious start byte is still found.
    """

    start_byte = _STX
    length = 0

    def __init__(self) -> None:
        super().__init__()
        self._buf = bytearray()

    def feed(self, chunk: bytes) -> list[Reading]:
        """Consume a chunk of bytes and return the readings it completes."""
        out: list[Reading] = []
        buf = self._buf
        buf += chunk
        pos = 0
        n = len(buf)
        while True:
            s = buf.find(self.start_byte, pos)
            if s < 0:
                self.discarded_bytes += n - pos
                pos = n
                break
            self.discarded_bytes += s - pos
            pos = s
            need = self._frame_length(buf, s)
            if need is None or s + need > n:
                break
            used = self._parse(bytes(buf[s : s + need]), out)
            pos = s + (need if used else 1)
            if not used:
                self.discarded_bytes += 1
        del buf[:pos]
        return out

    def _frame_length(self, buf: bytearray, s: int) -> int | None:
        return self.length

    def _parse(self, frame: bytes, out: list[Reading]) -> bool:
        raise NotImplementedError


class SmaParser(_FixedFrames):
    r"""SMA level 1 frames ``\\n<s><r><n><m><f><xxxxxx.xxx><uuu>\\r``.

    Status ``s``: Z centre of zero, O over capacity, U under capacity (both overload), E zero
    error, I initial zero error and T tare error (rejected as ``error_status``), space normal.
    ``n``: G gross, N net, T tare (rejected as ``tare_frame``). ``m``: M motion.
    """

    name = "sma"
    start_byte = _LF
    length = 20

    def _parse(self, frame: bytes, out: list[Reading]) -> bool:
        if frame[19] != _CR:
            self._reject("bad_length")
            return False
        s, r, n, m, f = (chr(b) for b in frame[1:6])
        if s not in "ZOUEIT " or n.upper() not in "GNT" or m not in "M " or not r.isalnum():
            self._reject("bad_status")
            return False
        if s in "EIT":
            self._reject("error_status")
            return True
        if n.upper() == "T":
            self._reject("tare_frame")
            return True
        overload = s in "OU"
        factor = _unit_factor(frame[16:19].decode("latin-1"))
        if factor is None:
            self._reject("unknown_unit")
            return False
        value = _parse_decimal(frame[6:16])
        if value is None:
            if not overload:
                self._reject("not_a_number")
                return False
            weight = math.nan
        else:
            weight = value * factor
        self._accept(Reading(weight, m != "M", overload, n.upper() == "N"), out)
        return True


def toledo_checksum(data: bytes) -> int:
    """Mettler Toledo checksum: two's complement of the 7-bit sum of ``data``.

    Parameters
    ----------
    data : bytes
        The frame from STX to CR inclusive.

    Returns
    -------
    int
        Checksum byte value in ``[0, 127]``: ``(sum(data) + checksum) & 0x7F == 0``.

    """
    return (-sum(b & 0x7F for b in data)) & 0x7F


# SWA bits 0-2: position of the decimal point; factor applied to the 6 printed digits.
_TOLEDO_DP = (100.0, 10.0, 1.0, 0.1, 0.01, 0.001, 1e-4, 1e-5)


class ToledoParser(_FixedFrames):
    """Mettler Toledo continuous output.

    ``STX SWA SWB SWC wwwwww tttttt CR [CKS]``. SWA bits 0-2 decimal point, bits 3-4 increment
    (01, 10 or 11), bit 5 always 1. SWB bit 0 net, bit 1 negative, bit 2 out of range, bit 3
    motion, bit 4 kg (else lb), bit 5 always 1. SWC bit 5 always 1. Bit 7 (parity when the port
    is 8N1 and the indicator 7E1) is ignored.

    Parameters
    ----------
    checksum : bool or None
        True: every frame ends with a checksum byte; False: none; None: learn it from the first
        frame where the byte after CR is unambiguous (it is the checksum and not STX, or it is
        STX and not the checksum).

    """

    name = "toledo"

    def __init__(self, checksum: bool | None = None) -> None:
        super().__init__()
        self.checksum = checksum

    def _frame_length(self, buf: bytearray, s: int) -> int | None:
        if self.checksum is False:
            return 17
        if s + 18 > len(buf):
            # Wait for the byte after CR, except that a frame whose CR is missing can be
            # rejected at 17 bytes without waiting.
            if self.checksum is None and s + 17 <= len(buf) and buf[s + 16] != _CR:
                return 17
            return 18
        return 18

    def _parse(self, frame: bytes, out: list[Reading]) -> bool:
        body = frame[:17]
        if body[16] != _CR:
            self._reject("bad_length")
            return False
        swa, swb, swc = (b & 0x7F for b in body[1:4])
        if not (swa & 0x20 and swb & 0x20 and swc & 0x20) or (swa >> 3) & 0x03 == 0:
            self._reject("bad_status")
            return False
        digits, tare = body[4:10], body[10:16]
        if not (digits.isdigit() and (tare.isdigit() or tare.strip() == b"")):
            self._reject("not_a_number")
            return False
        if len(frame) == 18:
            expected = toledo_checksum(body)
            after = frame[17]
            mode = self.checksum
            if mode is None:
                if after == expected and after != _STX:
                    mode = self.checksum = True
                elif after == _STX and expected != _STX:
                    mode = self.checksum = False
                else:
                    mode = after == expected or after != _STX
            if mode:
                if after != expected:
                    self._reject("bad_checksum")
                    return False
            else:
                # The 18th byte is the next frame's start: give it back.
                frame = body
        factor = _TOLEDO_DP[swa & 0x07]
        unit = 1.0 if swb & 0x10 else UNIT_TO_KG["lb"]
        sign = -1.0 if swb & 0x02 else 1.0
        weight = sign * int(digits) * factor * unit
        tare_kg = int(tare) * factor * unit if tare.isdigit() else None
        self._accept(
            Reading(weight, not swb & 0x08, bool(swb & 0x04), bool(swb & 0x01), tare_kg=tare_kg),
            out,
        )
        self._consumed = len(frame)
        return True

    def feed(self, chunk: bytes) -> list[Reading]:
        """Consume a chunk of bytes and return the readings it completes."""
        # Same scan as _FixedFrames, but a frame without checksum consumes 17 of the 18 bytes
        # that were examined.
        out: list[Reading] = []
        buf = self._buf
        buf += chunk
        pos = 0
        n = len(buf)
        while True:
            s = buf.find(_STX, pos)
            if s < 0:
                self.discarded_bytes += n - pos
                pos = n
                break
            self.discarded_bytes += s - pos
            pos = s
            need = self._frame_length(buf, s)
            if need is None or s + need > n:
                break
            self._consumed = 0
            if self._parse(bytes(buf[s : s + need]), out):
                pos = s + self._consumed
            else:
                pos = s + 1
                self.discarded_bytes += 1
        del buf[:pos]
        return out


class RinstrumParser(_FixedFrames):
    """Rinstrum auto-output ``<STX><sign><weight, 7 chars><status><ETX>`` (11 bytes).

    Status G gross, N net, U underload and O overload (overload), M motion, E error (rejected as
    ``error_status``). The frame carries no unit: the indicator's unit is a parameter.

    Parameters
    ----------
    unit : str
        Unit the indicator is set to: ``kg``, ``g``, ``t`` or ``lb``.

    """

    name = "rinstrum"
    length = 11

    def __init__(self, unit: str = "kg") -> None:
        super().__init__()
        if unit not in UNIT_TO_KG:
            raise ValueError(f"unit must be one of {sorted(UNIT_TO_KG)}, got {unit!r}")
        self._factor = UNIT_TO_KG[unit]

    def _parse(self, frame: bytes, out: list[Reading]) -> bool:
        if frame[10] != _ETX:
            self._reject("bad_length")
            return False
        sign, field, status = frame[1:2], frame[2:9], chr(frame[9])
        if sign not in (b"+", b"-", b" ") or status not in "GNUOME":
            self._reject("bad_status")
            return False
        if status == "E":
            self._reject("error_status")
            return True
        overload = status in "UO"
        value = _parse_decimal(field) if b"+" not in field and b"-" not in field else None
        if value is None:
            if not overload:
                self._reject("not_a_number")
                return False
            weight = math.nan
        else:
            weight = (-value if sign == b"-" else value) * self._factor
        self._accept(Reading(weight, status != "M", overload, status == "N"), out)
        return True


def make_parser(
    name: str, calibration: _Calibrationlike | tuple[float, float] | None = None
) -> FrameParser:
    """Create a streaming parser for a scale protocol.

    Parameters
    ----------
    name : str
        One of ``FORMATS``: ``line``, ``ad``, ``sma``, ``toledo``, ``rinstrum``.
    calibration : Calibration or (offset_counts, kg_per_count), optional
        Only for ``line``: the lines are raw counts, converted with this calibration.

    Returns
    -------
    FrameParser
        A fresh parser with zeroed counters.

    Raises
    ------
    ValueError
        Unknown format, or a calibration given for a format that prints kg.

    """
    if name not in FORMATS:
        raise ValueError(f"unknown scale format {name!r}; expected one of {FORMATS}")
    if calibration is not None and name != "line":
        raise ValueError(f"a calibration applies to raw counts (format 'line'), not {name!r}")
    if name == "line":
        return LineParser(calibration)
    if name == "ad":
        return AdParser()
    if name == "sma":
        return SmaParser()
    if name == "toledo":
        return ToledoParser()
    return RinstrumParser()


def _fixed(value: float, decimals: int, width: int) -> str:
    text = f"{abs(value):.{decimals}f}"
    if len(text) > width:
        raise ValueError(f"weight {value} does not fit {width} characters")
    return text


def format_frame(name: str, reading: Reading, *, checksum: bool = True) -> bytes:
    """Encode a reading as the given indicator would print it (for the emulator).

    The weight is rounded to ``RESOLUTION_KG[name]``; an overload reading is written as the
    indicator's over-range frame.

    Parameters
    ----------
    name : str
        One of ``FORMATS``.
    reading : Reading
        Weight in kg and flags. ``line`` writes the weight (kg) only, or ``raw_counts`` when set.
    checksum : bool
        ``toledo`` only: append the checksum byte.

    Returns
    -------
    bytes
        One complete frame including its delimiters.

    Raises
    ------
    ValueError
        Unknown format, or a weight that does not fit the frame.

    """
    w = reading.weight_kg
    finite = math.isfinite(w)
    if not finite and not reading.overload:
        raise ValueError(f"weight must be finite unless overload, got {w}")
    if name == "line":
        if reading.raw_counts is not None:
            return f"{reading.raw_counts}\r\n".encode("ascii")
        if not finite:
            raise ValueError("the line format has no overload frame")
        return f"{w:.3f}\r\n".encode("ascii")
    if name == "ad":
        head = "OL" if reading.overload else ("ST" if reading.stable else "US")
        kind = "NT" if reading.net else "GS"
        if reading.overload:
            return f"{head},{kind},+99999.E+19\r\n".encode("ascii")
        body = _fixed(w, 2, 7).rjust(7, "0")
        return f"{head},{kind},{'-' if w < 0 else '+'}{body}kg\r\n".encode("ascii")
    if name == "sma":
        s = "O" if reading.overload else " "
        n = "N" if reading.net else "G"
        m = " " if reading.stable else "M"
        if reading.overload:
            field = "-" * 10
        else:
            field = ("-" if w < 0 else "") + _fixed(w, 3, 9)
            if len(field) > 10:
                raise ValueError(f"weight {w} does not fit the SMA field")
            field = field.rjust(10)
        return f"\n{s}1{n}{m} {field}kg \r".encode("ascii")
    if name == "toledo":
        counts = 999999 if not finite else round(abs(w) * 100)
        if counts > 999999:
            raise ValueError(f"weight {w} does not fit the Toledo field")
        swa = 0x20 | (0x01 << 3) | 0x04  # increment x1, two decimals
        swb = 0x20 | 0x10 | (0x01 if reading.net else 0)
        swb |= 0x02 if finite and w < 0 else 0
        swb |= 0x04 if reading.overload else 0
        swb |= 0 if reading.stable else 0x08
        swc = 0x20
        tare = 0 if reading.tare_kg is None else round(reading.tare_kg * 100)
        body = bytes([_STX, swa, swb, swc]) + f"{counts:06d}{tare:06d}".encode("ascii")
        body += bytes([_CR])
        return body + (bytes([toledo_checksum(body)]) if checksum else b"")
    if name == "rinstrum":
        status = "O" if reading.overload else ("N" if reading.net else "G")
        if not reading.stable and not reading.overload:
            status = "M"
        field = "-------" if not finite else _fixed(w, 2, 7).rjust(7)
        sign = "-" if finite and w < 0 else " "
        return b"\x02" + f"{sign}{field}{status}".encode("ascii") + b"\x03"
    raise ValueError(f"unknown scale format {name!r}; expected one of {FORMATS}")
