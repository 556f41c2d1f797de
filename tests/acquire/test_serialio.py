"""SerialSource against real ports: pseudo-terminals and a loopback socket:// server."""

import logging
import queue
import random
import threading
import time

import pytest

from services.acquire.clock import RateEstimator
from services.acquire.emulator import PtyPort, serve_socket
from services.acquire.frames import Reading, format_frame, make_parser
from services.acquire.rfid import RfidParser, format_tag
from services.acquire.serialio import Health, SerialSource, Stamped

DEADLINE_S = 20.0  # only a guard against hanging: no test asserts on elapsed time


class Running:
    def __init__(self, source):
        self.source = source
        self.stop = threading.Event()
        self.q = queue.Queue()
        self.seen = []
        self.thread = threading.Thread(target=source.run, args=(self.stop, self.q.put))
        self.thread.daemon = True
        self.thread.start()

    def until(self, pred, what, poke=None):
        """Collect items until pred(item); call poke() whenever nothing came for 0.1 s."""
        end = time.monotonic() + DEADLINE_S
        while time.monotonic() < end:
            try:
                item = self.q.get(timeout=0.1)
            except queue.Empty:
                if poke is not None:
                    poke()
                continue
            self.seen.append(item)
            if pred(item):
                return item
        pytest.fail(f"gave up waiting for {what}; saw {self.seen[-5:]}")

    def until_state(self, state):
        return self.until(lambda x: isinstance(x, Health) and x.state == state, state)

    def readings(self):
        return [x for x in self.seen if isinstance(x, Stamped)]

    def health(self):
        return [x for x in self.seen if isinstance(x, Health)]

    def wait_open(self, n=1):
        end = time.monotonic() + DEADLINE_S
        while self.source.opens < n:
            if time.monotonic() > end:
                pytest.fail("port never opened")
            time.sleep(0.01)

    def close(self):
        self.stop.set()
        self.thread.join(DEADLINE_S)
        assert not self.thread.is_alive()


def ad(w):
    return format_frame("ad", Reading(w, True, False, False))


def uart_misread(data, tx_baud, rx_baud):
    """Bytes a UART at rx_baud decodes from data sent 8N1 at tx_baud (framing errors dropped)."""
    bits = []
    for b in data:
        bits += [0] + [(b >> k) & 1 for k in range(8)] + [1]
    bits += [1] * 20
    level = lambda t: bits[min(int(t * tx_baud), len(bits) - 1)]  # noqa: E731
    out = bytearray()
    t, end, step = 0.0, len(bits) / tx_baud, 1.0 / (8 * rx_baud)
    while t < end:
        if level(t) == 1:
            t += step  # hunt for a start bit at 8x oversampling, as UARTs do
            continue
        sample = [level(t + (k + 0.5) / rx_baud) for k in range(10)]
        if sample[9] == 1:  # valid stop bit; a framing error loses the byte
            out.append(sum(bit << k for k, bit in enumerate(sample[1:9])))
        t += 9.5 / rx_baud
    return bytes(out)


def src(url, parser, **kw):
    kw.setdefault("read_timeout_s", 0.02)
    kw.setdefault("silent_after_s", 0.3)
    kw.setdefault("backoff_initial_s", 0.02)
    kw.setdefault("backoff_max_s", 0.2)
    return SerialSource(url, parser, **kw)


def test_pty_frames_split_anywhere_arrive_in_order_with_increasing_times():
    rng = random.Random(4)
    with PtyPort() as pty:
        run = Running(src(pty.url, make_parser("ad"), rate=RateEstimator(100.0)))
        run.wait_open()
        stream = b"".join(ad(i * 0.25) for i in range(300))
        pos = 0
        while pos < len(stream):  # write in random pieces, frames cut anywhere
            n = rng.randrange(1, 64)
            pty.write(stream[pos : pos + n])
            pos += n
        run.until(lambda x: isinstance(x, Stamped) and x.seq == 299, "300 readings")
        run.close()
    got = run.readings()
    assert [r.value.weight_kg for r in got] == pytest.approx([i * 0.25 for i in range(300)])
    assert [r.seq for r in got] == list(range(300))
    t = [r.t_ns for r in got]
    assert all(b > a for a, b in zip(t, t[1:], strict=False))
    assert all(r.t_ns <= r.arrival_ns + 300 for r in got)
    assert [h.state for h in run.health()] == ["ok"]
    assert run.source.health().frames_ok == 300


def test_silent_line_gives_one_event_and_resumes(caplog):
    caplog.set_level(logging.INFO, logger="services.acquire.serialio")
    with PtyPort() as pty:
        run = Running(src(pty.url, make_parser("ad"), reopen_silent_s=None))
        run.wait_open()
        pty.write(ad(1.0) * 3)
        run.until_state("ok")
        silent = run.until_state("silent")
        time.sleep(1.0)  # stay silent for three more silence periods: still one event
        pty.write(ad(2.0))
        run.until_state("ok")
        run.until(lambda x: isinstance(x, Stamped) and x.value.weight_kg == 2.0, "2 kg")
        run.close()
    states = [h.state for h in run.health()]
    assert states == ["ok", "silent", "ok"]
    assert silent.frames_ok == 3 and silent.bytes_in == 3 * len(ad(1.0))
    lines = [r for r in caplog.records if "silent" in r.getMessage()]
    assert len(lines) == 1 and pty.url in lines[0].getMessage()


def test_silent_line_is_reopened_with_backoff_and_resumes():
    with PtyPort() as pty:
        run = Running(src(pty.url, make_parser("ad"), reopen_silent_s=0.3))
        run.wait_open()
        pty.write(ad(1.0))
        run.until_state("ok")
        run.until_state("silent")
        run.wait_open(3)  # reopened twice while silent
        n = run.source.opens
        # a frame written just before a reopen is discarded by open(): repeat until one is seen
        run.until(
            lambda x: isinstance(x, Stamped) and x.value.weight_kg == 5.0,
            "5 kg",
            poke=lambda: pty.write(ad(5.0)),
        )
        run.close()
    assert [h.state for h in run.health()] == ["ok", "silent", "ok"]
    assert run.source.reconnects >= 2 and n >= 3


def test_garbage_from_baud_mismatch_then_recovery(caplog):
    caplog.set_level(logging.INFO, logger="services.acquire.serialio")
    rng = random.Random(9)
    with PtyPort() as pty:
        run = Running(src(pty.url, make_parser("ad"), garbage_after_bytes=200))
        run.wait_open()
        pty.write(ad(1.0))
        run.until_state("ok")
        # what a UART at the wrong baud rate delivers: bytes with the odd line end in them
        noise = bytes(rng.choice(b"\x00\xf0\x80\xfe\x0a\x0d\x78\x86") for _ in range(2000))
        pty.write(noise)
        bad = run.until_state("garbage")
        # the noise's unterminated tail swallows the first frame after it: send three
        pty.write(ad(3.0) * 3)
        run.until(lambda x: isinstance(x, Stamped) and x.seq == 2, "two frames after noise")
        run.close()
    assert [h.state for h in run.health()] == ["ok", "garbage", "ok"]
    assert bad.frames_rejected + bad.discarded_bytes > 0
    assert "baud" in bad.detail
    weights = [r.value.weight_kg for r in run.readings()]
    assert weights == [1.0, 3.0, 3.0]  # no reading made of noise
    assert run.source.parser.rejects["bad_header"] > 0
    assert len([r for r in caplog.records if "garbage" in r.getMessage()]) == 1


@pytest.mark.parametrize(("fmt", "tx_baud"), [("ad", 19200), ("toledo", 4800), ("sma", 2400)])
def test_real_baud_mismatch_is_reported_as_garbage(fmt, tx_baud):
    frames = b"".join(format_frame(fmt, Reading(400.0 + i, True, False, False)) for i in range(200))
    assert uart_misread(frames, 9600, 9600) == frames  # the UART model itself is right
    noise = uart_misread(frames, tx_baud, 9600)
    assert noise and noise != frames
    with PtyPort() as pty:
        run = Running(src(pty.url, make_parser(fmt), garbage_after_bytes=128))
        run.wait_open()
        pty.write(noise)
        bad = run.until_state("garbage")
        run.close()
    assert not run.readings()  # a misread line is never published as a weight
    assert bad.bytes_in >= 128 and bad.frames_ok == 0


def test_socket_unplug_and_back_resumes_by_itself(caplog):
    caplog.set_level(logging.INFO, logger="services.acquire.serialio")
    server = serve_socket("127.0.0.1", 0)
    port = server.port
    run = Running(src(server.url, make_parser("ad"), silent_after_s=5.0))
    try:
        assert server.wait_for_client(DEADLINE_S)
        run.wait_open(1)  # open() discards what arrived before it returned
        server.write(ad(1.0) * 5)
        run.until(lambda x: isinstance(x, Stamped) and x.seq == 4, "5 readings")
        server.close()  # unplug
        run.until_state("disconnected")
        time.sleep(0.8)  # several failed reconnects (connection refused) meanwhile
        server = serve_socket("127.0.0.1", port)  # plug back in on the same port
        assert server.wait_for_client(DEADLINE_S)
        run.wait_open(2)
        server.write(ad(7.0) * 5)
        run.until(lambda x: isinstance(x, Stamped) and x.seq == 9, "5 more readings")
    finally:
        run.close()
        server.close()
    assert [h.state for h in run.health()] == ["ok", "disconnected", "ok"]
    assert [r.value.weight_kg for r in run.readings()] == [1.0] * 5 + [7.0] * 5
    assert run.source.reconnects == 1  # refused attempts are not opens
    assert len([r for r in caplog.records if "disconnected" in r.getMessage()]) == 1


def test_pty_unplug_reports_disconnected():
    pty = PtyPort()
    run = Running(src(pty.url, RfidParser()))
    run.wait_open()
    pty.write(format_tag("982000001088420", "allflex"))
    tag = run.until(lambda x: isinstance(x, Stamped), "a tag")
    pty.close()  # the USB adapter is pulled: the device path disappears
    h = run.until_state("disconnected")
    # stop at once: a freed pty number is soon reused by another process, and a retrying
    # reader would open that one (the socket test covers retry and resume)
    run.close()
    assert tag.value.tag == "982000001088420" and tag.t_ns == tag.arrival_ns
    assert h.frames_ok == 1
    assert [x.state for x in run.health()] == ["ok", "disconnected"]


def test_exclusive_open_refuses_a_second_reader():
    with PtyPort() as pty:
        first = Running(src(pty.url, make_parser("ad")))
        first.wait_open()
        second = Running(src(pty.url, make_parser("ad")))
        h = second.until_state("disconnected")
        pty.write(ad(9.0))
        first.until(lambda x: isinstance(x, Stamped), "the reading, in the first reader")
        second.close()
        first.close()
    assert "cannot open" in h.detail and second.source.opens == 0


def test_never_available_port_and_prompt_stop():
    run = Running(src("/dev/does-not-exist-walkweigh", make_parser("line"), backoff_max_s=5.0))
    h = run.until_state("disconnected")
    assert "cannot open" in h.detail
    run.close()  # a stop during a backoff wait ends the thread (join is bounded above)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"baudrate": 0}, "baudrate"),
        ({"read_timeout_s": 0.0}, "read_timeout_s"),
        ({"silent_after_s": 0.01}, "silent_after_s"),
        ({"reopen_silent_s": 0.1}, "reopen_silent_s"),
        ({"garbage_after_bytes": 0}, "garbage_after_bytes"),
        ({"backoff_initial_s": 1.0, "backoff_max_s": 0.5}, "backoff"),
    ],
)
def test_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        src("socket://127.0.0.1:9", make_parser("line"), **kw)
    with pytest.raises(ValueError, match="url"):
        SerialSource("", make_parser("line"))
