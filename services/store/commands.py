"""Farmer-facing commands on the herd database: ``cows``, ``export``, ``weighings import``.

``walkweigh cows`` prints one line a cow (latest daily weight, 7-day trend, ongoing loss
alert); ``walkweigh cows TAG`` her history day by day (``--passes`` every pass with its flag).
``walkweigh export --csv FILE`` writes every pass with the history filter's flag and weight;
``walkweigh weighings import FILE.csv`` loads another system's per-pass weighings (source
``import``; importing a file twice stores its rows once). Long operations report progress on
standard error.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TextIO

from services.store.db import Database, Weighing
from services.store.reports import CowReport, cow_report, herd_reports, history_message, latest_message
from services.store.weighings_csv import read_weighings_csv
from shared import messages as m
from shared.service import add_common_args, settings_from_args

#: Rows written to the database per transaction while importing.
_IMPORT_BATCH = 500
EXPORT_COLUMNS = ("tag", "time_utc", "t_ns", "weight_kg", "status", "method", "source", "flag",
                  "outlier_prob", "filtered_kg", "smoothed_kg", "scale", "crossing_index")


class _Progress:
    """``label: done/total`` on standard error, at most twice a second, and once at the end."""

    def __init__(self, label: str, stream: TextIO | None = None, every_s: float = 0.5) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.every_s = every_s
        self._last = -math.inf

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if done < total and now - self._last < self.every_s:
            return
        self._last = now
        print(f"{self.label}: {done}/{total}", file=self.stream, flush=True)


def _open_db(args: argparse.Namespace, environ: Mapping[str, str]) -> Database:
    return Database(settings_from_args(args, environ).store.database_path())


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def _csv_num(x: float) -> str:
    """A kg value for CSV: 3 decimals, empty when unknown (NaN before the first good pass)."""
    return f"{float(x):.3f}" if math.isfinite(x) else ""


def _utc(t_ns: int) -> str:
    return _dt.datetime.fromtimestamp(t_ns / 1e9, _dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _herd_line(r: CowReport) -> str:
    alert = r.current_alert()
    alert_text = (f"LOSS {alert.loss_fraction:.1%} since {alert.start_day}" if alert else
                  f"{len(r.alerts)} past alert(s)" if r.alerts else "")
    last = _utc(r.passes[-1].t_ns) if r.passes else "never weighed"
    return (f"{r.tag:<18} {_fmt(r.latest_kg, '8.1f')} kg  {_fmt(r.trend_kg_per_day, '+7.2f')} kg/d  "
            f"{len(r.passes):5d} passes  last {last}  {alert_text}").rstrip()


def _cmd_cows(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    db = _open_db(args, environ)
    tz = args.tz_offset_h * 3600.0
    try:
        if args.tag is None:
            reports = list(herd_reports(db, tz, progress=_Progress("filtering cows")))
            if args.json:
                print(m.encode(m.HerdLatest(
                    seq=0, t_ns=time.time_ns(), cows=[latest_message(r) for r in reports])).decode())
                return 0
            print(f"{'tag':<18} {'latest':>8}     {'trend 7 d':>9}        passes")
            for r in reports:
                print(_herd_line(r))
            return 0
        r = cow_report(db, args.tag, tz)
    finally:
        db.close()
    if not r.passes and r.reference_kg is None:
        print(f"walkweigh cows: no cow {args.tag} in {db.describe()}", file=sys.stderr)
        return 1
    if args.json:
        print(m.encode(history_message(r, time.time_ns())).decode())
        return 0
    if args.plot:
        from services.store.plot import plot_cow

        try:
            print(f"drew {plot_cow(r, args.plot)}", file=sys.stderr)
        except ValueError as exc:
            print(f"walkweigh cows: {exc}", file=sys.stderr)
            return 1
    print(f"cow {r.tag}: {len(r.passes)} passes, {r.outliers} flagged; "
          f"herd reference {_fmt(r.reference_kg, '.1f')} kg; "
          f"latest {_fmt(r.latest_kg, '.1f')} kg, trend {_fmt(r.trend_kg_per_day, '+.2f')} kg/day")
    for d in r.days:
        print(f"  {d.day}  {d.robust_kg:8.1f} kg  {d.n_passes:3d} pass(es)")
    for a in r.alerts:
        print(f"  ALERT {a.start_day} .. {a.end_day}: {a.start_kg:.1f} -> {a.end_kg:.1f} kg "
              f"({a.loss_fraction:.1%} lost)")
    if args.passes and r.history is not None:
        for w, flag, kg in zip(r.passes, r.history.flags, r.history.filtered_kg, strict=True):
            print(f"  {_utc(w.t_ns)}  {w.weight_kg:8.1f} kg  {flag:<7}  filtered {_fmt(kg, '.1f')} kg"
                  f"  {w.status} {w.source}")
    return 0


def export_csv(db: Database, out: TextIO, tz_offset_s: float = 0.0,
               progress: _Progress | None = None) -> int:
    """Write every pass with a weight, with its history flag and filtered weight; return rows.

    Columns are :data:`EXPORT_COLUMNS`; weights in kg, ``filtered_kg`` the causal estimate
    after the pass, ``smoothed_kg`` the two-sided one.
    """
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(EXPORT_COLUMNS)
    rows = 0
    for r in herd_reports(db, tz_offset_s, progress=progress):
        if r.history is None:
            continue
        h = r.history
        for i, w in enumerate(r.passes):
            writer.writerow((
                w.tag, _utc(w.t_ns), w.t_ns, w.weight_kg, w.status, w.method, w.source,
                h.flags[i], f"{h.outlier_prob[i]:.4f}", _csv_num(h.filtered_kg[i]),
                _csv_num(h.smoothed_kg[i]), w.scale, w.crossing_index))
            rows += 1
    return rows


def _cmd_export(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    db = _open_db(args, environ)
    try:
        with open(args.csv, "w", newline="") as f:
            n = export_csv(db, f, args.tz_offset_h * 3600.0, _Progress("exporting cows"))
    except OSError as exc:
        print(f"walkweigh export: {exc}", file=sys.stderr)
        return 2
    finally:
        db.close()
    print(f"{args.csv}: {n} passes")
    return 0


def import_weighings(db: Database, path: str | Path, tag_col: str, weight_col: str, time_col: str,
                     time_format: str | None = None, delimiter: str = ",",
                     progress: _Progress | None = None) -> tuple[int, int, str]:
    """Import another system's per-pass weighings; return (rows read, rows new, summary line).

    Each row becomes a weighing of source ``import`` on scale ``import:<file name>``, keyed by
    its row number, so importing the same file again adds nothing.

    Raises
    ------
    ValueError
        The header lacks a column (the message lists those present).
    """
    records, report = read_weighings_csv(path, tag_col, weight_col, time_col, time_format, delimiter)
    scale = f"import:{Path(path).name}"
    new = 0
    for start in range(0, len(records), _IMPORT_BATCH):
        chunk = records[start:start + _IMPORT_BATCH]
        new += db.add_weighings(
            Weighing(tag=r.tag, t_ns=r.t_ns, scale=scale, crossing_index=r.source_row,
                     weight_kg=r.weight_kg, uncertainty_kg=None, method="import", status="ok",
                     source="import") for r in chunk)
        if progress is not None:
            progress(start + len(chunk), len(records))
    return len(records), new, report.summary()


def _cmd_weighings_import(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    db = _open_db(args, environ)
    try:
        n, new, summary = import_weighings(
            db, args.file, args.tag_col, args.weight_col, args.time_col, args.time_format,
            args.delimiter, _Progress("importing rows"))
    except (ValueError, OSError) as exc:
        print(f"walkweigh weighings import: {exc}", file=sys.stderr)
        return 2
    finally:
        db.close()
    print(summary)
    print(f"{new} new weighing(s) stored in {db.describe()}, {n - new} already there")
    return 0


def add_parsers(subparsers: argparse._SubParsersAction) -> None:
    """Add ``cows``, ``export`` and ``weighings`` to the ``walkweigh`` parser."""
    p = subparsers.add_parser(
        "cows", help="the herd's latest weights, trends and alerts (or one cow's history)")
    add_common_args(p)
    p.add_argument("tag", nargs="?", help="one cow: her history day by day")
    p.add_argument("--passes", action="store_true", help="with TAG: every pass, its flag and filtered weight")
    p.add_argument("--json", action="store_true", help="the same as the Zenoh query replies (JSON)")
    p.add_argument("--plot", metavar="FILE.png", help="with TAG: draw her passes, trajectory and alerts")
    p.add_argument("--tz-offset-h", type=float, default=0.0,
                   help="farm time minus UTC, hours: where a day starts (default %(default)s)")
    p.set_defaults(func=_cmd_cows)

    p = subparsers.add_parser("export", help="every pass with its history flag and filtered weight")
    add_common_args(p)
    p.add_argument("--csv", required=True, metavar="FILE", help="CSV file to write")
    p.add_argument("--tz-offset-h", type=float, default=0.0, help="farm time minus UTC, hours")
    p.set_defaults(func=_cmd_export)

    w = subparsers.add_parser("weighings", help="per-pass weighings from other systems")
    ws = w.add_subparsers(dest="weighings_command", required=True, metavar="ACTION")
    p = ws.add_parser("import", help="import a CSV of per-pass weighings (source 'import')")
    add_common_args(p)
    p.add_argument("file", help="CSV file with a header row")
    p.add_argument("--tag-col", default="tag", help="tag column (default %(default)s)")
    p.add_argument("--weight-col", default="weight_kg", help="weight column, kg (default %(default)s)")
    p.add_argument("--time-col", default="t", help="time column (default %(default)s)")
    p.add_argument("--time-format", help="strptime format; default: epoch seconds or ISO 8601")
    p.add_argument("--delimiter", default=",", help="field separator (default %(default)r)")
    p.set_defaults(func=_cmd_weighings_import)
