"""``rdv-mav replay``: read and summarise any tlog; re-emit it over UDP; re-execute a bridge log.

Exit codes: 0 done (``--check``: only if the re-execution is bit-exact); 1 ``--check`` found
mismatches; 2 bad command line, unreadable file, no MAVLink records, or ``--check`` on a log no
rdv-mav bridge recorded; 130 interrupted (``--play``).
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from pathlib import Path

EXIT_OK, EXIT_MISMATCH, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "replay",
        help="summarise a .tlog; re-emit it over UDP (--play); re-execute a bridge's log (--check, --out)",
        description="Read a .tlog robustly (any recorder: rdv-mav bridges, MAVProxy, other ground stations; MAVLink 1 "
        "and 2; common, ardupilotmega and rdv-mav messages) and print what is in it: messages by type and by source, "
        "rates, gaps, time span, and what was skipped (unknown ids, CRC failures, garbage, a truncated last record, "
        "timestamps stepping back). For a log an rdv-mav bridge recorded, --check / --out re-execute the bridge "
        "offline and compare or write its setpoints. --play re-emits the frames over UDP with their recorded timing. "
        "Docs: docs/replay.md.",
    )
    p.add_argument("tlog", metavar="TLOG", help="the .tlog file (8-byte big-endian µs stamp + one MAVLink frame per record)")
    p.add_argument("--check", action="store_true",
                   help="bridge logs: re-execute and compare with the recorded setpoints; exit 0 only if bit-exact")  # fmt: skip
    p.add_argument("--out", metavar="DIR", help="write log_summary.json here; bridge logs: also the re-executed setpoints")
    p.add_argument("--run-config", metavar="FILE",
                   help="bridge logs: the bridge's run_config.json (default: beside TLOG)")  # fmt: skip
    p.add_argument("--json", metavar="FILE", help="also write the summary as JSON to FILE ('-': to stdout, instead of the table)")
    p.add_argument("--top-gaps", type=int, default=5, metavar="N", help="largest gaps listed (default: 5)")
    g = p.add_argument_group("re-emission over UDP (--play)")
    g.add_argument("--play", metavar="UDP_TARGET", help="send the frames to HOST:PORT (or udp:HOST:PORT) with their recorded timing")
    g.add_argument("--speed", type=float, default=None, metavar="F", help="time scale: 2 = twice as fast; 0 = as fast as possible (default: 1)")
    g.add_argument("--types", metavar="A,B", help="send only these message types (names or ids)")
    g.add_argument("--exclude-types", metavar="A,B", help="do not send these types")
    g.add_argument("--sysid", type=int, action="append", metavar="N", help="send only frames from this system id (repeatable)")
    g.add_argument("--exclude-source", action="append", metavar="S:C",
                   help="do not send frames from this system:component (repeatable; e.g. 1:191, a bridge's own output)")  # fmt: skip
    g.add_argument("--max-gap", type=float, default=None, metavar="S", help="shorten gaps in the log longer than S seconds to S")
    g.add_argument("--include-log-records", action="store_true",
                   help="also send RDV_BRIDGE_TICK, the bridge's log-only record (left out by default)")  # fmt: skip
    g.add_argument("--quiet", action="store_true", help="no progress on stderr (also for reading, --check and --out)")
    return p


def _err(msg: str) -> int:
    print(f"rdv-mav replay: {msg}", file=sys.stderr)
    return EXIT_USAGE


def _names(arg: str | None) -> list[str] | None:
    return None if arg is None else [s for s in arg.split(",") if s.strip()]


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except KeyboardInterrupt:
        print("rdv-mav replay: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _run(args: argparse.Namespace) -> int:
    from rdv_mav.config.outdir import OutDirError, check_out_dir, write_json_atomic
    from rdv_mav.progress import Progress
    from rdv_mav.replay.play import PlayError, Selection, parse_udp_target, play
    from rdv_mav.replay.summary import format_summary, summarise

    path = Path(args.tlog)
    if path.is_dir():
        hint = f"; did you mean {path / 'bridge.tlog'}?" if (path / "bridge.tlog").exists() else ""
        return _err(f"{path} is a folder: give the .tlog file{hint}")
    if not path.exists():
        return _err(f"{path}: no such file")
    play_opts = [o for o, v in (("--speed", args.speed), ("--types", args.types), ("--exclude-types", args.exclude_types),
                                ("--sysid", args.sysid), ("--exclude-source", args.exclude_source), ("--max-gap", args.max_gap),
                                ("--include-log-records", args.include_log_records)) if v not in (None, False)]  # fmt: skip
    if args.play is None and play_opts:
        return _err(f"{', '.join(play_opts)} only apply with --play HOST:PORT")
    if args.play is not None and (args.check or args.out):
        return _err("--play and --check/--out are separate runs: re-emit the log, or re-execute it")
    if args.run_config and not (args.check or args.out):
        return _err("--run-config only applies with --check or --out")
    if args.top_gaps < 0:
        return _err(f"--top-gaps {args.top_gaps}: must be >= 0")
    try:
        if args.out:
            check_out_dir(args.out, "replay", force=True)  # its own outputs only; a file is refused
        if args.json and args.json != "-" and Path(args.json).is_dir():
            raise OutDirError(f"--json {args.json}: is a folder; name a file")
    except OutDirError as e:
        return _err(str(e))
    prog = Progress("replay", enabled=not args.quiet)
    target = select = None
    if args.play is not None:
        try:
            target = parse_udp_target(args.play)
            select = Selection.from_names(_names(args.types), _names(args.exclude_types), args.sysid, args.include_log_records,
                                          args.exclude_source)  # fmt: skip
            speed = 1.0 if args.speed is None else args.speed
            if not (speed >= 0 and speed < float("inf")):
                raise PlayError(f"--speed {args.speed}: must be a finite number >= 0 (0: as fast as possible)")
            if args.max_gap is not None and not (0 <= args.max_gap < float("inf")):
                raise PlayError(f"--max-gap {args.max_gap}: must be a finite number of seconds >= 0")
        except PlayError as e:
            return _err(str(e))

    try:
        prog.phase(f"reading {path} ({path.stat().st_size / 1e6:.1f} MB)")
        s = summarise(path, top_gaps=args.top_gaps)
    except OSError as e:
        return _err(f"{path}: cannot read ({e.strerror or e})")
    prog.phase(f"read {s.stats.records} records in {prog.elapsed():.1f} s")
    d = s.as_dict()
    json_to_stdout = args.json == "-"
    report = sys.stderr if json_to_stdout else sys.stdout  # stdout holds only the JSON then
    if json_to_stdout:
        print(json.dumps(d, indent=2))
    else:
        print(format_summary(s))
        if args.json:
            write_json_atomic(Path(args.json), d)
            print(f"wrote {args.json}")
    if s.stats.records == 0:
        what = "is empty" if s.stats.file_bytes == 0 else "holds no MAVLink record"
        return _err(f"{path} {what}: a .tlog is a sequence of 8-byte big-endian µs stamps each followed by one MAVLink frame")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / "log_summary.json", d)
        print(f"wrote {out / 'log_summary.json'}", file=report)

    if args.check or args.out:
        if not s.is_bridge_log:
            if args.check:
                return _err(f"--check: {path} was not recorded by an rdv-mav bridge (no RDV_BRIDGE_TICK records): "
                            "re-execution needs a bridge's bridge.tlog; the summary above is what can be read from this log")  # fmt: skip
            print("note: re-execution needs a bridge's log (no RDV_BRIDGE_TICK records here): only the summary was written",
                  file=report)  # fmt: skip
            return EXIT_OK
        from rdv_mav.replay.reexec import replay_bridge_log

        kwargs = {"out": Path(args.out) if args.out else None, "check": args.check}
        params = inspect.signature(replay_bridge_log).parameters
        if args.run_config:
            if "config" not in params:
                return _err("--run-config is not supported by this build's re-execution")
            kwargs["config"] = Path(args.run_config)
        if json_to_stdout and "stream" in params:
            kwargs["stream"] = sys.stderr
        prog.phase("re-executing the bridge from its log" + (" and comparing its setpoints" if args.check else ""))
        prog.restart()
        rc = replay_bridge_log(path, **kwargs)
        prog.phase(f"re-executed in {prog.elapsed():.1f} s")
        return rc
    if target is not None:
        print(f"playing {path} to {target[0]}:{target[1]} (speed {1.0 if args.speed is None else args.speed:g}) ...", file=report)
        try:
            rep = play(path, target, speed=1.0 if args.speed is None else args.speed, select=select, max_gap_s=args.max_gap,
                       progress=not args.quiet, log_span_s=d["duration_s"])  # fmt: skip
        except PlayError as e:
            return _err(str(e))
        print(rep.format(), file=report)
        return EXIT_INTERRUPTED if rep.interrupted else EXIT_OK
    return EXIT_OK
