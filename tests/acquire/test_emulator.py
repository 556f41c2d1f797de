"""The emulator fed by a simulated session, read back through SerialSource on real ports."""

import math
import queue
import threading
import time

import numpy as np
import pytest

from services.acquire.clock import RateEstimator
from services.acquire.emulator import PtyPort, SocketPort, open_port, play, serve_socket
from services.acquire.frames import FORMATS, RESOLUTION_KG, make_parser
from services.acquire.rfid import RfidParser
from services.acquire.serialio import SerialSource, Stamped
from services.acquire.simulator import simulate_session

DEADLINE_S = 30.0  # guard against hanging only


@pytest.fixture(scope="module")
def session():
    return simulate_session(seed=21, n_cows=3)


class Reader:
    def __init__(self, url, parser, rate=None):
        self.source = SerialSource(
            url, parser, rate=rate, read_timeout_s=0.02, silent_after_s=5.0,
            backoff_initial_s=0.02, backoff_max_s=0.2,
        )
        self.stop = threading.Event()
        self.q = queue.Queue()
        self.thread = threading.Thread(target=self.source.run, args=(self.stop, self.q.put))
        self.thread.daemon = True
        self.thread.start()
        end = time.monotonic() + DEADLINE_S
        while self.source.opens < 1:  # open() discards what arrived before: wait for it
            assert time.monotonic() < end, "port never opened"
            time.sleep(0.01)

    def collect(self, n):
        out = []
        end = time.monotonic() + DEADLINE_S
        while len(out) < n and time.monotonic() < end:
            try:
                item = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            if isinstance(item, Stamped):
                out.append(item)
        self.stop.set()
        self.thread.join(DEADLINE_S)
        assert not self.thread.is_alive()
        return out


def play_and_read(session, fmt, transport, speed=math.inf, tag_style="iso"):
    if transport == "pty":
        scale_port, rfid_port = PtyPort(), PtyPort()
    else:
        scale_port, rfid_port = serve_socket(), serve_socket()
    try:
        scale = Reader(scale_port.url, make_parser(fmt), RateEstimator(session.rate_hz))
        rfid = Reader(rfid_port.url, RfidParser())
        if transport == "socket":
            assert scale_port.wait_for_client(DEADLINE_S)
            assert rfid_port.wait_for_client(DEADLINE_S)
        stats = play(
            session.force_kg, session.rate_hz, session.tag_t_s, session.tag_ids,
            scale_port, rfid_port, fmt, speed=speed, tag_style=tag_style,
        )
        samples = scale.collect(session.force_kg.size)
        tags = rfid.collect(len(session.tag_ids))
    finally:
        scale_port.close()
        rfid_port.close()
    return stats, samples, tags, scale.source


@pytest.mark.parametrize("fmt", FORMATS)
def test_session_round_trip_over_pty(session, fmt):
    stats, samples, tags, source = play_and_read(session, fmt, "pty")
    n = session.force_kg.size
    assert stats.n_samples == n and stats.n_tags == len(session.tag_ids) and not stats.stopped
    assert len(samples) == n
    w = np.array([s.value.weight_kg for s in samples])
    assert np.max(np.abs(w - session.force_kg)) <= RESOLUTION_KG[fmt] / 2 + 1e-9
    assert not any(s.value.overload for s in samples)
    assert source.parser.n_rejected == 0 and source.parser.discarded_bytes == 0
    assert [s.seq for s in samples] == list(range(n))
    t = np.array([s.t_ns for s in samples])
    assert np.all(np.diff(t) > 0)
    assert [x.value.tag for x in tags] == list(session.tag_ids)


@pytest.mark.parametrize(("fmt", "style"), [("toledo", "tiris"), ("sma", "hex"), ("ad", "allflex")])
def test_session_round_trip_over_socket(session, fmt, style):
    stats, samples, tags, _ = play_and_read(session, fmt, "socket", tag_style=style)
    w = np.array([s.value.weight_kg for s in samples])
    assert w.size == session.force_kg.size
    assert np.max(np.abs(w - session.force_kg)) <= RESOLUTION_KG[fmt] / 2 + 1e-9
    assert [x.value.tag for x in tags] == list(session.tag_ids)


def test_paced_play_keeps_order_and_motion_flags(session):
    # 40x real time: ~0.7 s for the 29 s session; pacing and blocks go through the paced path
    stats, samples, tags, _ = play_and_read(session, "rinstrum", "pty", speed=40.0)
    assert len(samples) == session.force_kg.size and len(tags) == len(session.tag_ids)
    assert not stats.stopped
    stable = np.array([s.value.stable for s in samples])
    lag = round(0.1 * session.rate_hz)
    moving = np.abs(session.force_kg[lag:] - session.force_kg[:-lag]) > 5.0
    assert np.array_equal(~stable[lag:], moving)
    assert 0 < moving.sum() < moving.size  # the flag carries information


def test_overload_beyond_capacity():
    force = np.array([100.0, 3500.0, -3500.0, 200.0])
    got = []

    class Sink:
        def write(self, data):
            got.append(data)

    play(force, 100.0, [], [], Sink(), None, "ad", speed=math.inf)
    p = make_parser("ad")
    out = p.feed(b"".join(got))
    assert [r.overload for r in out] == [False, True, True, False]
    assert out[0].weight_kg == 100.0 and out[3].weight_kg == 200.0


def test_stop_event_ends_play_early():
    stop = threading.Event()
    writes = []

    class StopAfterFirst:
        def write(self, data):
            writes.append(data)
            stop.set()

    stats = play(np.zeros(100_000), 100.0, [], [], StopAfterFirst(), None, "line",
                 speed=1.0, stop_event=stop)
    assert stats.stopped and len(writes) == 1
    assert 0 < stats.n_samples < 100_000


def test_socket_with_no_client_drops_bytes():
    with serve_socket() as server:
        assert server.write(b"12.5\r\n") == 0
        assert server.dropped_bytes == 6 and server.n_clients == 0


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"fmt": "xml"}, "scale format"),
        ({"speed": 0.0}, "speed"),
        ({"rate_hz": -1.0}, "rate_hz"),
        ({"tag_style": "morse"}, "tag style"),
        ({"tag_t_s": [1.0, 2.0]}, "differ in length"),
        ({"tag_t_s": [2.0, 1.0], "tag_ids": ["982000001088420"] * 2}, "sorted"),
        ({"tag_t_s": [1.0], "tag_ids": ["98200000108842"]}, "15 digits"),
        ({"scale_port": 42}, "write"),
    ],
)
def test_play_validation(kw, match):
    args = {
        "force_kg": np.zeros(10), "rate_hz": 100.0, "tag_t_s": [], "tag_ids": [],
        "scale_port": None, "rfid_port": None, "fmt": "line", "speed": math.inf,
    }
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        play(**args)


def test_open_port_specs():
    pty = open_port("pty")
    server = open_port("tcp:0")
    try:
        assert isinstance(pty, PtyPort) and pty.url.startswith("/dev/")
        assert isinstance(server, SocketPort) and server.url.startswith("socket://127.0.0.1:")
        assert server.port > 0
    finally:
        pty.close()
        server.close()
    assert open_port("/dev/ttyUSB0") == "/dev/ttyUSB0"
    with pytest.raises(ValueError, match="tcp:PORT"):
        open_port("tcp:http")


def test_play_to_a_pyserial_url():
    # a URL string is opened with serial_for_url, as a bench port would be; here the "port" is
    # a serial-to-TCP bridge: a plain listening socket that the emulator connects to
    import socket

    with socket.create_server(("127.0.0.1", 0)) as listener:
        url = f"socket://127.0.0.1:{listener.getsockname()[1]}"
        result = {}
        player = threading.Thread(
            target=lambda: result.update(
                stats=play(np.array([1.5, 2.5, 3.5]), 100.0, [], [], url, None, "sma",
                           speed=math.inf)
            )
        )
        player.start()
        listener.settimeout(DEADLINE_S)
        conn, _ = listener.accept()
        with conn:
            conn.settimeout(DEADLINE_S)
            data = b""
            while chunk := conn.recv(4096):  # the emulator closes its port when done
                data += chunk
        player.join(DEADLINE_S)
    assert result["stats"].n_samples == 3
    assert [r.weight_kg for r in make_parser("sma").feed(data)] == [1.5, 2.5, 3.5]


def test_line_counts_at_1khz_with_calibration():
    # raw load-cell counts at 1 kHz, the fastest input the line format is meant for
    rng = np.random.default_rng(8)
    counts = np.round(81234 + rng.normal(0, 2, 5000) + np.linspace(0, 48000, 5000))
    lines = b"".join(f"{int(c)}\r\n".encode() for c in counts)
    cal = (81234.0, 0.0125)
    with PtyPort() as pty:
        reader = Reader(pty.url, make_parser("line", cal), RateEstimator(1000.0))
        pty.write(lines)
        got = reader.collect(counts.size)
    assert [s.value.raw_counts for s in got] == counts.astype(int).tolist()
    w = np.array([s.value.weight_kg for s in got])
    assert np.allclose(w, (counts - 81234.0) * 0.0125)
    assert np.all(np.diff([s.t_ns for s in got]) > 0)
