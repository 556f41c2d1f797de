"""``walkweigh view``: the Rerun picture of the bus, live or from a recording.

Live, it subscribes to one scale's keys and logs each message as it comes (``shared/viz.py``).
Given ``REC.mcap`` it reads the file once and logs in bulk (``send_columns``): samples and
detector traces in blocks of a thousand messages as they are read (memory stays bounded), the
small messages at the end, so a day of one scale converts in seconds. A recording of raw
samples and tag reads only (``walkweigh import-csv``, an acquire-only replay) is segmented and
weighed with the same cores as ``walkweigh process``, so it gives the same picture as a full one.

Sinks: ``--save FILE.rrd``; ``--web`` (the web viewer served on 127.0.0.1 only, by the
``rerun`` binary shipped in the wheel — the SDK's own servers bind 0.0.0.0); otherwise the
native viewer when a display is there.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from shared import bus
from shared import messages as m
from shared.config import Settings
from shared.keys import KEYS, key_for_topic
from shared.recording import ReadReport, read_records
from shared.service import add_common_args, settings_from_args, setup_logging, stop_on_signals
from shared.viz import ScalePaths, Viz, blueprint, paths_for_key

log = logging.getLogger("walkweigh.view")

APPLICATION_ID = "walkweigh"
#: Keys the viewer subscribes to (``shared/keys.py`` lists "view" among their consumers).
VIEW_KEYS = ("samples", "tags", "trace", "crossings", "weights", "health")


# --------------------------------------------------------------------------- the rerun binary

def rerun_binary() -> str:
    """Path of the ``rerun`` binary shipped in the wheel.

    Started directly, not through the ``rerun`` wrapper script, which does not pass SIGTERM on
    (``STACK-NOTES.md``).
    """
    import rerun_cli

    path = Path(rerun_cli.__file__).parent / "rerun"
    if not path.is_file():
        raise ValueError(f"the rerun binary is missing from the rerun-sdk wheel ({path})")
    return str(path)


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_listening(port: int, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ValueError(f"the rerun viewer exited at start (code {proc.returncode})")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise ValueError(f"the rerun viewer did not listen on 127.0.0.1:{port} within {timeout_s:.0f} s")


@dataclass
class RerunServer:
    """A ``rerun`` process this command started, and where to reach it.

    Attributes
    ----------
    proc : subprocess.Popen
        The binary's process.
    grpc_url : str
        ``rerun+http://127.0.0.1:PORT/proxy``: where the SDK logs to.
    web_url : str
        Address of the web viewer (empty for the native viewer).
    """

    proc: subprocess.Popen
    grpc_url: str
    web_url: str = ""

    def stop(self, timeout_s: float = 5.0) -> None:
        """Terminate the process (SIGTERM, then SIGKILL)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def start_rerun(web: bool, environ: Mapping[str, str] | None = None,
                grpc_port: int | None = None, web_port: int | None = None,
                timeout_s: float = 20.0) -> RerunServer:
    """Start the web viewer server (``web``) or the native viewer, listening on 127.0.0.1 only.

    Raises
    ------
    ValueError
        The binary is missing, exits at start, or does not listen in time.
    """
    grpc_port = grpc_port or free_loopback_port()
    argv = [rerun_binary(), "--bind", "127.0.0.1", "--port", str(grpc_port)]
    web_url = ""
    if web:
        web_port = web_port or free_loopback_port()
        argv += ["--serve-web", "--web-viewer-port", str(web_port)]
    else:
        argv += ["--hide-welcome-screen"]
    env = dict(os.environ if environ is None else environ)
    proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL if web else None)
    grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    server = RerunServer(proc, grpc_url)
    try:
        _wait_listening(grpc_port, proc, timeout_s)
        if web:
            assert web_port is not None
            _wait_listening(web_port, proc, timeout_s)
            web_url = f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(grpc_url, safe='')}"
    except ValueError:
        server.stop()
        raise
    server.web_url = web_url
    return server


def start_viewer_process(view_args: Sequence[str], environ: Mapping[str, str] | None = None,
                         **popen: object) -> subprocess.Popen:
    """Start ``walkweigh view <view_args>`` as a child process (what ``walkweigh up --view`` runs).

    E.g. ``start_viewer_process(["--connect", hub, "--farm", farm, "--scale-name", scale,
    "--web"])``. Stop it with SIGTERM: it then closes its sink and its own ``rerun`` process.

    Parameters
    ----------
    view_args : sequence of str
        Arguments of ``walkweigh view``.
    environ : mapping, optional
        Environment of the child (default: this process's).
    **popen
        Passed to :class:`subprocess.Popen` (e.g. ``stdout=``).
    """
    env = dict(os.environ if environ is None else environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return subprocess.Popen([sys.executable, "-m", "services.view", *view_args], env=env,
                            stdin=subprocess.DEVNULL, **popen)  # type: ignore[call-overload]


def has_display(environ: Mapping[str, str]) -> bool:
    """Whether a native window can be opened."""
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def screenshot_web(url: str, png: str | Path, wait_s: float = 25.0,
                   size: tuple[int, int] = (1600, 1000), chromium: str | None = None,
                   timeout_s: float = 60.0, ready: Callable[[bytes], bool] | None = None,
                   poll_s: float = 2.0) -> dict[str, object]:
    """Open a page in headless Chromium, wait, save a PNG screenshot; return what the page shows.

    Drives Debian's ``chromium`` over the DevTools protocol on a pipe (``--remote-debugging-pipe``,
    NUL-separated JSON on fds 3 and 4), so nothing but the standard library is needed. The
    browser resolves no host name but 127.0.0.1 and runs with a throw-away profile: it cannot
    reach the network. The web viewer renders with the software rasteriser and needs about
    20 s before its plots show data (``STACK-NOTES.md``).

    Parameters
    ----------
    url : str
        Page to open (the address ``--web`` prints).
    png : str or Path
        Screenshot file to write.
    wait_s : float
        Time given to the page before the screenshot, s.
    size : (int, int)
        Window size, px.
    chromium : str, optional
        Browser executable (default: ``chromium`` on the PATH).
    timeout_s : float
        Longest wait for one DevTools reply, s.
    ready : callable, optional
        ``png bytes -> bool``: take a screenshot every ``poll_s`` and stop at the first that
        satisfies it (``wait_s`` is then the longest wait); the last one is kept either way.
    poll_s : float
        Interval between two screenshots when ``ready`` is given, s.

    Returns
    -------
    dict
        ``title`` (str) and ``canvases`` (int) of the page, ``bytes`` (int) of the PNG,
        ``ready`` (bool: ``ready`` was satisfied, or None without it), ``waited_s`` (float).

    Raises
    ------
    ValueError
        No browser, or it did not answer.
    """
    import base64
    import json
    import select
    import shutil
    import tempfile

    exe = chromium or shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        raise ValueError("no chromium on the PATH (Debian: apt-get install -y chromium)")
    to_browser_r, to_browser_w = os.pipe()
    from_browser_r, from_browser_w = os.pipe()
    with tempfile.TemporaryDirectory(prefix="walkweigh-chromium-") as profile:
        flags = [
            "--headless=new", "--no-sandbox", "--remote-debugging-pipe", f"--user-data-dir={profile}",
            f"--window-size={size[0]},{size[1]}", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader", "--no-first-run", "--no-default-browser-check",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-dev-shm-usage", "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
        ]
        # A Python trampoline puts the two pipe ends on the fds the DevTools pipe protocol
        # expects (3: commands in, 4: replies out), then becomes the browser.
        trampoline = ("import os, sys; os.dup2(int(sys.argv[1]), 3); os.dup2(int(sys.argv[2]), 4); "
                      "os.execvp(sys.argv[3], sys.argv[3:])")
        proc = subprocess.Popen(
            [sys.executable, "-c", trampoline, str(to_browser_r), str(from_browser_w), exe, *flags,
             url], pass_fds=(to_browser_r, from_browser_w), stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_browser_r)
        os.close(from_browser_w)
        buf = b""
        ids = iter(range(1, 1_000_000))

        def call(method: str, session: str | None = None, **params: object) -> dict:
            nonlocal buf
            n = next(ids)
            req: dict[str, object] = {"id": n, "method": method, "params": params}
            if session:
                req["sessionId"] = session
            os.write(to_browser_w, json.dumps(req).encode() + b"\0")
            deadline = time.monotonic() + timeout_s
            while True:
                while b"\0" in buf:
                    raw, buf = buf.split(b"\0", 1)
                    reply = json.loads(raw)
                    if reply.get("id") == n:
                        if "error" in reply:
                            raise ValueError(f"chromium: {method}: {reply['error']}")
                        return reply.get("result", {})
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([from_browser_r], [], [], left)[0]:
                    raise ValueError(f"chromium did not answer {method} within {timeout_s:.0f} s")
                chunk = os.read(from_browser_r, 1 << 20)
                if not chunk:
                    raise ValueError("chromium exited")
                buf += chunk

        try:
            target = ""
            deadline = time.monotonic() + timeout_s
            while not target and time.monotonic() < deadline:
                pages = [t for t in call("Target.getTargets")["targetInfos"] if t["type"] == "page"]
                target = pages[0]["targetId"] if pages else ""
                if not target:
                    time.sleep(0.2)
            if not target:
                raise ValueError("chromium opened no page")
            session = call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            # The window's own frame takes part of --window-size: fix the viewport instead.
            call("Emulation.setDeviceMetricsOverride", session, width=size[0], height=size[1],
                 deviceScaleFactor=1, mobile=False)
            start = time.monotonic()
            satisfied: bool | None = None
            while True:
                time.sleep(wait_s if ready is None else poll_s)
                data = base64.b64decode(
                    call("Page.captureScreenshot", session, format="png")["data"])
                waited = time.monotonic() - start
                if ready is None:
                    break
                satisfied = ready(data)
                if satisfied or waited >= wait_s:
                    break
            Path(png).write_bytes(data)
            info = call("Runtime.evaluate", session, returnByValue=True,
                        expression="[document.title, document.querySelectorAll('canvas').length]")
            title, canvases = info["result"]["value"]
            try:
                call("Browser.close")
            except ValueError:
                pass
        finally:
            os.close(to_browser_w)
            os.close(from_browser_r)
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return {"title": title, "canvases": int(canvases), "bytes": len(data), "ready": satisfied,
            "waited_s": round(waited, 1)}


# --------------------------------------------------------------------------- recordings

@dataclass
class FileContents:
    """Decoded messages of a recording, grouped by key.

    Attributes
    ----------
    by_key : dict[str, list[Message]]
        Messages per key expression, in file order.
    """

    by_key: dict[str, list[m.Message]] = field(default_factory=dict)

    def of(self, name: str) -> list[tuple[str, list[m.Message]]]:
        """``(key, messages)`` pairs whose key belongs to ``KEYS[name]``."""
        return [(k, v) for k, v in self.by_key.items()
                if (entry := key_for_topic(k)) is not None and entry.name == name]


def iter_file(path: str | Path, report: ReadReport,
              rejected: Counter[str] | None = None) -> Iterator[tuple[str, m.Message]]:
    """Yield ``(key, message)`` for every walkweigh message of an MCAP recording, in file order.

    Messages of unknown schemas or topics, or that do not decode, are counted in ``rejected``
    (by reason) and skipped; a file cut short is read to its last complete chunk (``report``).

    Raises
    ------
    ValueError
        The file is not an MCAP file.
    """
    known: dict[str, bool] = {}
    for rec in read_records(path, report=report):
        kind = m.BY_SCHEMA.get(rec.schema)
        ok = known.get(rec.topic)
        if ok is None:
            ok = known[rec.topic] = key_for_topic(rec.topic) is not None
        if kind is None or not ok:
            if rejected is not None:
                rejected["unknown schema or topic"] += 1
            continue
        try:
            msg = rec.decode()  # JSON, or a sample batch's protobuf
        except Exception as exc:  # noqa: BLE001 - a bad message is counted, logged, skipped
            if rejected is not None:
                rejected[f"bad {rec.schema}"] += 1
            log.debug("skipping a bad %s message on %s: %s", rec.schema, rec.topic, exc)
            continue
        yield rec.topic, msg


@dataclass
class ConvertReport:
    """What converting a recording logged.

    Attributes
    ----------
    counts : dict[str, int]
        Messages logged per key name (``samples``, ``trace``, ...), derived ones included.
    derived : int
        Crossings found by segmenting a recording that had none (0: none derived).
    rejected : dict[str, int]
        Messages skipped, by reason.
    truncated : bool
        The file had no footer; its complete chunks were read.
    scales : list[ScalePaths]
        The scales found, in first-seen order.
    focus_ns : (int, int) or None
        Where the blueprint opens (:func:`focus_window`).
    """

    counts: dict[str, int]
    derived: int
    rejected: dict[str, int]
    truncated: bool
    scales: list[ScalePaths]
    focus_ns: tuple[int, int] | None


#: Message types logged in blocks as they are read: they carry the samples, and holding a
#: day of them as Python lists would take gigabytes.
_STREAMED = (m.SampleBatch, m.DetectorTrace)


class _Blocks:
    """Per-key buffers of streamed messages, logged every ``block`` messages."""

    def __init__(self, viz: Viz, block: int) -> None:
        self.viz, self.block = viz, block
        self.buffers: dict[str, list[m.Message]] = {}
        self.counts: Counter[str] = Counter()

    def push(self, key: str, msg: m.Message) -> None:
        buf = self.buffers.setdefault(key, [])
        buf.append(msg)
        if len(buf) >= self.block:
            self.flush(key)

    def flush(self, key: str | None = None) -> None:
        for k in [key] if key is not None else list(self.buffers):
            buf = self.buffers.pop(k, [])
            if buf:
                self.viz.log_many(k, buf)
                entry = key_for_topic(k)
                self.counts[entry.name if entry else k] += len(buf)


def _derive(path: str | Path, small: FileContents, blocks: _Blocks, settings: Settings,
            herd: Mapping[str, float]) -> int:
    """Segment and weigh the raw samples and tags of a recording that has no crossings.

    Reads the samples again, streaming, for the first scale found; tag reads are merged in by
    time (a tag before a batch whose last sample is not earlier: the order ``walkweigh process``
    uses). Detector traces go to ``blocks`` as they come; crossings and weights, as the services
    would have published them, are added to ``small``. Returns the number of crossings.
    """
    from services.estimate.weigh import resolve_method, weigh
    from services.pipeline import ReferenceBook
    from services.segment.service import crossing_message
    from services.segment.stream import SegmentStream

    p: ScalePaths | None = None
    method = resolve_method(settings.estimate.method)
    book = ReferenceBook(herd)  # the references of ``walkweigh process``
    stream = SegmentStream.from_settings(settings.segment, book)
    crossings: list[m.Message] = []
    weights: list[m.Message] = []
    traces = 0
    tags: list[m.TagRead] = []
    k_tag = 0

    def collect(found: list) -> None:
        nonlocal traces
        assert p is not None
        for c in found:
            msg = crossing_message(c, p.scale, len(crossings))
            crossings.append(msg)
            est = weigh(np.asarray(c.samples_kg), c.rate_hz, c.status, method, c.crowded)
            book.record(msg.tag, est.weight_kg, est.status)
            weights.append(m.Weight(seq=len(weights), t_ns=msg.t_ns, scale=p.scale,
                                    crossing_index=msg.index, tag=msg.tag, weight_kg=est.weight_kg,
                                    uncertainty_kg=est.uncertainty_kg, status=est.status,
                                    method=est.method, crowded=msg.crowded))
        if stream.segmenter is not None:
            t, filt, det = stream.segmenter.drain_trace()
            tr = stream.segmenter.drain_transients()
            if len(t):
                blocks.push(p.key("trace"), m.DetectorTrace(
                    seq=traces, t_ns=int(t[0]), scale=p.scale, sample_t_ns=t.tolist(),
                    filtered_kg=np.asarray(filt, dtype=float).tolist(),
                    detector=np.asarray(det, dtype=float).tolist(),
                    transients_t_ns=np.asarray(tr, dtype=np.int64).tolist()))
                traces += 1

    batches = ((k, b) for k, b in iter_file(path, ReadReport()) if isinstance(b, m.SampleBatch))
    for key, b in batches:
        if p is None:
            p = paths_for_key(key)
            tags = sorted((r for k, v in small.of("tags") if paths_for_key(k) == p for r in v
                           if isinstance(r, m.TagRead)), key=lambda r: r.t_ns)
        if paths_for_key(key) != p or not b.sample_t_ns:
            continue
        while k_tag < len(tags) and tags[k_tag].t_ns <= b.sample_t_ns[-1]:
            collect(stream.tag(tags[k_tag].t_ns, tags[k_tag].tag))
            k_tag += 1
        collect(stream.samples(np.asarray(b.sample_t_ns, dtype=np.int64),
                               np.asarray(b.force_kg, dtype=np.float64), b.rate_hz))
    if p is None:
        return 0
    for r in tags[k_tag:]:
        collect(stream.tag(r.t_ns, r.tag))
    collect(stream.flush())
    blocks.flush()
    small.by_key[p.key("crossings")] = crossings
    small.by_key[p.key("weights")] = weights
    return len(crossings)


def convert_file(path: str | Path, viz: Viz, settings: Settings,
                 herd: Mapping[str, float] | None = None, derive_missing: bool = True,
                 block: int = 1000) -> ConvertReport:
    """Log a whole recording to ``viz``, in bulk, with bounded memory.

    Samples and detector traces are logged every ``block`` messages as the file is read; the
    other messages (tags, crossings, weights, health: small) are gathered and logged at the
    end. A recording without crossings (raw samples and tags only) is segmented and weighed
    first, when ``derive_missing``, so it gives the same picture as a full one.

    Parameters
    ----------
    path : str or Path
        MCAP recording.
    viz : Viz
        Where to log.
    settings : Settings
        Segment and estimate settings, for a recording that must be segmented.
    herd : mapping, optional
        ``tag -> reference weight, kg`` for the segmenter.
    derive_missing : bool
        Segment and weigh a recording that has no crossings.
    block : int
        Streamed messages per ``send_columns`` call (> 0).

    Raises
    ------
    ValueError
        The file is not an MCAP file, or ``block`` is not positive.
    """
    if block <= 0:
        raise ValueError(f"block must be > 0, not {block}")
    report = ReadReport()
    rejected: Counter[str] = Counter()
    small = FileContents()
    blocks = _Blocks(viz, block)
    scales: list[ScalePaths] = []
    for key, msg in iter_file(path, report, rejected):
        p = paths_for_key(key)
        if p not in scales:
            scales.append(p)
        if isinstance(msg, _STREAMED):
            blocks.push(key, msg)
        else:
            small.by_key.setdefault(key, []).append(msg)
    blocks.flush()
    derived = 0
    if derive_missing and not small.of("crossings") and blocks.counts["samples"]:
        derived = _derive(path, small, blocks, settings, herd or {})
        log.info("%s has no crossings: segmented and weighed it (%d crossings)", path, derived)
    counts = Counter(blocks.counts)
    for name in ("tags", "crossings", "weights", "health"):
        for key, msgs in small.of(name):
            viz.log_many(key, msgs)
            counts[name] += len(msgs)
    if report.truncated:
        log.warning("%s was truncated (%s): showing what was readable", path, report.error)
    return ConvertReport(dict(counts), derived, dict(rejected), report.truncated, scales,
                         focus_window(small))


def focus_window(contents: FileContents, margin_s: float = 2.0) -> tuple[int, int] | None:
    """Where a newcomer should look first: a crowded crossing that was weighed, ns.

    The first crowded crossing with status ok (else the first crowded one, else the first
    crossing): from the start of the previous cow's section when she shared the platform
    with her, to the end of her section or, when the next cow shared it, to the end of the
    next cow's chosen interval — the whole story of the pair — with a margin.
    """
    crossings = sorted((c for _, v in contents.of("crossings") for c in v
                        if isinstance(c, m.Crossing)), key=lambda c: c.t_on_ns)
    if not crossings:
        return None
    k = next((i for i, c in enumerate(crossings) if c.crowded and c.status == "ok"),
             next((i for i, c in enumerate(crossings) if c.crowded), 0))
    start = crossings[k].t_on_ns
    if k > 0 and crossings[k - 1].crowded:
        start = min(start, crossings[k - 1].t_on_ns)
    end = crossings[k].t_off_ns
    if k + 1 < len(crossings) and crossings[k + 1].crowded:
        end = max(end, crossings[k + 1].t_end_ns)
    margin = int(margin_s * 1e9)
    return start - margin, end + margin


# --------------------------------------------------------------------------- live

def view_live(session, settings: Settings, viz: Viz, stop: threading.Event,
              ready: threading.Event | None = None) -> int:
    """Log every message of one scale's keys until ``stop`` is set; return messages logged.

    Zenoh callbacks only enqueue; this thread logs, so the viewer state sees one ordered stream.
    """
    b = settings.bus
    inbox: queue.Queue[tuple[str, m.Message]] = queue.Queue(maxsize=100_000)

    def enqueue(key: str, msg: m.Message) -> None:
        try:
            inbox.put_nowait((key, msg))
        except queue.Full:
            log.warning("viewer queue full: dropped a message on %s", key)

    subs = []
    for name in VIEW_KEYS:
        fields = {"service": "*"} if name == "health" else {}
        subs.append(bus.subscribe(session, KEYS[name].expr(b.farm, b.scale, **fields),
                                  KEYS[name].message, enqueue))
    if ready is not None:
        ready.set()
    n = 0
    try:
        while True:
            try:
                key, msg = inbox.get(timeout=0.1)
            except queue.Empty:
                if stop.is_set():
                    break
                continue
            # Whatever else is waiting on the same key goes in the same call.
            group = [msg]
            while len(group) < 1000:
                try:
                    k2, m2 = inbox.get_nowait()
                except queue.Empty:
                    break
                if k2 != key or type(m2) is not type(msg):
                    viz.log_many(key, group)
                    n += len(group)
                    key, msg, group = k2, m2, [m2]
                else:
                    group.append(m2)
            viz.log_many(key, group)
            n += len(group)
    finally:
        for s in subs:
            s.undeclare()
    return n


# --------------------------------------------------------------------------- command

def _open_sink(args: argparse.Namespace, rec: rr.RecordingStream, bp: rrb.Blueprint | None,
               environ: Mapping[str, str]) -> RerunServer | None:
    if args.save:
        rec.save(args.save, default_blueprint=bp)
        return None
    web = bool(args.web or getattr(args, "screenshot", None))
    if web or has_display(environ):
        server = start_rerun(web, environ)
        rec.connect_grpc(server.grpc_url, default_blueprint=bp)
        if server.web_url:
            print(f"web viewer: {server.web_url}", flush=True)
        return server
    raise ValueError("no display for the native viewer: use --save FILE.rrd or --web")


def run(args: argparse.Namespace, environ: Mapping[str, str]) -> int:
    """``walkweigh view [REC.mcap]``."""
    settings = settings_from_args(args, environ)
    setup_logging(settings.log_level, "view", args.log_json)
    if args.screenshot and not args.recording:
        raise ValueError("--screenshot needs a recording (walkweigh view REC.mcap --screenshot PNG)")
    stop = stop_on_signals()
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=args.recording_id)
    viz = Viz(rec)
    server: RerunServer | None = None
    try:
        if args.recording:
            if not Path(args.recording).is_file():
                raise ValueError(f"{args.recording} does not exist")
            t0 = time.perf_counter()
            herd: dict[str, float] = {}
            if args.herd:
                from services.store.db import read_herd_csv

                herd, _ = read_herd_csv(args.herd)
            # The sink opens first so the samples stream out as they are read; the layout,
            # which opens on a crowded crossing, is known only at the end.
            server = _open_sink(args, rec, None, environ)
            rep = convert_file(args.recording, viz, settings, herd, not args.raw_only)
            scales = rep.scales or [ScalePaths(settings.bus.farm, settings.bus.scale)]
            rec.send_blueprint(blueprint(scales, rep.focus_ns))
            rec.flush()
            summary = ", ".join(f"{v} {k}" for k, v in sorted(rep.counts.items()))
            print(f"{args.recording}: logged {summary} in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr)
            for reason, n in sorted(rep.rejected.items()):
                print(f"  skipped {n} message(s): {reason}", file=sys.stderr)
            if server is not None and args.screenshot:
                page = screenshot_web(server.web_url, args.screenshot, wait_s=args.screenshot_wait)
                print(f"{args.screenshot}: screenshot of {page['title']!r} "
                      f"after {page['waited_s']} s", file=sys.stderr)
            elif server is not None:
                print("serving until Ctrl-C", file=sys.stderr)
                while not stop.wait(0.5) and server.proc.poll() is None:
                    pass
        else:
            bp = blueprint([ScalePaths(settings.bus.farm, settings.bus.scale)], live=True)
            server = _open_sink(args, rec, bp, environ)
            if args.duration is not None:
                threading.Timer(args.duration, stop.set).start()
            with bus.open_session(settings.bus) as session:
                n = view_live(session, settings, viz, stop)
            print(f"logged {n} messages", file=sys.stderr)
        rec.flush()
    finally:
        rec.disconnect()
        # A native viewer is the user's window and stays open; a web server has no use
        # once this command ends.
        if server is not None and server.web_url:
            server.stop()
    return 0


def add_parsers(subparsers: argparse._SubParsersAction) -> None:
    """Add ``walkweigh view`` to the ``walkweigh`` parser."""
    p = subparsers.add_parser(
        "view", help="show the bus (or a recording) in the Rerun viewer",
        description="Log the force, detector, crossings, RFID reads and weights of one scale to "
                    "Rerun: live from the bus, or from REC.mcap in bulk. Sink: --save FILE.rrd, "
                    "--web (web viewer on 127.0.0.1), else the native viewer.")
    add_common_args(p)
    p.add_argument("recording", nargs="?", help="MCAP recording (default: live from the bus)")
    p.add_argument("--save", metavar="FILE.rrd", help="write an .rrd file instead of showing")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer on 127.0.0.1 and print its address")
    p.add_argument("--screenshot", metavar="PNG",
                   help="with REC.mcap: serve the web viewer, save a headless-Chromium screenshot "
                        "of it to PNG, and exit (needs Debian's chromium)")
    p.add_argument("--screenshot-wait", type=float, default=25.0, metavar="S",
                   help="time the page gets before the screenshot (default %(default)s s)")
    p.add_argument("--duration", type=float, help="live: stop after this many seconds")
    p.add_argument("--herd", help="HERD.csv (tag,reference_weight_kg) to segment a raw recording")
    p.add_argument("--raw-only", action="store_true",
                   help="a recording without crossings: show its samples and tags only")
    p.add_argument("--recording-id", help="Rerun recording id (default: random)")
    p.set_defaults(func=run)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m services.view``: the same as ``walkweigh view``."""
    from shared.service import environ

    parser = argparse.ArgumentParser(prog="walkweigh")
    sub = parser.add_subparsers(dest="command")
    add_parsers(sub)
    args = parser.parse_args(["view", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.func(args, environ()))
    except ValueError as exc:
        print(f"walkweigh view: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    sys.exit(main())
