"""The ``walkweigh`` command line: one entry point for the services and the tools.

With the offline pipeline, the only code that imports several services.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from shared.service import add_common_args, environ, settings_from_args, setup_logging

log = logging.getLogger("walkweigh")


def _service(name: str) -> tuple[Callable[[argparse.ArgumentParser], None], Callable]:
    if name == "acquire":
        from services.acquire import service as s
    elif name == "segment":
        from services.segment import service as s  # type: ignore[no-redef]
    elif name == "estimate":
        from services.estimate import service as s  # type: ignore[no-redef]
    else:
        from services.store import service as s  # type: ignore[no-redef]
    return s.add_args, s.run


_SERVICES = (
    ("acquire", "read the scale and the RFID reader (or the simulator) and publish"),
    ("segment", "find crossings in the force signal (thesis ch. 5)"),
    ("estimate", "weigh each crossing (thesis ch. 6)"),
    ("store", "record everything to MCAP and weights to the database; answer queries"),
)


def _add_service_parsers(sub: argparse._SubParsersAction, only: str | None = None) -> None:
    for name, helptext in _SERVICES:
        if only is not None and name != only:
            continue
        p = sub.add_parser(name, help=helptext, description=helptext)
        add_args, run = _service(name)
        add_args(p)
        p.set_defaults(func=run)


def _cmd_up(args: argparse.Namespace, env) -> int:
    from services.up import up

    return up(args, env)


def _add_up(sub: argparse._SubParsersAction) -> None:
    from services.acquire.service import add_args as acquire_args

    p = sub.add_parser("up", help="run the whole system: hub, four services, weights printed",
                       description="Start the bus hub and the four services (simulated scale by "
                                   "default); print each weight as it arrives.")
    acquire_args(p)
    p.add_argument("--hub", default="tcp/127.0.0.1:7447",
                   help="endpoint the embedded router listens on (default %(default)s)")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="one JSON object per weight")
    p.add_argument("--method", help="estimator (default: chosen by measurement)")
    p.add_argument("--herd", help="HERD.csv to import before starting")
    p.add_argument("--view", nargs="?", const="auto", metavar="web|native|FILE.rrd",
                   help="show the running system in Rerun: the web viewer on 127.0.0.1, the native "
                        "viewer, or save to an .rrd file (default: native with a display, else web)")
    p.set_defaults(func=_cmd_up)


def _cmd_import_csv(args: argparse.Namespace, env) -> int:
    from services.pipeline import import_csv

    settings = settings_from_args(args, env)
    setup_logging(settings.log_level, "import-csv", args.log_json)
    try:
        rep = import_csv(args.samples, args.rfid, args.out, settings.bus.farm, settings.bus.scale)
    except (ValueError, OSError) as exc:
        print(f"walkweigh import-csv: {exc}", file=sys.stderr)
        return 2
    print(f"{args.out}: {rep.samples} samples, {rep.tags} tag reads", file=sys.stderr)
    for reason, n in sorted(rep.rejected.items()):
        print(f"  rejected {n} row(s): {reason}", file=sys.stderr)
    if rep.times_spread:
        print(f"  {rep.times_spread} sample time(s) repeated the one before (times coarser than "
              "the sample rate): spread evenly up to the next time", file=sys.stderr)
    for ex in rep.examples:
        print(f"    e.g. {ex}", file=sys.stderr)
    return 0


def _cmd_process(args: argparse.Namespace, env) -> int:
    from services.pipeline import process_file
    from services.segment.stream import read_learned_file, write_learned_file
    from services.store.db import read_herd_csv

    extra = {"estimate": {"method": args.method}}
    settings = settings_from_args(args, env, extra)
    setup_logging(settings.log_level, "process", args.log_json)
    herd: dict[str, float] = {}
    try:
        if args.herd:
            herd, problems = read_herd_csv(args.herd)
            for p in problems[:10]:
                log.warning("%s: %s", args.herd, p)
        if not Path(args.recording).is_file():
            raise ValueError(f"{args.recording} does not exist")
        start = None
        if args.learned_from:
            start = read_learned_file(args.learned_from)
            if start is None:
                raise ValueError(f"{args.learned_from} does not exist")
        learned: dict[str, object] = {}
        state: dict[str, object] = {}
        results = process_file(args.recording, settings, herd, args.out, learned,
                               learned_from=start, learned_to=state)
        if args.learned_to and state:
            write_learned_file(args.learned_to, state)
    except (ValueError, OSError) as exc:
        print(f"walkweigh process: {exc}", file=sys.stderr)
        return 2
    if args.out is None:
        for r in results:
            print(json.dumps(r.record()))
    weighed = sum(r.weight_kg is not None for r in results)
    print(f"{len(results)} crossings, {weighed} weighed", file=sys.stderr)
    if learned:
        from services.segment.crossings import describe_learned

        print(f"segmenter learned: {describe_learned(learned)}", file=sys.stderr)
    return 0


def _cmd_replay(args: argparse.Namespace, env) -> int:
    import math

    from services.acquire.service import main as acquire_main
    from shared.bus import open_session
    from shared.service import stop_on_signals

    overrides = {"acquire": {"source": "replay", "replay_file": args.recording,
                             "speed": math.inf if args.max else args.speed}}
    settings = settings_from_args(args, env, overrides)
    setup_logging(settings.log_level, "replay", args.log_json)
    if not Path(args.recording).is_file():
        print(f"walkweigh replay: {args.recording} does not exist", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with open_session(settings.bus) as session:
        return acquire_main(session, settings, stop)


def _cmd_recover(args: argparse.Namespace, env) -> int:
    from shared.recording import recover

    out = args.out or str(Path(args.recording).with_suffix(".recovered.mcap"))
    try:
        n, rep = recover(args.recording, out)
    except (ValueError, OSError) as exc:
        print(f"walkweigh recover: {exc}", file=sys.stderr)
        return 2
    state = "truncated" if rep.truncated else "complete"
    print(f"{out}: {n} messages recovered from a {state} file {rep.error}".rstrip())
    return 0


def _cmd_sim(args: argparse.Namespace, env) -> int:
    from services.simtools import write_sim

    write_sim(args)
    return 0


def _cmd_herd_import(args: argparse.Namespace, env) -> int:
    from services.store.db import Database

    settings = settings_from_args(args, env)
    db = Database(settings.store.database_path())
    try:
        n, problems = db.import_herd(args.file)
    except (ValueError, OSError) as exc:
        print(f"walkweigh herd import: {exc}", file=sys.stderr)
        return 2
    finally:
        db.close()
    print(f"{n} cows imported into {settings.store.database_path()}")
    for p in problems:
        print(f"  rejected {p}", file=sys.stderr)
    return 0


#: Modules that contribute subcommands: each has ``add_parsers(subparsers)``, and each parser it
#: adds sets ``func(args, environ) -> int``.
_COMMAND_MODULES = (
    "services.acquire.commands",
    "services.estimate.commands",
    "services.store.commands",
    "services.evaluation",
    "services.view",
)


def _add_import_csv(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import-csv", help="convert samples + RFID CSV files into an MCAP recording")
    add_common_args(p)
    p.add_argument("--samples", required=True, help="CSV with header t,force_kg (t: s since epoch)")
    p.add_argument("--rfid", help="CSV with header t,tag")
    p.add_argument("--out", required=True, help="MCAP file to write")
    p.set_defaults(func=_cmd_import_csv)


def _add_process(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("process", help="weigh every crossing of a recording, offline")
    add_common_args(p)
    p.add_argument("recording", help="MCAP recording")
    p.add_argument("--herd", help="HERD.csv: tag,reference_weight_kg (a cow's reference until she "
                   "has good weighings in the recording, as the store gives it live)")
    p.add_argument("--out", help="JSON-lines output (default: standard output)")
    p.add_argument("--method", help="estimator (default: chosen by measurement)")
    p.add_argument("--learned-from", metavar="FILE",
                   help="start from what a segmenter learned of the scale (the segment "
                   "service's segmenter-FARM-SCALE.json in the data dir, or a --learned-to "
                   "file); default: as a new scale")
    p.add_argument("--learned-to", metavar="FILE",
                   help="write what the segmenter learned here at the end")
    p.set_defaults(func=_cmd_process)


def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="publish a recording back onto the bus")
    add_common_args(p)
    p.add_argument("recording", help="MCAP recording")
    p.add_argument("--speed", type=float, default=1.0, help="multiple of real time")
    p.add_argument("--max", action="store_true", help="as fast as possible")
    p.set_defaults(func=_cmd_replay)


def _add_recover(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="rewrite an MCAP file whose writer was killed")
    p.add_argument("recording")
    p.add_argument("--out", help="output file (default: <name>.recovered.mcap)")
    p.set_defaults(func=_cmd_recover)


def _add_sim(sub: argparse._SubParsersAction) -> None:
    from services.simtools import add_sim_args

    p = sub.add_parser("sim", help="write a simulated session as CSV files (+ truth, herd)")
    add_sim_args(p)
    p.set_defaults(func=_cmd_sim)


def _add_herd(sub: argparse._SubParsersAction) -> None:
    herd = sub.add_parser("herd", help="the herd file")
    hs = herd.add_subparsers(dest="herd_command", required=True, metavar="ACTION")
    p = hs.add_parser("import", help="import HERD.csv (tag,reference_weight_kg) into the database")
    add_common_args(p)
    p.add_argument("file")
    p.set_defaults(func=_cmd_herd_import)


#: The commands this module defines, in ``--help`` order (the command modules' come between
#: ``sim`` and ``herd``).
_OWN_COMMANDS: dict[str, Callable[[argparse._SubParsersAction], None]] = {
    "import-csv": _add_import_csv, "process": _add_process, "replay": _add_replay,
    "recover": _add_recover, "sim": _add_sim, "herd": _add_herd,
}


def build_parser() -> argparse.ArgumentParser:
    """The full ``walkweigh`` parser."""
    parser = argparse.ArgumentParser(
        prog="walkweigh", description="Walk-over weighing of dairy cows.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_up(sub)
    _add_service_parsers(sub)
    for name, add in _OWN_COMMANDS.items():
        if name == "herd":
            for module in _COMMAND_MODULES:
                if importlib.util.find_spec(module) is not None:
                    importlib.import_module(module).add_parsers(sub)
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``walkweigh``; return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in dict(_SERVICES):
        # A service process needs only its own parser: building the others would import every
        # service (the simulator's scipy, rerun) into each process, ~140 MB and 1.5 s apiece.
        parser = argparse.ArgumentParser(prog="walkweigh")
        _add_service_parsers(parser.add_subparsers(dest="command", required=True), only=argv[0])
    elif argv and argv[0] in _OWN_COMMANDS and not {"-h", "--help"} & set(argv[1:]):
        # the same for the offline tools: `process` should not pay for rerun and the simulator
        parser = argparse.ArgumentParser(prog="walkweigh")
        _OWN_COMMANDS[argv[0]](parser.add_subparsers(dest="command", required=True))
    else:
        parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args, environ()) or 0)
    except ValueError as exc:
        print(f"walkweigh {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
