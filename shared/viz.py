"""Rerun logging of what crosses the walkweigh bus: entity paths, bulk logging, the blueprint.

One timeline, ``sample_time`` (absolute, ns since the epoch): every message is placed at its
source time (``t_ns``, or each sample's own time), so a live session and a recording give the
same picture. Entity paths mirror the key names (``shared/keys.py``): what arrives on
``walkweigh/<farm>/<scale>/raw/samples`` is logged under that path, one child per quantity.

==============================================  ==========================================
entity (below ``walkweigh/<farm>/<scale>/``)    what
==============================================  ==========================================
``raw/samples/force_kg``                        raw force, kg (line)
``raw/tags`` / ``raw/tags/read``                RFID reads: text line / marker at 0 kg
``trace/detector/filtered_kg``                  zero-frequency filtered force, kg (§5.1)
``trace/detector/detector``                     transient detector curve (Fig. 5.4)
``trace/detector/transients``                   transient markers on the filtered force
``crossings``                                   one text line per crossing
``crossings/chosen``                            state lane: the chosen interval, labelled
                                                with the tag, coloured by status
``crossings/section/even``, ``.../odd``         state lanes: each crossing's section,
                                                labelled with its stages, coloured
                                                crowded/single (alternating lanes, so a
                                                crowded pair shows as two overlapping bars)
``crossings/chosen_kg/<status>``                the raw force of each chosen interval
``weights`` / ``weights/<tag>``                 text line per weight / series per cow, kg
``health/<service>``                            health reports (text)
==============================================  ==========================================

Every ``send_*`` function logs any number of messages with ``send_columns`` (one call per
entity, no Python loop over samples), so the same code logs one live message or a whole day.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import chain

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from shared import messages as m
from shared.keys import KEYS

#: The one timeline: source time of the samples, ns since the epoch.
TIMELINE = "sample_time"

#: Colours (RGBA) of crossing and weight statuses.
STATUS_COLORS: dict[str, int] = {
    "ok": 0x2E7D32FF,
    "long": 0xEF6C00FF,
    "unweighable": 0xC62828FF,
    "low_confidence": 0xF9A825FF,
    "out_of_training_range": 0x6A1B9AFF,
}
_OTHER_COLOR = 0x757575FF
_CROWDED_COLOR = 0xD84315FF
_SINGLE_COLOR = 0x1565C0FF
_RAW_COLOR = 0x9E9E9EFF
_FILTERED_COLOR = 0x1565C0FF
_DETECTOR_COLOR = 0x6A1B9AFF
_TRANSIENT_COLOR = 0xD81B60FF
_TAG_COLOR = 0x00838FFF
#: How much filtered force is kept to place late transient markers on, ns.
_MARKER_HISTORY_NS = 60_000_000_000
#: State value that hides a lane (between intervals).
_IDLE = ""


@dataclass(frozen=True)
class ScalePaths:
    """Entity paths of one scale, derived from the key table.

    Attributes
    ----------
    farm, scale : str
        Namespace of the keys.
    """

    farm: str
    scale: str

    @property
    def root(self) -> str:
        """``walkweigh/<farm>/<scale>``: the origin of the blueprint's views."""
        return f"walkweigh/{self.farm}/{self.scale}"

    def key(self, name: str, **fields: str) -> str:
        """The key expression of ``KEYS[name]``, which is also its entity path."""
        return KEYS[name].expr(self.farm, self.scale, **fields)

    @property
    def force(self) -> str:
        """Raw force series."""
        return self.key("samples") + "/force_kg"

    @property
    def tags(self) -> str:
        """RFID read text lines."""
        return self.key("tags")

    @property
    def tag_marker(self) -> str:
        """RFID read markers on the force plot."""
        return self.key("tags") + "/read"

    @property
    def filtered(self) -> str:
        """Filtered force series."""
        return self.key("trace") + "/filtered_kg"

    @property
    def detector(self) -> str:
        """Transient detector curve."""
        return self.key("trace") + "/detector"

    @property
    def transients(self) -> str:
        """Transient markers."""
        return self.key("trace") + "/transients"

    @property
    def crossings(self) -> str:
        """Crossing text lines."""
        return self.key("crossings")

    @property
    def chosen(self) -> str:
        """State lane of the chosen intervals."""
        return self.key("crossings") + "/chosen"

    def section(self, index: int) -> str:
        """State lane of a crossing's section (alternating between two lanes)."""
        return self.key("crossings") + ("/section/even" if index % 2 == 0 else "/section/odd")

    def chosen_kg(self, status: str) -> str:
        """Raw force of the chosen intervals of one status."""
        return self.key("crossings") + f"/chosen_kg/{_chunk(status)}"

    @property
    def weights(self) -> str:
        """Weight text lines."""
        return self.key("weights")

    def cow(self, tag: str | None) -> str:
        """Weight series of one cow."""
        return self.key("weights") + "/" + (_chunk(tag) if tag else "untagged")

    def health(self, service: str) -> str:
        """Health text lines of one service."""
        return self.key("health", service=_chunk(service))


def _chunk(text: str) -> str:
    """One entity path part: characters that would split or break the path are replaced."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text) or "_"


def paths_for_key(key: str) -> ScalePaths:
    """The scale paths of a concrete key expression ``walkweigh/<farm>/<scale>/...``.

    Raises
    ------
    ValueError
        The key is not in the walkweigh namespace.
    """
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != "walkweigh":
        raise ValueError(f"{key!r} is not a walkweigh/<farm>/<scale>/... key")
    return ScalePaths(parts[1], parts[2])


def _flat(lists: Sequence[Sequence[float | int | None]], dtype: type) -> np.ndarray:
    """Concatenate the per-message lists into one array (``None`` samples become NaN)."""
    return np.asarray(list(chain.from_iterable(lists)), dtype=dtype)


def _time(t_ns: Sequence[int] | np.ndarray) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, timestamp=np.asarray(t_ns, dtype=np.int64).astype("datetime64[ns]"))


def _scalars(rec: rr.RecordingStream, path: str, t_ns: np.ndarray, values: np.ndarray) -> None:
    if len(t_ns):
        rec.send_columns(path, indexes=[_time(t_ns)],
                         columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))


def _texts(rec: rr.RecordingStream, path: str, t_ns: Sequence[int], texts: Sequence[str],
           levels: Sequence[str]) -> None:
    if len(t_ns):
        rec.send_columns(path, indexes=[_time(t_ns)],
                         columns=rr.TextLog.columns(text=list(texts), level=list(levels)))


def send_styles(rec: rr.RecordingStream, p: ScalePaths) -> None:
    """Log the static styles (colours, names, markers) of one scale's series."""
    rec.log(p.force, rr.SeriesLines(colors=_RAW_COLOR, names="raw force", widths=1.0), static=True)
    rec.log(p.filtered, rr.SeriesLines(colors=_FILTERED_COLOR, names="filtered", widths=1.5),
            static=True)
    rec.log(p.detector, rr.SeriesLines(colors=_DETECTOR_COLOR, names="detector", widths=1.5),
            static=True)
    rec.log(p.transients, rr.SeriesPoints(colors=_TRANSIENT_COLOR, names="transient",
                                          markers="Diamond", marker_sizes=6.0), static=True)
    rec.log(p.tag_marker, rr.SeriesPoints(colors=_TAG_COLOR, names="RFID read", markers="Up",
                                          marker_sizes=7.0), static=True)
    for status, color in STATUS_COLORS.items():
        rec.log(p.chosen_kg(status), rr.SeriesLines(colors=color, names=f"chosen ({status})",
                                                    widths=4.0), static=True)


def send_samples(rec: rr.RecordingStream, p: ScalePaths, t_ns: np.ndarray,
                 force_kg: np.ndarray) -> None:
    """Log raw force samples: ``t_ns`` int64 shape (n,), ``force_kg`` float64 shape (n,), kg."""
    _scalars(rec, p.force, t_ns, force_kg)


def send_tags(rec: rr.RecordingStream, p: ScalePaths, reads: Sequence[m.TagRead]) -> None:
    """Log RFID reads: a text line each and a marker at 0 kg on the force plot."""
    if not reads:
        return
    t = [r.t_ns for r in reads]
    _texts(rec, p.tags, t, [f"tag {r.tag} read" + (f" ({r.raw})" if r.raw and r.raw != r.tag else "")
                            for r in reads], ["INFO"] * len(reads))
    _scalars(rec, p.tag_marker, np.asarray(t), np.zeros(len(t)))


@dataclass
class _Lane:
    """The distinct states of one state lane and their colours (its ``StateConfiguration``)."""

    colors: dict[str, int] = field(default_factory=lambda: {_IDLE: 0})

    def config(self) -> rr.StateConfiguration:
        values = list(self.colors)
        return rr.StateConfiguration(values=values, labels=values,
                                     colors=np.asarray(list(self.colors.values()), dtype=np.uint32),
                                     visible=[v != _IDLE for v in values])


@dataclass
class Viz:
    """Logs walkweigh messages to one Rerun recording stream.

    The only state is what the viewer cannot be told once for all: the distinct labels of the
    state lanes (their colour table grows as crossings come), the styles already sent, and the
    latest filtered force (where transient markers are drawn).

    Parameters
    ----------
    rec : rerun.RecordingStream
        The recording to log to.

    Attributes
    ----------
    logged : int
        Messages logged so far.
    """

    rec: rr.RecordingStream
    logged: int = 0
    _styled: set[ScalePaths] = field(default_factory=set)
    _lanes: dict[str, _Lane] = field(default_factory=dict)
    _last_filtered: dict[ScalePaths, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def _paths(self, key: str) -> ScalePaths:
        p = paths_for_key(key)
        if p not in self._styled:
            send_styles(self.rec, p)
            self._styled.add(p)
        return p

    def log(self, key: str, msg: m.Message) -> None:
        """Log one message that arrived on ``key``."""
        self.log_many(key, [msg])

    def log_many(self, key: str, msgs: Sequence[m.Message]) -> None:
        """Log messages of one type that arrived on one ``key``, in bulk."""
        if not msgs:
            return
        p = self._paths(key)
        self.logged += len(msgs)
        first = msgs[0]
        if isinstance(first, m.SampleBatch):
            batches = [b for b in msgs if isinstance(b, m.SampleBatch)]
            t = _flat([b.sample_t_ns for b in batches], np.int64)
            x = _flat([b.force_kg for b in batches], np.float64)
            send_samples(self.rec, p, t, x)
        elif isinstance(first, m.TagRead):
            send_tags(self.rec, p, [r for r in msgs if isinstance(r, m.TagRead)])
        elif isinstance(first, m.DetectorTrace):
            self.traces(p, [d for d in msgs if isinstance(d, m.DetectorTrace)])
        elif isinstance(first, m.Crossing):
            self.crossings(p, [c for c in msgs if isinstance(c, m.Crossing)])
        elif isinstance(first, m.Weight):
            send_weights(self.rec, p, [w for w in msgs if isinstance(w, m.Weight)])
        elif isinstance(first, m.Health):
            send_health(self.rec, p, [h for h in msgs if isinstance(h, m.Health)])

    def traces(self, p: ScalePaths, traces: Sequence[m.DetectorTrace]) -> None:
        """Log detector traces: filtered force, detector curve, transient markers."""
        t = _flat([d.sample_t_ns for d in traces], np.int64)
        f = _flat([d.filtered_kg for d in traces], np.float64)
        det = _flat([d.detector for d in traces], np.float64)
        _scalars(self.rec, p.filtered, t, f)
        _scalars(self.rec, p.detector, t, det)
        tr = np.fromiter((x for d in traces for x in d.transients_t_ns), dtype=np.int64)
        # A transient is reported once the detector has seen the samples after it, so it can
        # come several messages after the samples it lies in: keep the last minute of the
        # filtered curve to put each marker on it.
        t0, f0 = self._last_filtered.get(p, (np.zeros(0, np.int64), np.zeros(0)))
        tt, ff = np.concatenate([t0, t]), np.concatenate([f0, f])
        keep = tt >= tt[-1] - _MARKER_HISTORY_NS if len(tt) else slice(None)
        self._last_filtered[p] = (tt[keep], ff[keep])
        if len(tr):
            # Relative times: epoch ns do not fit a float64 mantissa.
            y = np.interp(tr - tt[0], tt - tt[0], ff) if len(tt) else np.zeros(len(tr))
            _scalars(self.rec, p.transients, np.sort(tr), y[np.argsort(tr)])

    def _lane(self, path: str, items: Iterable[tuple[int, int, str, int]]) -> None:
        """Log ``(start_ns, end_ns, label, colour)`` intervals on a state lane."""
        lane = self._lanes.setdefault(path, _Lane())
        events: list[tuple[int, int, str]] = []
        items = sorted(items)
        for k, (start, end, label, color) in enumerate(items):
            lane.colors.setdefault(label, color)
            events.append((start, 1, label))
            # An interval that the next one starts inside hands the lane over, not to idle.
            if k + 1 == len(items) or items[k + 1][0] > end:
                events.append((end, 0, _IDLE))
        events.sort()
        self.rec.log(path, lane.config(), static=True)
        self.rec.send_columns(path, indexes=[_time([e[0] for e in events])],
                              columns=rr.StateChange.columns(state=[e[2] for e in events]))

    def crossings(self, p: ScalePaths, crossings: Sequence[m.Crossing]) -> None:
        """Log crossings: text lines, the chosen-interval and section lanes, chosen force."""
        if not crossings:
            return
        lines, levels = [], []
        for c in crossings:
            tag = c.tag or "no tag"
            lines.append(
                f"crossing #{c.index} {tag} ({c.tag_source}): {c.status}"
                f"{', crowded' if c.crowded else ''}, stages {'-'.join(c.stages) or '-'}, "
                f"chosen {(c.t_end_ns - c.t_start_ns) / 1e9:.2f} s: {c.reason}")
            levels.append("INFO" if c.status == "ok" else "WARN")
        _texts(self.rec, p.crossings, [c.t_ns for c in crossings], lines, levels)
        self._lane(p.chosen, [
            (c.t_start_ns, c.t_end_ns, f"{c.tag or 'no tag'} {c.status}",
             STATUS_COLORS.get(c.status, _OTHER_COLOR))
            for c in crossings if c.t_end_ns > c.t_start_ns])
        for parity in (0, 1):
            part = [c for c in crossings if c.index % 2 == parity]
            if part:
                self._lane(p.section(parity), [
                    (c.t_on_ns, c.t_off_ns,
                     f"#{c.index} {'crowded' if c.crowded else 'single'} {'-'.join(c.stages)}",
                     _CROWDED_COLOR if c.crowded else _SINGLE_COLOR) for c in part])
        by_status: dict[str, list[m.Crossing]] = {}
        for c in crossings:
            if c.samples_kg:
                by_status.setdefault(c.status, []).append(c)
        for status, cs in by_status.items():
            # One NaN after each interval breaks the line between two cows.
            t = np.concatenate([
                np.append(c.t_start_ns + np.round(np.arange(len(c.samples_kg)) * 1e9 / c.rate_hz)
                          .astype(np.int64), c.t_end_ns) for c in cs])
            x = np.concatenate([np.append(np.asarray(c.samples_kg, dtype=np.float64), np.nan)
                                for c in cs])
            _scalars(self.rec, p.chosen_kg(status), t, x)


def send_weights(rec: rr.RecordingStream, p: ScalePaths, weights: Sequence[m.Weight]) -> None:
    """Log weights: a point per cow series (kg) and a text line with method, uncertainty, status."""
    if not weights:
        return
    lines, levels = [], []
    for w in weights:
        kg = f"{w.weight_kg:.1f} kg" if w.weight_kg is not None else "no weight"
        unc = f" ± {w.uncertainty_kg:.1f}" if w.uncertainty_kg is not None else ""
        lines.append(f"{w.tag or 'no tag'}: {kg}{unc} ({w.method}, {w.status}"
                     f"{', crowded' if w.crowded else ''}; crossing #{w.crossing_index})")
        levels.append("INFO" if w.status == "ok" else "WARN")
    _texts(rec, p.weights, [w.t_ns for w in weights], lines, levels)
    by_cow: dict[str | None, list[m.Weight]] = {}
    for w in weights:
        if w.weight_kg is not None:
            by_cow.setdefault(w.tag, []).append(w)
    for tag, ws in by_cow.items():
        rec.log(p.cow(tag), rr.SeriesPoints(names=tag or "untagged", markers="Circle",
                                            marker_sizes=4.0), static=True)
        _scalars(rec, p.cow(tag), np.asarray([w.t_ns for w in ws]),
                 np.asarray([w.weight_kg for w in ws], dtype=np.float64))


def send_health(rec: rr.RecordingStream, p: ScalePaths, reports: Sequence[m.Health]) -> None:
    """Log health reports, one text line each, per service."""
    by_service: dict[str, list[m.Health]] = {}
    for h in reports:
        by_service.setdefault(h.service, []).append(h)
    for service, hs in by_service.items():
        _texts(rec, p.health(service), [h.t_ns for h in hs],
               [f"{h.service} {h.state}: {h.detail}" for h in hs],
               ["INFO" if h.state == "ok" else ("WARN" if h.state == "degraded" else "ERROR")
                for h in hs])


def blueprint(scales: Sequence[ScalePaths], focus_ns: tuple[int, int] | None = None,
              live: bool = False) -> rrb.Blueprint:
    """The panel layout: force with chosen intervals on top, the detector, the lanes, the weights.

    Parameters
    ----------
    scales : sequence of ScalePaths
        One tab per scale (no tabs for one).
    focus_ns : (int, int), optional
        Initial time window of the plots, ns since the epoch (e.g. a crowded crossing).
    live : bool
        Follow the newest data: the plots show the last minute before the time cursor.

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    if focus_ns is not None:
        view_range = rr.TimeRange(rr.TimeRangeBoundary.absolute(nanos=int(focus_ns[0])),
                                  rr.TimeRangeBoundary.absolute(nanos=int(focus_ns[1])))
    elif live:
        view_range = rr.TimeRange(rr.TimeRangeBoundary.cursor_relative(seconds=-60.0),
                                  rr.TimeRangeBoundary.cursor_relative(seconds=2.0))
    else:
        view_range = None
    # A linked axis would use the viewer's global range and ignore ``view_range``: each plot
    # gets the same range instead, so they open on the same window.
    axis = rrb.TimeAxis(link="Independent" if view_range is not None else "LinkToGlobal",
                        view_range=view_range)

    def one(p: ScalePaths) -> rrb.Container:
        r = "$origin"
        force = rrb.TimeSeriesView(
            origin=p.root, name=f"{p.scale}: force, chosen intervals, transients, RFID",
            contents=[f"{r}/raw/samples/force_kg", f"{r}/trace/detector/filtered_kg",
                      f"{r}/trace/detector/transients", f"{r}/crossings/chosen_kg/**",
                      f"{r}/raw/tags/read"],
            axis_x=axis, plot_legend=rrb.Corner2D.RightTop)
        detector = rrb.TimeSeriesView(origin=p.root, name="transient detector (Fig. 5.4)",
                                      contents=[f"{r}/trace/detector/detector"], axis_x=axis)
        lanes = rrb.StateTimelineView(
            origin=p.root, name="crossings: section (stages) and chosen interval (tag, status)",
            contents=[f"{r}/crossings/section/**", f"{r}/crossings/chosen"], time_view=axis)
        weights = rrb.TimeSeriesView(origin=p.root, name="weight per cow, kg",
                                     contents=[f"{r}/weights/**"], plot_legend=rrb.Corner2D.RightTop)
        log = rrb.TextLogView(origin=p.root, name="events",
                              contents=[f"{r}/raw/tags", f"{r}/crossings", f"{r}/weights",
                                        f"{r}/health/**"])
        return rrb.Vertical(force, detector, lanes, rrb.Horizontal(weights, log),
                            row_shares=[4, 1.4, 2.4, 2.4], name=p.scale)

    body = one(scales[0]) if len(scales) == 1 else rrb.Tabs(*[one(p) for p in scales])
    return rrb.Blueprint(body, rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
                         collapse_panels=True)
