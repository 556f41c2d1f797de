"""``walkweigh view``: .rrd files written from recordings and from a live bus, read back with Rerun.

Every test reads the written ``.rrd`` with Rerun's own reader (``rerun.chunk.RrdReader``) and
checks entities, row counts and values against what was put in (or against the offline
pipeline, an independent path to the same crossings and weights). Rerun runs with its
analytics off (``CI`` set: the analytics pipeline does not start on CI) and its config and
data directories in the test's temporary folder, so nothing is sent or written elsewhere.
"""

from __future__ import annotations

import io
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from PIL import Image  # a dependency of rerun-sdk

from services.acquire.sources import Samples, session_events, sim_sessions
from services.cli import main as cli_main
from services.pipeline import process_file
from services.view import (
    FileContents,
    Viz,
    convert_file,
    focus_window,
    screenshot_web,
    start_rerun,
    view_live,
)
from shared import bus
from shared import messages as m
from shared.config import BusSettings, Settings, load_settings
from shared.keys import KEYS
from shared.recording import McapWriter
from shared.viz import STATUS_COLORS, ScalePaths, blueprint

T0 = 1_700_000_000_000_000_000
FARM, SCALE = "demo", "scale1"
P = ScalePaths(FARM, SCALE)
ROOT = "/" + P.root


@pytest.fixture(autouse=True)
def _rerun_offline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", "1")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg-config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg-data"))


def _sim_recording(path: Path, seed: int = 2, cows: int = 6) -> tuple[np.ndarray, np.ndarray, int]:
    """A simulated milking as acquire records it; returns sample times, forces, tag reads."""
    sk, tk = KEYS["samples"].expr(FARM, SCALE), KEYS["tags"].expr(FARM, SCALE)
    ts, xs, n_tags, first = [], [], 0, 0
    with McapWriter(path) as w:
        for sess in sim_sessions(seed, cows, 1, 100.0, T0):
            for ev in session_events(sess, 100):
                if isinstance(ev, Samples):
                    w.write_message(sk, m.SampleBatch(
                        seq=len(ts), t_ns=int(ev.t_ns[0]), scale=SCALE, rate_hz=ev.rate_hz,
                        sample_t_ns=ev.t_ns.tolist(), force_kg=ev.force_kg.tolist(),
                        first_index=first), log_time_ns=int(ev.t_ns[-1]))
                    first += len(ev.t_ns)
                    ts.append(ev.t_ns)
                    xs.append(ev.force_kg)
                else:
                    w.write_message(tk, m.TagRead(seq=n_tags, t_ns=ev.t_ns, scale=SCALE, tag=ev.tag,
                                                  raw=ev.raw))
                    n_tags += 1
    return np.concatenate(ts), np.concatenate(xs), n_tags


def _load(path: Path) -> dict[str, pa.Table]:
    """Every temporal row of an .rrd, one table per entity (sorted by sample time)."""
    per: dict[str, list[pa.RecordBatch]] = {}
    for chunk in rr.chunk.RrdReader(path).stream().to_chunks():
        if not chunk.is_static and not chunk.entity_path.startswith("/__"):
            per.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    out = {}
    for entity, batches in per.items():
        tables = [pa.Table.from_batches([b]).drop_columns(
            [c for c in b.schema.names if c.startswith("rerun.controls")]) for b in batches]
        out[entity] = pa.concat_tables(tables, promote_options="default").sort_by("sample_time")
    return out


def _static(path: Path, entity: str, column: str) -> list:
    """The value of a static component as the viewer sees it: the row with the newest row id."""
    rows = []
    for chunk in rr.chunk.RrdReader(path).stream().to_chunks():
        if chunk.is_static and chunk.entity_path == entity:
            b = chunk.to_record_batch()
            if column in b.schema.names:
                rows += zip(b.column("rerun.controls.RowId").to_pylist(), b.column(column).to_pylist(),
                            strict=True)
    return max(rows)[1]


def _ns(table: pa.Table) -> np.ndarray:
    return table.column("sample_time").cast(pa.int64()).to_numpy()


def _scalars(table: pa.Table) -> np.ndarray:
    return np.asarray([v[0] for v in table.column("Scalars:scalars").to_pylist()], dtype=float)


def _texts(table: pa.Table) -> list[str]:
    return [v[0] for v in table.column("TextLog:text").to_pylist()]


def _states(table: pa.Table) -> list[str]:
    return [v[0] for v in table.column("StateChange:state").to_pylist()]


def test_view_of_a_simulated_milking_matches_the_offline_pipeline(tmp_path: Path) -> None:
    rec_path, rrd = tmp_path / "milking.mcap", tmp_path / "milking.rrd"
    t_ns, force, n_tags = _sim_recording(rec_path)
    assert cli_main(["view", str(rec_path), "--save", str(rrd)]) == 0
    data = _load(rrd)
    expected = {f"{ROOT}/{e}" for e in (
        "raw/samples/force_kg", "raw/tags", "raw/tags/read", "trace/detector/filtered_kg",
        "trace/detector/detector", "trace/detector/transients", "crossings", "crossings/chosen",
        "crossings/section/even", "crossings/section/odd", "crossings/chosen_kg/ok", "weights")}
    assert expected <= set(data)

    raw = data[f"{ROOT}/raw/samples/force_kg"]
    np.testing.assert_array_equal(_ns(raw), t_ns)
    np.testing.assert_array_equal(_scalars(raw), force)
    assert data[f"{ROOT}/raw/tags"].num_rows == n_tags
    assert data[f"{ROOT}/trace/detector/detector"].num_rows == data[
        f"{ROOT}/trace/detector/filtered_kg"].num_rows > 0.9 * len(t_ns)

    # The same crossings and weights as `walkweigh process` of the same file.
    results = process_file(rec_path, load_settings(None, {}), {}, None)
    assert len(results) >= 4
    lines = _texts(data[f"{ROOT}/crossings"])
    assert len(lines) == len(results)
    for r, line in zip(results, lines, strict=True):
        assert line.startswith(f"crossing #{r.crossing.index} {r.crossing.tag or 'no tag'}")
        assert r.crossing.status in line and (", crowded" in line) == r.crossing.crowded
    assert any(r.crossing.crowded for r in results)
    weighed = [r for r in results if r.weight_kg is not None]
    for r in weighed:
        cow = data[f"{ROOT}/weights/{r.crossing.tag}"]
        assert r.weight_kg == pytest.approx(_scalars(cow)[list(_ns(cow)).index(r.crossing.t_off_ns)])
    assert len(_texts(data[f"{ROOT}/weights"])) == len(results)
    assert all(w.method in t for w, t in zip(results, _texts(data[f"{ROOT}/weights"]), strict=True))

    # Each chosen interval is one labelled state, ended by the idle state.
    states = _states(data[f"{ROOT}/crossings/chosen"])
    labelled = [s for s in states if s]
    assert labelled == [f"{r.crossing.tag or 'no tag'} {r.crossing.status}" for r in results
                        if r.crossing.t_end_ns > r.crossing.t_start_ns]
    ok = data[f"{ROOT}/crossings/chosen_kg/ok"]
    n_ok = [r for r in results if r.crossing.status == "ok" and len(r.crossing.samples_kg)]
    assert np.isnan(_scalars(ok)).sum() == len(n_ok)
    assert ok.num_rows == sum(len(r.crossing.samples_kg) + 1 for r in n_ok)

    reader = rr.chunk.RrdReader(rrd)
    assert reader.blueprints(), "the layout must travel with the file"

    # Streaming in small blocks gives the same picture as the command's default blocks.
    small_rrd = tmp_path / "blocks.rrd"
    rec = rr.RecordingStream("walkweigh-test")
    rec.save(small_rrd)
    rep = convert_file(rec_path, Viz(rec), load_settings(None, {}), block=7)
    rec.flush()
    rec.disconnect()
    assert rep.derived == len(results) and rep.counts["samples"] == len(t_ns) // 100 + (
        len(t_ns) % 100 > 0)
    again = _load(small_rrd)
    assert set(again) == set(data)
    for entity in (f"{ROOT}/raw/samples/force_kg", f"{ROOT}/trace/detector/filtered_kg",
                   f"{ROOT}/trace/detector/transients", f"{ROOT}/crossings/chosen_kg/ok"):
        np.testing.assert_array_equal(_ns(again[entity]), _ns(data[entity]))
        np.testing.assert_array_equal(_scalars(again[entity]), _scalars(data[entity]))
    assert _states(again[f"{ROOT}/crossings/chosen"]) == states


def _hand_messages() -> list[tuple[str, m.Message]]:
    """Two cows, the second stepping on before the first left; one trace; one weight each."""
    s = 1_000_000_000
    t = T0 + np.arange(0, 20 * s, s // 10, dtype=np.int64)  # 10 Hz, 20 s
    force = np.where((t >= T0 + 2 * s) & (t < T0 + 15 * s), 600.0, 0.0)
    out: list[tuple[str, m.Message]] = [
        (P.key("samples"), m.SampleBatch(seq=0, t_ns=int(t[0]), scale=SCALE, rate_hz=10.0,
                                         sample_t_ns=t.tolist(), force_kg=force.tolist())),
        (P.key("tags"), m.TagRead(seq=0, t_ns=T0 + 3 * s, scale=SCALE, tag="982000000000001")),
        (P.key("trace"), m.DetectorTrace(seq=0, t_ns=int(t[0]), scale=SCALE,
                                         sample_t_ns=t.tolist(), filtered_kg=(force / 2).tolist(),
                                         detector=np.linspace(0, 1, len(t)).tolist(),
                                         transients_t_ns=[T0 + 2 * s - s // 20, T0 + 15 * s])),
    ]
    for k, (tag, on, start, end, off, status, crowded) in enumerate([
            ("982000000000001", 2, 4, 6, 9, "ok", True),
            ("982000000000002", 8, 10, 12, 15, "long", True)]):
        out.append((P.key("crossings"), m.Crossing(
            seq=k, t_ns=T0 + off * s, scale=SCALE, index=k, tag=tag, tag_source="read",
            t_on_ns=T0 + on * s, t_off_ns=T0 + off * s, t_start_ns=T0 + start * s,
            t_end_ns=T0 + end * s, stages=["2", "1+2", "2"], crowded=crowded, status=status,
            reason="rightmost alone-full", rate_hz=10.0, samples_kg=[600.0 + k] * 20)))
        out.append((P.key("weights"), m.Weight(
            seq=k, t_ns=T0 + off * s, scale=SCALE, crossing_index=k, tag=tag,
            weight_kg=600.0 + k, uncertainty_kg=3.5, status="ok", method="harmonic",
            crowded=crowded)))
    out.append((P.key("health", service="segment"), m.Health(
        seq=0, t_ns=T0, scale=SCALE, service="segment", state="degraded", detail="1 sample gap")))
    return out


def _check_hand_rrd(rrd: Path) -> None:
    s = 1_000_000_000
    data = _load(rrd)
    assert data[f"{ROOT}/raw/samples/force_kg"].num_rows == 200
    tr = data[f"{ROOT}/trace/detector/transients"]
    np.testing.assert_array_equal(_ns(tr), [T0 + 2 * s - s // 20, T0 + 15 * s])
    # Markers sit on the filtered curve, interpolated between trace points.
    np.testing.assert_allclose(_scalars(tr), [150.0, 0.0])
    assert _texts(data[f"{ROOT}/raw/tags"]) == ["tag 982000000000001 read"]
    assert _scalars(data[f"{ROOT}/raw/tags/read"]).tolist() == [0.0]
    assert _states(data[f"{ROOT}/crossings/chosen"]) == [
        "982000000000001 ok", "", "982000000000002 long", ""]
    assert _ns(data[f"{ROOT}/crossings/chosen"]).tolist() == [T0 + k * s for k in (4, 6, 10, 12)]
    # Overlapping sections go to alternating lanes, so both bars stay visible.
    assert _states(data[f"{ROOT}/crossings/section/even"]) == ["#0 crowded 2-1+2-2", ""]
    assert _states(data[f"{ROOT}/crossings/section/odd"]) == ["#1 crowded 2-1+2-2", ""]
    ok, long_ = (_scalars(data[f"{ROOT}/crossings/chosen_kg/{st}"]) for st in ("ok", "long"))
    assert ok[:20].tolist() == [600.0] * 20 and np.isnan(ok[20]) and len(ok) == 21
    assert long_[:20].tolist() == [601.0] * 20 and len(long_) == 21
    assert _texts(data[f"{ROOT}/weights"]) == [
        "982000000000001: 600.0 kg ± 3.5 (harmonic, ok, crowded; crossing #0)",
        "982000000000002: 601.0 kg ± 3.5 (harmonic, ok, crowded; crossing #1)"]
    assert _scalars(data[f"{ROOT}/weights/982000000000002"]).tolist() == [601.0]
    health = data[f"{ROOT}/health/segment"]
    assert _texts(health) == ["segment degraded: 1 sample gap"]
    assert health.column("TextLog:level").to_pylist() == [["WARN"]]
    values = _static(rrd, f"{ROOT}/crossings/chosen", "StateConfiguration:values")
    colors = _static(rrd, f"{ROOT}/crossings/chosen", "StateConfiguration:colors")
    assert dict(zip(values, colors, strict=True))["982000000000002 long"] == STATUS_COLORS["long"]


def test_hand_written_messages_give_exact_entities_and_values(tmp_path: Path) -> None:
    rec_path, rrd = tmp_path / "hand.mcap", tmp_path / "hand.rrd"
    with McapWriter(rec_path) as w:
        for key, msg in _hand_messages():
            w.write_message(key, msg)
    assert cli_main(["view", str(rec_path), "--save", str(rrd)]) == 0
    _check_hand_rrd(rrd)


def test_the_layout_opens_on_the_first_weighed_crowded_pair() -> None:
    s = 1_000_000_000
    crossings = [msg for _, msg in _hand_messages() if isinstance(msg, m.Crossing)]
    contents = FileContents({P.key("crossings"): list(crossings)})
    # Crossing #0 (crowded, ok) from her step-on, to the end of #1's chosen interval: #1
    # shared the platform with her.
    assert focus_window(contents, margin_s=2.0) == (T0, T0 + 14 * s)
    assert focus_window(FileContents({P.key("crossings"): crossings[1:]}), margin_s=0.0) == (
        T0 + 8 * s, T0 + 15 * s)
    assert focus_window(FileContents()) is None


def test_live_view_saves_what_crosses_a_real_zenoh_hub(tmp_path: Path, hub_endpoint: str) -> None:
    rrd = tmp_path / "live.rrd"
    settings = Settings(bus=BusSettings(farm=FARM, scale=SCALE, connect=(hub_endpoint,)))
    hub_bus = BusSettings(farm=FARM, scale=SCALE, mode="router", listen=(hub_endpoint,), connect=())
    publisher_bus = BusSettings(farm=FARM, scale=SCALE, connect=(hub_endpoint,))
    rec = rr.RecordingStream("walkweigh-test")
    rec.save(rrd)
    viz = Viz(rec)
    stop, ready = threading.Event(), threading.Event()
    messages = _hand_messages()
    with bus.open_session(hub_bus), bus.open_session(settings.bus) as view_session, \
            bus.open_session(publisher_bus) as pub_session:
        worker = threading.Thread(target=view_live, args=(view_session, settings, viz, stop, ready))
        worker.start()
        try:
            assert ready.wait(10.0)
            pubs = {key: bus.Publisher(pub_session, key) for key, _ in messages}
            for pub in pubs.values():
                assert pub.wait_matching(10.0), f"nobody subscribed to {pub.key}"
            for key, msg in messages:
                pubs[key].put(msg)
            deadline = time.monotonic() + 20.0
            while viz.logged < len(messages) and time.monotonic() < deadline:
                time.sleep(0.02)
        finally:
            stop.set()
            worker.join(10.0)
    rec.flush()
    rec.disconnect()
    assert viz.logged == len(messages)
    _check_hand_rrd(rrd)



def _listening_hosts(port: int) -> set[str]:
    """Local addresses listening on a TCP port (Linux ``/proc/net/tcp``, IPv4 and IPv6)."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                host, hexport = local.rsplit(":", 1)
                if state == "0A" and int(hexport, 16) == port:
                    out.add(host)
    return out


def _shows_filtered_force(png: bytes) -> bool:
    """The screenshot has the filtered-force line drawn (its colour, on enough pixels)."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    target = np.array([0x15, 0x65, 0xC0])
    return int((np.abs(rgb - target).max(axis=2) <= 16).sum()) > 300


def test_web_viewer_serves_on_loopback_and_headless_chromium_renders_the_data(
        tmp_path: Path) -> None:
    assert shutil.which("chromium"), "Debian's chromium is part of the test environment"
    server = start_rerun(web=True)
    try:
        grpc_port = int(server.grpc_url.rsplit(":", 1)[1].split("/")[0])
        web_port = int(server.web_url.split(":")[2].split("/")[0])
        for port in (grpc_port, web_port):
            assert _listening_hosts(port) == {"0100007F"}, "must listen on 127.0.0.1 only"
        rec = rr.RecordingStream("walkweigh-web-test")
        rec.connect_grpc(server.grpc_url, default_blueprint=blueprint([P]))
        viz = Viz(rec)
        for key, msg in _hand_messages():
            viz.log(key, msg)
        rec.flush()
        png = tmp_path / "web.png"
        page = screenshot_web(server.web_url, png, wait_s=45.0, ready=_shows_filtered_force)
        rec.disconnect()
    finally:
        server.stop()
    assert page["title"] == "Rerun Viewer" and page["canvases"] >= 1
    assert page["ready"], f"no filtered force drawn after {page['waited_s']} s (see {png})"
    assert Image.open(png).size == (1600, 1000)
