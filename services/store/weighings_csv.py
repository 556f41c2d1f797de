"""Import per-pass weighings exported by another system (a CSV of tag, time, weight).

One row is one pass over the scale. Rows that cannot be a pass (no tag, a weight or time that
does not parse, NaN) are counted and reported with their row numbers, never raised: one bad
line in a farm export must not lose the rest. A weight of 0 kg or any other implausible but
well-formed number is kept: it is a real failed pass, and judging it is the history filter's
job (:mod:`services.store.history`). Unknown tags are kept too (a new animal).

Row numbers are those a spreadsheet shows: the header is row 1, the first data row is row 2
(a quoted field spanning several lines still counts as one row).
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import os
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation

import numpy as np

__all__ = ["ImportReport", "PassRecord", "RowRejection", "group_by_tag", "read_weighings_csv"]

_NS_PER_S = 1_000_000_000
_EPOCH = _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)
#: How many rejection reasons an ImportReport keeps (the count is always complete).
MAX_REASONS = 20


@dataclass(frozen=True)
class PassRecord:
    """One imported pass.

    Attributes
    ----------
    tag : str
        Animal identifier as written in the file, surrounding whitespace removed.
    t_ns : int
        Time of the pass, integer nanoseconds since the Unix epoch (UTC).
    weight_kg : float
        Weight the other system reported, kg (finite; may be 0 or implausible).
    source_row : int
        Row of the file it came from (header = 1).

    """

    tag: str
    t_ns: int
    weight_kg: float
    source_row: int


@dataclass(frozen=True)
class RowRejection:
    """Why one row was not imported: ``row`` (header = 1) and a human-readable ``reason``."""

    row: int
    reason: str


@dataclass(frozen=True)
class ImportReport:
    """Counts of an import and the first :data:`MAX_REASONS` rejections.

    Attributes
    ----------
    path : str
        File read.
    n_rows : int
        Data rows seen (blank lines excluded).
    n_imported : int
        Rows that became a :class:`PassRecord`.
    n_rejected : int
        Rows rejected; ``n_imported + n_rejected == n_rows``.
    rejections : tuple of RowRejection
        The first rejections, in file order.

    """

    path: str
    n_rows: int
    n_imported: int
    n_rejected: int
    rejections: tuple[RowRejection, ...] = field(default_factory=tuple)

    def summary(self) -> str:
        """One line for a log or the command line."""
        text = f"{self.path}: {self.n_imported} of {self.n_rows} rows imported"
        if self.n_rejected:
            first = "; ".join(f"row {r.row}: {r.reason}" for r in self.rejections[:3])
            text += f", {self.n_rejected} rejected ({first}{'; ...' if self.n_rejected > 3 else ''})"
        return text


def _parse_time_ns(text: str, time_format: str | None) -> int:
    """Parse a pass time to integer ns since the epoch; raise ValueError when it cannot.

    With ``time_format=None``: a plain number is seconds since the epoch (parsed as a decimal, so
    fractional seconds keep nanosecond precision); anything else must be an ISO 8601 date-time
    (``2021-01-28 12:36:00``, ``2021-01-28T12:36:00.5+01:00``, ``...Z``). With a format,
    :func:`datetime.datetime.strptime` is used. A date-time without a UTC offset is taken as UTC.
    """
    if time_format is None:
        try:
            seconds = Decimal(text)
        except InvalidOperation:
            seconds = None
        if seconds is not None:
            if not seconds.is_finite():
                raise ValueError(f"time {text!r} is not finite")
            return int(seconds * _NS_PER_S)
        try:
            when = _dt.datetime.fromisoformat(text)
        except ValueError:
            raise ValueError(
                f"time {text!r} is neither seconds since the epoch nor an ISO date-time"
            ) from None
    else:
        try:
            when = _dt.datetime.strptime(text, time_format)
        except ValueError:
            raise ValueError(f"time {text!r} does not match format {time_format!r}") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    delta = when - _EPOCH
    # Exact integer arithmetic: timedelta holds days, seconds and microseconds.
    return ((delta.days * 86400 + delta.seconds) * 1_000_000 + delta.microseconds) * 1000


def _parse_weight(text: str) -> float:
    """Parse a weight in kg; raise ValueError when it is not a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"weight {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"weight {text!r} is not finite")
    return value


def read_weighings_csv(
    path: str | os.PathLike[str],
    tag_col: str = "tag",
    weight_col: str = "weight_kg",
    time_col: str = "t",
    time_format: str | None = None,
    delimiter: str = ",",
) -> tuple[list[PassRecord], ImportReport]:
    """Read per-pass weighings from a CSV file with a header row.

    Parameters
    ----------
    path : str or path-like
        CSV file, UTF-8 (a byte-order mark is accepted).
    tag_col, weight_col, time_col : str
        Header names of the tag, weight (kg) and time columns; other columns are ignored.
        Header names are compared after stripping surrounding whitespace.
    time_format : str or None
        ``None``: seconds since the epoch or ISO 8601 date-times, per row. Otherwise a
        :func:`~datetime.datetime.strptime` format such as ``"%d/%m/%Y %H:%M"``. Naive times
        (no UTC offset) are taken as UTC; convert local farm time before export or pass an
        offset in the text (``+01:00``).
    delimiter : str
        Field separator (one character).

    Returns
    -------
    records : list of PassRecord
        Imported passes, in file order.
    report : ImportReport
        Row counts and the first rejection reasons.

    Raises
    ------
    ValueError
        If the file is empty or its header lacks one of the three columns; the message names
        the missing columns and those present.
    OSError
        If the file cannot be opened.

    """
    wanted = {"tag": tag_col, "weight": weight_col, "time": time_col}
    records: list[PassRecord] = []
    rejections: list[RowRejection] = []
    n_rows = 0
    n_rejected = 0
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh, delimiter=delimiter)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{os.fspath(path)}: empty file, expected a header row")
        names = [h.strip() for h in header]
        missing = [c for c in wanted.values() if c not in names]
        if missing:
            raise ValueError(
                f"{os.fspath(path)}: missing column(s) {', '.join(map(repr, missing))}; "
                f"the header has {', '.join(map(repr, names))}"
            )
        index = {key: names.index(col) for key, col in wanted.items()}
        needed = max(index.values()) + 1
        row = 1
        for fields in reader:
            row += 1
            if not fields or all(not f.strip() for f in fields):
                continue
            n_rows += 1
            try:
                if len(fields) < needed:
                    raise ValueError(f"{len(fields)} field(s), the header has {len(names)}")
                tag = fields[index["tag"]].strip()
                if not tag:
                    raise ValueError("empty tag")
                weight = _parse_weight(fields[index["weight"]].strip())
                t_ns = _parse_time_ns(fields[index["time"]].strip(), time_format)
            except ValueError as exc:
                n_rejected += 1
                if len(rejections) < MAX_REASONS:
                    rejections.append(RowRejection(row, str(exc)))
                continue
            records.append(PassRecord(tag, t_ns, weight, row))
    report = ImportReport(
        path=os.fspath(path),
        n_rows=n_rows,
        n_imported=len(records),
        n_rejected=n_rejected,
        rejections=tuple(rejections),
    )
    return records, report


def group_by_tag(records: list[PassRecord]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-animal arrays for :func:`services.store.history.filter_history`.

    Parameters
    ----------
    records : list of PassRecord
        Imported passes, any order, any number of tags.

    Returns
    -------
    dict of str to (ndarray, ndarray)
        For each tag, in order of first appearance: pass times in seconds since the epoch
        (float64, shape (n,)) and weights in kg (shape (n,)), in file order.
    """
    by_tag: dict[str, list[PassRecord]] = {}
    for r in records:
        by_tag.setdefault(r.tag, []).append(r)
    return {
        tag: (
            np.array([r.t_ns for r in recs], dtype=np.int64) / 1e9,
            np.array([r.weight_kg for r in recs], dtype=float),
        )
        for tag, recs in by_tag.items()
    }
