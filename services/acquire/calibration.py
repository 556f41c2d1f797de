"""Zero and span calibration of a raw-counts load-cell input, stored in a TOML file section.

A load-cell amplifier that prints raw counts ``c`` is linear over its range:
``weight_kg = (c - offset_counts) * kg_per_count``. Zero calibration measures ``offset_counts``
with the platform empty; span calibration measures ``kg_per_count`` with a known mass on it.

The section is written by this module (``tomllib`` only reads) in a minimal TOML subset: one
table header and ``key = value`` lines with floats and offset date-times. The rest of the file is
kept as it was.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

__all__ = [
    "Calibration",
    "calibrate_span",
    "calibrate_zero",
    "load_calibration",
    "save_calibration",
]


@dataclass(frozen=True)
class Calibration:
    """Linear counts-to-kg calibration.

    Attributes
    ----------
    offset_counts : float
        Counts with the platform empty.
    kg_per_count : float
        Scale factor, kg per count (finite, non-zero; negative when the cell is wired reversed).
    zero_t : datetime or None
        When the zero was measured (timezone-aware, UTC), None if never.
    span_t : datetime or None
        When the span was measured (timezone-aware, UTC), None if never.
    """

    offset_counts: float
    kg_per_count: float
    zero_t: datetime | None = None
    span_t: datetime | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.offset_counts):
            raise ValueError(f"offset_counts must be finite, got {self.offset_counts}")
        if not math.isfinite(self.kg_per_count) or self.kg_per_count == 0:
            raise ValueError(f"kg_per_count must be finite and non-zero, got {self.kg_per_count}")
        for name in ("zero_t", "span_t"):
            t = getattr(self, name)
            if t is not None and (not isinstance(t, datetime) or t.utcoffset() is None):
                raise ValueError(f"{name} must be a timezone-aware datetime or None, got {t!r}")

    def to_kg(self, counts: float | np.ndarray) -> float | np.ndarray:
        """Convert counts (scalar or array of any shape) to kg."""
        return (np.asarray(counts, dtype=float) - self.offset_counts) * self.kg_per_count


def _mean_counts(counts_samples: np.ndarray | list[float], what: str) -> float:
    x = np.asarray(counts_samples, dtype=float).ravel()
    if x.size < 2:
        raise ValueError(f"{what} needs at least 2 samples, got {x.size}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what} samples must be finite")
    return float(np.mean(x))


def _now(now: datetime | None) -> datetime:
    return datetime.now(UTC).replace(microsecond=0) if now is None else now


def calibrate_zero(
    counts_samples: np.ndarray | list[float],
    cal: Calibration | None = None,
    *,
    now: datetime | None = None,
) -> Calibration:
    """Zero calibration: the mean counts of the empty platform become the offset.

    Parameters
    ----------
    counts_samples : array_like, shape (n,)
        Raw counts with nothing on the platform, n >= 2.
    cal : Calibration, optional
        Previous calibration whose span (``kg_per_count``, ``span_t``) is kept. Without it the
        span is 1 kg per count and ``span_t`` None (uncalibrated span).
    now : datetime, optional
        Timestamp to record (timezone-aware); default the current UTC time.

    Returns
    -------
    Calibration
        With the new ``offset_counts`` and ``zero_t``.

    Raises
    ------
    ValueError
        Fewer than 2 samples or non-finite samples.
    """
    offset = _mean_counts(counts_samples, "zero calibration")
    if cal is None:
        return Calibration(offset, 1.0, _now(now), None)
    return replace(cal, offset_counts=offset, zero_t=_now(now))


def calibrate_span(
    counts_samples: np.ndarray | list[float],
    known_kg: float,
    cal: Calibration,
    *,
    now: datetime | None = None,
) -> Calibration:
    """Span calibration: a known mass on the platform fixes ``kg_per_count``.

    Parameters
    ----------
    counts_samples : array_like, shape (n,)
        Raw counts with the known mass on the platform, n >= 2.
    known_kg : float
        The mass, kg (> 0).
    cal : Calibration
        Calibration holding the zero (``offset_counts``) measured before.
    now : datetime, optional
        Timestamp to record (timezone-aware); default the current UTC time.

    Returns
    -------
    Calibration
        With ``kg_per_count = known_kg / (mean(counts) - offset_counts)`` and ``span_t``.

    Raises
    ------
    ValueError
        ``known_kg`` not > 0, bad samples, or loaded counts equal to the zero.
    """
    if not (math.isfinite(known_kg) and known_kg > 0):
        raise ValueError(f"known_kg must be finite and > 0, got {known_kg}")
    loaded = _mean_counts(counts_samples, "span calibration")
    delta = loaded - cal.offset_counts
    if delta == 0:
        raise ValueError(
            f"span counts equal the zero ({cal.offset_counts}): is the mass on the platform?"
        )
    return replace(cal, kg_per_count=known_kg / delta, span_t=_now(now))


_SECTION = re.compile(r"^[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)*$")
_HEADER = re.compile(r"^\s*\[")


def _check_section(section: str) -> None:
    if not _SECTION.match(section):
        raise ValueError(
            f"section must be dotted bare TOML keys (letters, digits, _ and -), got {section!r}"
        )


def _toml_time(t: datetime) -> str:
    return t.astimezone(UTC).isoformat().replace("+00:00", "Z")


def save_calibration(path: str | os.PathLike[str], cal: Calibration, section: str = "calibration"):
    """Write ``cal`` as table ``[section]`` of a TOML file, keeping the rest of the file.

    An existing table of that name (up to the next table header) is replaced; otherwise the table
    is appended. The file is replaced atomically.

    Parameters
    ----------
    path : str or path-like
        TOML file, created if missing.
    cal : Calibration
        Calibration to store.
    section : str
        Table name, dotted bare keys (e.g. ``acquire.calibration``).

    Raises
    ------
    ValueError
        Invalid section name.
    """
    _check_section(section)
    path = Path(path)
    lines = path.read_text(encoding="utf-8").splitlines() if path.exists() else []
    kept: list[str] = []
    inside = False
    for line in lines:
        if _HEADER.match(line):
            inside = line.strip() == f"[{section}]"
            if inside:
                continue
        if not inside:
            kept.append(line)
    while kept and not kept[-1].strip():
        kept.pop()
    table = [f"[{section}]"]
    # repr() of a finite float is a valid TOML float and round-trips exactly.
    table.append(f"offset_counts = {cal.offset_counts!r}")
    table.append(f"kg_per_count = {cal.kg_per_count!r}")
    for name in ("zero_t", "span_t"):
        t = getattr(cal, name)
        if t is not None:
            table.append(f"{name} = {_toml_time(t)}")
    text = "\n".join(([*kept, ""] if kept else []) + table) + "\n"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def load_calibration(path: str | os.PathLike[str], section: str = "calibration") -> Calibration:
    """Read a calibration from table ``[section]`` of a TOML file.

    Parameters
    ----------
    path : str or path-like
        TOML file.
    section : str
        Table name, dotted bare keys.

    Returns
    -------
    Calibration

    Raises
    ------
    FileNotFoundError
        No such file.
    KeyError
        The table or a required key is missing.
    ValueError
        Invalid values or invalid TOML (``tomllib.TOMLDecodeError`` is a ``ValueError``).
    """
    _check_section(section)
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    table = doc
    for key in section.split("."):
        if not isinstance(table, dict) or key not in table:
            raise KeyError(f"no [{section}] table in {os.fspath(path)}")
        table = table[key]
    for key in ("offset_counts", "kg_per_count"):
        if key not in table:
            raise KeyError(f"[{section}] in {os.fspath(path)} has no {key}")
    return Calibration(
        float(table["offset_counts"]),
        float(table["kg_per_count"]),
        table.get("zero_t"),
        table.get("span_t"),
    )
