"""The herd weight database: weighings, cows, herd imports (SQLite, WAL mode, migrations).

A weighing is keyed by ``(scale, crossing_index, t_ns)``: a weight received twice (a
restarted service, a replay of history) is stored once.
"""

from __future__ import annotations

import csv
import math
import sqlite3
import statistics
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

MIGRATIONS: tuple[str, ...] = (
    # 1: the first schema.
    """
    CREATE TABLE cows (
        tag TEXT PRIMARY KEY,
        reference_weight_kg REAL,
        reference_t_ns INTEGER,
        note TEXT NOT NULL DEFAULT ''
    );
    CREATE TABLE herd_imports (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        file TEXT NOT NULL,
        t_ns INTEGER NOT NULL,
        rows_accepted INTEGER NOT NULL,
        rows_rejected INTEGER NOT NULL
    );
    CREATE TABLE weighings (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        tag TEXT,
        t_ns INTEGER NOT NULL,
        scale TEXT NOT NULL,
        crossing_index INTEGER NOT NULL,
        weight_kg REAL,
        uncertainty_kg REAL,
        method TEXT NOT NULL,
        status TEXT NOT NULL,
        crowded INTEGER NOT NULL DEFAULT 0,
        recording TEXT NOT NULL DEFAULT '',
        source TEXT NOT NULL DEFAULT 'live',
        UNIQUE (scale, crossing_index, t_ns)
    );
    CREATE INDEX weighings_tag_t ON weighings (tag, t_ns);
    """,
)

HERD_COLUMNS = ("tag", "reference_weight_kg")


@dataclass(frozen=True)
class Weighing:
    """One stored weighing (see the ``weighings`` table)."""

    tag: str | None
    t_ns: int
    scale: str
    crossing_index: int
    weight_kg: float | None
    uncertainty_kg: float | None
    method: str
    status: str
    crowded: bool = False
    recording: str = ""
    source: str = "live"


class Database:
    """A SQLite herd database, migrated to the newest schema on open.

    Parameters
    ----------
    path : str or Path
        Database file (created with its folder).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._con = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._con.execute("PRAGMA journal_mode=WAL")
        self._con.execute("PRAGMA synchronous=NORMAL")
        self._con.execute("PRAGMA busy_timeout=5000")
        self._migrate()

    def _migrate(self) -> None:
        version = self._con.execute("PRAGMA user_version").fetchone()[0]
        if version > len(MIGRATIONS):
            raise RuntimeError(
                f"{self.path} has schema version {version}, newer than this walkweigh "
                f"({len(MIGRATIONS)}): upgrade walkweigh")
        for n, sql in enumerate(MIGRATIONS[version:], start=version + 1):
            self._con.executescript(f"BEGIN; {sql}; PRAGMA user_version={n}; COMMIT;")

    @property
    def schema_version(self) -> int:
        """Current schema version."""
        return int(self._con.execute("PRAGMA user_version").fetchone()[0])

    def close(self) -> None:
        """Close the connection."""
        self._con.close()

    def add_weighings(self, rows: Iterable[Weighing]) -> int:
        """Insert weighings, ignoring ones already stored; return how many were new."""
        data = [(w.tag, w.t_ns, w.scale, w.crossing_index, w.weight_kg, w.uncertainty_kg, w.method,
                 w.status, int(w.crowded), w.recording, w.source) for w in rows]
        before = self._con.total_changes
        with self._con:
            self._con.executemany(
                "INSERT OR IGNORE INTO weighings (tag, t_ns, scale, crossing_index, weight_kg,"
                " uncertainty_kg, method, status, crowded, recording, source)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", data)
        return self._con.total_changes - before

    def weighings(self, tag: str | None = None, since_ns: int | None = None) -> list[Weighing]:
        """Stored weighings in time order, for one cow or all."""
        sql = ("SELECT tag, t_ns, scale, crossing_index, weight_kg, uncertainty_kg, method, status,"
               " crowded, recording, source FROM weighings WHERE 1=1")
        params: list[object] = []
        if tag is not None:
            sql += " AND tag = ?"
            params.append(tag)
        if since_ns is not None:
            sql += " AND t_ns >= ?"
            params.append(since_ns)
        sql += " ORDER BY t_ns, id"
        return [Weighing(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], bool(r[8]), r[9], r[10])
                for r in self._con.execute(sql, params)]

    def set_reference(self, tag: str, weight_kg: float, t_ns: int | None = None) -> None:
        """Record a cow's reference weight (from a herd file)."""
        with self._con:
            self._con.execute(
                "INSERT INTO cows (tag, reference_weight_kg, reference_t_ns) VALUES (?, ?, ?)"
                " ON CONFLICT(tag) DO UPDATE SET reference_weight_kg = excluded.reference_weight_kg,"
                " reference_t_ns = excluded.reference_t_ns",
                (tag, weight_kg, t_ns if t_ns is not None else time.time_ns()))

    def reference_weight(self, tag: str, recent: int = 5) -> tuple[float | None, str]:
        """A cow's reference weight: the median of her latest good weighings, else the herd file.

        Returns
        -------
        weight_kg : float or None
        source : str
            ``"history"``, ``"herd"`` or ``"unknown"``.
        """
        rows = self._con.execute(
            "SELECT weight_kg FROM weighings WHERE tag = ? AND status = 'ok' AND weight_kg IS NOT NULL"
            " ORDER BY t_ns DESC LIMIT ?", (tag, recent)).fetchall()
        if rows:
            return float(statistics.median(r[0] for r in rows)), "history"
        row = self._con.execute(
            "SELECT reference_weight_kg FROM cows WHERE tag = ?", (tag,)).fetchone()
        if row and row[0] is not None:
            return float(row[0]), "herd"
        return None, "unknown"

    def import_herd(self, path: str | Path) -> tuple[int, list[str]]:
        """Import a herd file (``tag,reference_weight_kg``); return accepted rows and rejections.

        Raises
        ------
        ValueError
            The header lacks a required column.
        """
        refs, problems = read_herd_csv(path)
        for tag, kg in refs.items():
            self.set_reference(tag, kg)
        with self._con:
            self._con.execute(
                "INSERT INTO herd_imports (file, t_ns, rows_accepted, rows_rejected) VALUES (?, ?, ?, ?)",
                (str(path), time.time_ns(), len(refs), len(problems)))
        return len(refs), problems


def read_herd_csv(path: str | Path) -> tuple[dict[str, float], list[str]]:
    """Read ``HERD.csv`` (header ``tag,reference_weight_kg``).

    Returns
    -------
    refs : dict[str, float]
        Reference weight by tag.
    problems : list[str]
        One line per rejected row (row number and reason).

    Raises
    ------
    ValueError
        A required column is missing from the header.
    """
    refs: dict[str, float] = {}
    problems: list[str] = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in HERD_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{path}: herd file lacks column(s) {', '.join(missing)}; "
                             f"header is {','.join(header) or '(empty)'}; "
                             f"expected {','.join(HERD_COLUMNS)}")
        for n, row in enumerate(reader, start=2):
            row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
            tag = row.get("tag", "")
            try:
                kg = float(row.get("reference_weight_kg", ""))
            except ValueError:
                problems.append(f"row {n}: weight {row.get('reference_weight_kg')!r} is not a number")
                continue
            if not tag:
                problems.append(f"row {n}: empty tag")
            elif not math.isfinite(kg) or kg <= 0:
                problems.append(f"row {n}: weight {kg} is not a positive finite number")
            else:
                refs[tag] = kg
    return refs, problems
