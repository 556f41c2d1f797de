"""How fast ``walkweigh view REC.mcap`` turns a recording into a Rerun ``.rrd``.

Simulates a long recording (milking groups of the simulated herd, one after the other),
segments and weighs it once (not timed) and writes it as store would have recorded it —
samples, tag reads, detector traces, crossings, weights — with ``shared.recording.McapWriter``.
Then times the conversion: reading and decoding the MCAP file, and logging everything in bulk
to an ``.rrd`` file. The figure is seconds of conversion per simulated day (24 h of samples).

    python benchmarks/view.py --groups 12 --cows 30
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import rerun as rr

from services.acquire.sources import Samples, session_events, sim_sessions
from services.view import convert_file
from shared import messages as m
from shared.config import load_settings
from shared.recording import McapWriter
from shared.viz import ScalePaths, Viz, blueprint

FARM, SCALE = "demo", "scale1"
T0 = 1_700_000_000_000_000_000


class _ToMcap:
    """Takes what ``convert_file`` logs and writes it to an MCAP file."""

    def __init__(self, writer: McapWriter) -> None:
        self.writer = writer

    def log_many(self, key: str, msgs: list[m.Message]) -> None:
        for msg in msgs:
            self.writer.write_message(key, msg)


def make_recording(path: Path, seed: int, cows: int, groups: int) -> float:
    """Write a simulated, fully processed recording; return its duration in s."""
    p = ScalePaths(FARM, SCALE)
    raw = path.with_suffix(".raw.mcap")
    first = 0
    t_first = t_last = T0
    with McapWriter(raw) as w:
        n_b = n_t = 0
        for sess in sim_sessions(seed, cows, groups, 100.0, T0):
            for ev in session_events(sess, 100):
                if isinstance(ev, Samples):
                    w.write_message(p.key("samples"), m.SampleBatch(
                        seq=n_b, t_ns=int(ev.t_ns[0]), scale=SCALE, rate_hz=ev.rate_hz,
                        sample_t_ns=ev.t_ns.tolist(), force_kg=ev.force_kg.tolist(),
                        first_index=first), log_time_ns=int(ev.t_ns[-1]))
                    first += len(ev.t_ns)
                    n_b += 1
                    t_last = int(ev.t_ns[-1])
                else:
                    w.write_message(p.key("tags"), m.TagRead(seq=n_t, t_ns=ev.t_ns, scale=SCALE,
                                                             tag=ev.tag, raw=ev.raw))
                    n_t += 1
    with McapWriter(path) as w:
        # convert_file hands every message, raw and derived, to ``log_many``: here it goes to
        # the full recording instead of Rerun.
        convert_file(raw, _ToMcap(w), load_settings(None, {}))  # type: ignore[arg-type]
    raw.unlink()
    return (t_last - t_first) / 1e9


def convert(src: Path, dst: Path) -> tuple[float, float, dict[str, int]]:
    """Time ``view REC.mcap --save`` the way the command does it.

    Returns (read, decode and log s; final flush to disk s; messages per key name).
    """
    t0 = time.perf_counter()
    rec = rr.RecordingStream("walkweigh-benchmark")
    rec.save(dst)
    rep = convert_file(src, Viz(rec), load_settings(None, {}))
    rec.send_blueprint(blueprint(rep.scales, rep.focus_ns))
    t1 = time.perf_counter()
    rec.flush()
    rec.disconnect()
    counts = rep.counts
    return t1 - t0, time.perf_counter() - t1, counts


def main() -> None:
    """Print the conversion figures."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--cows", type=int, default=30, help="cows per milking group")
    ap.add_argument("--groups", type=int, default=12, help="milking groups, back to back")
    ap.add_argument("--keep", help="folder to keep the .mcap and .rrd in")
    args = ap.parse_args()
    os.environ.setdefault("CI", "1")  # Rerun's analytics stay off
    folder = Path(args.keep or tempfile.mkdtemp(prefix="walkweigh-view-bench-"))
    folder.mkdir(parents=True, exist_ok=True)
    src, dst = folder / "long.mcap", folder / "long.rrd"
    t = time.perf_counter()
    duration_s = make_recording(src, args.seed, args.cows, args.groups)
    print(f"simulated {args.groups} groups x {args.cows} cows: {duration_s / 3600:.2f} h of "
          f"100 Hz samples, {src.stat().st_size / 1e6:.1f} MB MCAP "
          f"(made in {time.perf_counter() - t:.0f} s)")
    cpu0 = time.process_time()
    read_s, flush_s, counts = convert(src, dst)
    cpu_s = time.process_time() - cpu0
    total = read_s + flush_s
    per_day = total * 86400.0 / duration_s
    print(f"messages: {counts}")
    print(f"read, decode, log {read_s:.2f} s + final flush {flush_s:.2f} s "
          f"({dst.stat().st_size / 1e6:.1f} MB .rrd); CPU {cpu_s:.2f} s, all threads")
    print(f"{per_day:.1f} s per simulated day (24 h of one scale's samples at 100 Hz), "
          f"wall clock; CPU {cpu_s * 86400.0 / duration_s:.1f} s per day")
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process {rss_mb:.0f} MB (simulation included)")
    if not args.keep:
        src.unlink()
        dst.unlink()
        folder.rmdir()


if __name__ == "__main__":
    main()
