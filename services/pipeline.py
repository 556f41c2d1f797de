"""The offline pipeline: CSV import to MCAP, and ``process`` (segment + estimate, no bus).

``process`` runs the same cores as the live services, fed in time order: the segment core's
result depends only on timestamps, so the offline weights equal the live ones. The references
follow the store's rule (``ReferenceBook``): her latest good weighings in the recording, else
the herd file.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.estimate.weigh import resolve_method, use_models, weigh
from services.segment.crossings import Crossing
from services.segment.stream import SegmentStream
from services.store.db import RECENT_WEIGHINGS, reference_of
from shared import messages as m
from shared.config import Settings
from shared.keys import KEYS
from shared.recording import McapWriter, ReadReport, SampleArrays, raw_inputs

log = logging.getLogger("walkweigh.pipeline")

#: Most samples ``process`` hands the segmenter at once (5 min at 100 Hz).
_CHUNK_SAMPLES = 30_000

SAMPLE_COLUMNS = ("t", "force_kg")
RFID_COLUMNS = ("t", "tag")
#: What an RFID log writes when no tag is in range: nothing, a null, or a zero ID (thesis §4.1:
#: "all other recorded values of ID were zero"; a 15-digit FDX-B number is never all zeros).
_NO_TAG = re.compile(r"|null|none|nan|[+-]?0+(\.0*)?|[+-]?\.0+", re.IGNORECASE)
#: Times an MCAP log time can hold: unsigned 64-bit ns, kept to int64 (years 1970 to 2262), s.
MAX_TIME_S = (2**63 - 1) / 1e9


@dataclass
class ImportReport:
    """What ``import-csv`` accepted and rejected."""

    samples: int = 0
    tags: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    #: samples whose time equalled the one before and was spread (see ``spread_repeated_times``)
    times_spread: int = 0
    examples: list[str] = field(default_factory=list)

    def reject(self, reason: str, where: str) -> None:
        """Count one rejected row."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        if len(self.examples) < 10:
            self.examples.append(f"{where}: {reason}")


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    """``(line number, text)`` of a UTF-8 text file, header first.

    Raises
    ------
    ValueError
        The file is not UTF-8 text.
    """
    with open(path, encoding="utf-8") as f:
        try:
            yield from enumerate(f, start=1)
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start} of a "
                             "block)") from None


def _time_problem(t: float) -> str:
    """Why ``t`` (s since the epoch) cannot be a sample time; empty if it can."""
    if not math.isfinite(t):
        return "not finite"
    if not 0.0 <= t < MAX_TIME_S:
        return "out of range"
    return ""


def _check_header(path: Path, line: str, expected: tuple[str, ...]) -> None:
    header = [h.strip().lstrip("\ufeff") for h in line.strip().split(",")]
    if tuple(header) != expected:
        raise ValueError(f"{path}: header is {','.join(header) or '(empty)'!r}; "
                         f"expected exactly {','.join(expected)!r}")


def read_samples_csv(path: str | Path, report: ImportReport) -> tuple[np.ndarray, np.ndarray]:
    """Read ``t,force_kg`` rows; return int64 ns times and float64 kg, in file order.

    Rows that do not parse, have a time that is not finite or not in ``[0, MAX_TIME_S)``, or
    whose time goes backwards are rejected and counted; a non-finite force is kept as NaN (a
    counted invalid sample).

    Raises
    ------
    ValueError
        The header is not ``t,force_kg``, or the file is not UTF-8 text.
    """
    path = Path(path)
    t_s: list[float] = []
    kg: list[float] = []
    lines = _lines(path)
    _check_header(path, next(lines, (1, ""))[1], SAMPLE_COLUMNS)
    last = -math.inf
    for n, line in lines:
        if not line.strip():
            continue
        parts = line.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            t, x = float(parts[0]), float(parts[1])
        except ValueError:
            report.reject("unparsable row", f"{path.name} line {n}")
            continue
        problem = _time_problem(t)
        if problem:
            report.reject(f"time {problem}", f"{path.name} line {n}")
            continue
        if t < last:
            report.reject("time goes backwards", f"{path.name} line {n}")
            continue
        if not math.isfinite(x):
            report.reject("force not finite (kept as NaN)", f"{path.name} line {n}")
            x = math.nan
        last = t
        t_s.append(t)
        kg.append(x)
    t_arr = np.asarray(t_s, dtype=np.float64)
    t_ns = (np.floor(t_arr) * 1e9).astype(np.int64) + np.round((t_arr % 1.0) * 1e9).astype(np.int64)
    t_ns, report.times_spread = spread_repeated_times(t_ns)
    return t_ns, np.asarray(kg, dtype=np.float64)


def spread_repeated_times(t_ns: np.ndarray) -> tuple[np.ndarray, int]:
    """Non-decreasing times with every run of equal ones spread evenly; and how many moved.

    A file whose times are printed coarser than its sample period (0.01 s at 200 Hz) repeats
    times. To the segmenter a step that is not forward is a gap, so each repeat would end the
    crossing. A run of ``k`` equal times is spread evenly over the step to the next time; over
    the median step of the runs instead when that is more than twice as long (a gap follows, which
    stays one), and for the last run.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if t_ns.size < 2:
        return t_ns, 0
    new_run = np.concatenate(([True], np.diff(t_ns) > 0))
    if new_run.all():
        return t_ns, 0
    starts = np.flatnonzero(new_run)
    lengths = np.diff(np.append(starts, t_ns.size))
    steps = np.diff(t_ns[starts]) / lengths[:-1]  # per-sample step of each run but the last
    typical = float(np.median(steps)) if steps.size else 0.0
    run_step = np.append(np.where(steps > 2 * typical, typical, steps), typical)
    offset = np.arange(t_ns.size) - np.repeat(starts, lengths)  # position within its run
    out = t_ns + np.rint(offset * np.repeat(run_step, lengths)).astype(np.int64)
    return out, int(np.count_nonzero(out != t_ns))


def read_rfid_csv(path: str | Path, report: ImportReport) -> list[tuple[int, str]]:
    """Read ``t,tag`` rows; return ``(t_ns, tag)`` sorted by time. Bad rows are counted.

    Raises
    ------
    ValueError
        The header is not ``t,tag``, or the file is not UTF-8 text.
    """
    path = Path(path)
    out: list[tuple[int, str]] = []
    lines = _lines(path)
    _check_header(path, next(lines, (1, ""))[1], RFID_COLUMNS)
    for n, line in lines:
        if not line.strip():
            continue
        parts = [p.strip() for p in line.split(",")]
        try:
            if len(parts) != 2:
                raise ValueError
            t = float(parts[0])
        except ValueError:
            report.reject("unparsable tag row", f"{path.name} line {n}")
            continue
        tag = parts[1]
        problem = _time_problem(t)
        if problem:
            report.reject(f"tag time {problem}", f"{path.name} line {n}")
            continue
        if _NO_TAG.fullmatch(tag):
            report.reject("empty tag (none, null or zero: no tag in range)", f"{path.name} line {n}")
            continue
        out.append((min(int(round(t * 1e9)), 2**63 - 1), tag))
    out.sort()
    return out


def nominal_rate_hz(t_ns: np.ndarray) -> float:
    """Sample rate from the median sample interval (robust to gaps and jitter)."""
    if len(t_ns) < 2:
        return 100.0
    dt = np.diff(t_ns)
    dt = dt[dt > 0]
    if not len(dt):
        return 100.0
    return float(1e9 / np.median(dt))


def import_csv(samples: str | Path, rfid: str | Path | None, out: str | Path, farm: str, scale: str,
               batch: int = 100) -> ImportReport:
    """Convert a samples CSV and an RFID CSV into an MCAP recording like a live one.

    Raises
    ------
    ValueError
        A header is wrong, or the samples file holds no valid sample.
    """
    report = ImportReport()
    t_ns, kg = read_samples_csv(samples, report)
    tags = read_rfid_csv(rfid, report) if rfid else []
    if not len(t_ns):
        raise ValueError(f"{samples}: no valid sample rows")
    rate = nominal_rate_hz(t_ns)
    report.samples, report.tags = len(t_ns), len(tags)
    s_key = KEYS["samples"].expr(farm, scale)
    t_key = KEYS["tags"].expr(farm, scale)
    with McapWriter(Path(out)) as w:
        k = 0
        seq = 0
        for i in range(0, len(t_ns), batch):
            j = min(i + batch, len(t_ns))
            while k < len(tags) and tags[k][0] <= t_ns[j - 1]:
                w.write_message(t_key, m.TagRead(seq=k, t_ns=tags[k][0], scale=scale, tag=tags[k][1],
                                                 raw=tags[k][1]))
                k += 1
            w.write_message(s_key, m.SampleBatch(
                seq=seq, t_ns=int(t_ns[i]), scale=scale, rate_hz=rate,
                sample_t_ns=t_ns[i:j].tolist(), force_kg=kg[i:j].tolist(), first_index=i),
                log_time_ns=int(t_ns[j - 1]))
            seq += 1
        for k2 in range(k, len(tags)):
            w.write_message(t_key, m.TagRead(seq=k2, t_ns=tags[k2][0], scale=scale, tag=tags[k2][1],
                                             raw=tags[k2][1]))
    return report


@dataclass(frozen=True)
class ProcessedCrossing:
    """One crossing with its weight, as ``process`` writes it."""

    crossing: Crossing
    weight_kg: float | None
    uncertainty_kg: float | None
    status: str
    method: str

    def record(self) -> dict[str, object]:
        """The public JSON object (``walkweigh process`` output contract)."""
        return m.weight_record(tag=self.crossing.tag, t_ns=int(self.crossing.t_off_ns),
                               weight_kg=self.weight_kg, status=self.status, method=self.method,
                               uncertainty_kg=self.uncertainty_kg)


class ReferenceBook:
    """Reference weights as the store gives them live, for ``process`` offline.

    A cow's reference is the median of her latest ``RECENT_WEIGHINGS`` weighings with status
    ``ok`` so far in the recording, else the herd file's (:func:`services.store.db.reference_of`).
    So a crowded pass of a cow with no herd entry is weighed once she has been weighed alone, as
    live, and a recording of many milkings gets the references a running store would give.

    Parameters
    ----------
    herd : mapping of str to float
        The herd file's reference weights, kg.
    """

    def __init__(self, herd: Mapping[str, float]) -> None:
        self._herd = dict(herd)
        self._recent: dict[str, deque[float]] = {}

    def __call__(self, tag: str) -> float | None:
        """Her reference weight, kg, or ``None``."""
        return reference_of(self._recent.get(tag, ()), self._herd.get(tag))[0]

    def record(self, tag: str | None, weight_kg: float | None, status: str) -> None:
        """Take a weighing into her history (a tagged weight with status ``ok`` only)."""
        if tag is not None and weight_kg is not None and status == "ok":
            self._recent.setdefault(tag, deque(maxlen=RECENT_WEIGHINGS)).append(weight_kg)


RawEvent = tuple[str, object]


def raw_events(path: str | Path, report: ReadReport | None = None) -> Iterator[RawEvent]:
    """Samples and tags of a recording in time order: ``("samples", SampleArrays)`` / ``("tag", TagRead)``.

    See :func:`shared.recording.raw_inputs` (first scale only; foreign and bad messages skipped
    and counted in ``report.skipped``).
    """
    for msg in raw_inputs(path, report, arrays=True):
        yield ("tag", msg) if isinstance(msg, m.TagRead) else ("samples", msg)


def process_events(events: Iterable[RawEvent], settings: Settings,
                   reference_weight: Callable[[str], float | None],
                   stats: dict[str, int] | None = None,
                   learned: dict[str, object] | None = None,
                   learned_from: dict[str, object] | None = None,
                   learned_to: dict[str, object] | None = None) -> Iterator[ProcessedCrossing]:
    """Segment and weigh a time-ordered stream of raw events (the offline pipeline).

    Parameters
    ----------
    events : iterable of (str, message)
        As :func:`raw_events` yields them.
    settings : Settings
        Segment and estimate settings.
    reference_weight : callable
        ``tag -> kg or None``.
    stats : dict, optional
        Filled, once the stream ends, with the segmenter's counts of rejected input:
        ``samples_not_finite`` (NaN/inf samples), ``samples_bridged`` (samples filled in
        holes up to ``max_bridge_s``), ``gaps`` (longer holes, time steps backwards),
        ``stray_tags`` and ``late_tags``; and ``unread_cows`` (cows whose read was missed,
        weighed without a tag in a read cow's section).
    learned : dict, optional
        Filled, once the stream ends, with what the segmenter learned of the scale and the
        herd (:meth:`Segmenter.learned`; left empty if no sample came).
    learned_from : dict, optional
        A learned state to start from (:meth:`Segmenter.learned_state`, as the segment
        service keeps it): the recording is segmented as by a segmenter that had learned it.
    learned_to : dict, optional
        Filled, once the stream ends, with the segmenter's learned state.
    """
    method = resolve_method(settings.estimate.method)
    use_models(settings.estimate.models_dir)
    stream = SegmentStream.from_settings(settings.segment, reference_weight, trace=False,
                                         learned_state=learned_from)

    def weighed(found: list[Crossing]) -> Iterator[ProcessedCrossing]:
        for c in found:
            est = weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, method, c.crowded)
            yield ProcessedCrossing(c, est.weight_kg, est.uncertainty_kg, est.status, est.method)

    # Consecutive batches are fed as one chunk (up to the next tag read): the segmenter gives the
    # same crossings for any chunking, and a few large chunks cost far less than many small ones.
    # The segmenter's windows come from the rate of the first batch, as in the live service.
    chunk_t: list[np.ndarray] = []
    chunk_x: list[np.ndarray] = []
    chunk_n = 0
    rate: float | None = None

    def feed() -> list[Crossing]:
        nonlocal chunk_n
        if not chunk_n:
            return []
        t, x = np.concatenate(chunk_t), np.concatenate(chunk_x)
        chunk_t.clear()
        chunk_x.clear()
        chunk_n = 0
        assert rate is not None
        return stream.samples(t, x, rate)

    for _kind, msg in events:
        if isinstance(msg, m.SampleBatch | SampleArrays):
            if isinstance(msg, m.SampleBatch):
                t, x = np.asarray(msg.sample_t_ns, np.int64), np.asarray(msg.force_kg, np.float64)
            else:
                t, x = msg.t_ns, msg.force_kg
            if rate is None:
                rate = m.observed_rate_hz(t, msg.rate_hz)
            chunk_t.append(t)
            chunk_x.append(x)
            chunk_n += t.size
            if chunk_n >= _CHUNK_SAMPLES:
                yield from weighed(feed())
        elif isinstance(msg, m.TagRead):
            yield from weighed(feed())
            yield from weighed(stream.tag(msg.t_ns, msg.tag))
    yield from weighed(feed())
    yield from weighed(stream.flush())
    if stats is not None:
        stats.update(segmenter_counts(stream))
    if learned is not None and stream.segmenter is not None:
        learned.update(stream.segmenter.learned())
    if learned_to is not None:
        learned_to.update(stream.learned_state() or {})


def segmenter_counts(stream: SegmentStream) -> dict[str, int]:
    """The segmenter's counts of rejected input (all zero before the first batch)."""
    seg = stream.segmenter
    if seg is None:
        return dict.fromkeys(("samples_not_finite", "samples_bridged", "gaps", "stray_tags",
                              "late_tags", "unread_cows"), 0)
    return seg.counts()


def process_file(path: str | Path, settings: Settings, herd: dict[str, float],
                 out: str | Path | None,
                 learned: dict[str, object] | None = None,
                 learned_from: dict[str, object] | None = None,
                 learned_to: dict[str, object] | None = None) -> list[ProcessedCrossing]:
    """``walkweigh process``: weigh every crossing of a recording, write JSON lines.

    ``learned``, ``learned_from``, ``learned_to``: see :func:`process_events`.
    """
    report = ReadReport()
    book = ReferenceBook(herd)
    results = []
    # process_events hands over each crossing before it reads on: a cow's next pass is judged
    # with her earlier weighings, as the store gives them live
    for r in process_events(raw_events(path, report), settings, book, learned=learned,
                            learned_from=learned_from, learned_to=learned_to):
        book.record(r.crossing.tag, r.weight_kg, r.status)
        results.append(r)
    if report.truncated:
        log.warning("%s was truncated (%s): processed what was readable", path, report.error)
    if report.skipped:
        log.warning("%s: %d messages skipped (foreign schema or encoding, or undecodable)",
                    path, report.skipped)
    if out is not None:
        with open(out, "w") as f:
            for r in results:
                f.write(json.dumps(r.record()) + "\n")
    return results
