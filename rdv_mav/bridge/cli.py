"""``rdv-mav bridge CONFIG --vehicle I``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from rdv_mav.cli_args import add_scenario_args


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "bridge",
        help="run the companion-computer daemon of one vehicle",
        description="Fly vehicle I of a scenario with the rendezvous controller: autopilot link (PX4/ArduPilot/"
        "the bundled SITL) and neighbour link over MAVLink UDP. Stops sending on SIGINT/SIGTERM so the "
        "autopilot's failsafe takes over. Writes bridge.tlog and summary.json into --out (docs/bridge.md).",
    )
    add_scenario_args(p, run=False)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--vehicle", type=int, metavar="I", help="1-based index into the config's vehicles")
    which.add_argument("--vehicles", metavar="I,J,...",
                       help="lockstep only: host the bridges of these vehicles in this one process, each its own "
                       "MAVLink endpoint, state, tlog and log (OUT/bridgeI/, OUT/bridgeI.log; rdv-mav swarm "
                       "--host-bridges starts these)")  # fmt: skip
    p.add_argument("--vehicle-set", action="append", default=[], metavar="I:KEY=VALUE",
                   help="with --vehicles: an override for vehicle I's bridge only (repeatable)")
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime",
                   help="lockstep: answer the SITL's tick markers (default: realtime, fixed-rate wall-clock loop)")  # fmt: skip
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/<scenario>-bridge<I>)")
    p.add_argument("--force", action="store_true", help="write into --out even if it holds another command's files")
    return p


def run(args: argparse.Namespace) -> int:
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.bridge.daemon import Bridge
    from rdv_mav.config import ConfigError
    from rdv_mav.config.outdir import check_out_dir, default_out_dir
    from rdv_mav.control.errors import ClassConditionError
    from rdv_mav.mavlink.signing import KeyFileError
    from rdv_mav.scenarios.load import load_scenario

    if args.vehicles is not None:
        return _run_hosted(args)
    try:
        sc = load_scenario(args.config, args.set)
        cfg = parse_bridge(sc)
        if not 1 <= args.vehicle <= sc.n:
            print(f"rdv-mav bridge: --vehicle {args.vehicle}: the scenario has vehicles 1..{sc.n}", file=sys.stderr)
            return 2
        if args.clock == "lockstep" and cfg.autopilot_url:
            from rdv_mav.bridge.link.url import lockstep_problem

            if why := lockstep_problem(cfg.autopilot_url[args.vehicle - 1]):
                print(f"rdv-mav bridge: bridge.autopilot_url = {why}", file=sys.stderr)
                return 2
        out = check_out_dir(args.out or default_out_dir(sc.name, f"bridge{args.vehicle}"), "bridge", force=args.force)
        b = Bridge(sc, cfg, args.vehicle - 1, clock=args.clock, out_dir=out)
    except (ConfigError, ClassConditionError, ValueError, KeyFileError) as e:  # OutDirError is a ValueError  # ValueError: a peer host that does not resolve
        print(f"rdv-mav bridge: {e}", file=sys.stderr)
        return 2
    try:
        prof = os.environ.get("RDV_MAV_PROFILE_BRIDGE")  # developer aid: cProfile one bridge of a swarm
        if prof and str(args.vehicle) == prof.split(":")[0]:
            import cProfile

            cProfile.runctx("b.run()", globals(), {"b": b}, prof.split(":", 1)[1])
        else:
            b.run()
    except OSError as e:
        print(f"rdv-mav bridge: vehicle {args.vehicle}: {e}{_port_hint(e, cfg, args.vehicle - 1)}", file=sys.stderr)
        return 2
    return 0


def _run_hosted(args: argparse.Namespace) -> int:
    """``--vehicles``: several lockstep bridges in this process (rdv_mav/bridge/host.py)."""
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.bridge.daemon import Bridge
    from rdv_mav.bridge.host import member_logger, parse_vehicles, run_hosted
    from rdv_mav.config import ConfigError
    from rdv_mav.config.outdir import check_out_dir
    from rdv_mav.control.errors import ClassConditionError
    from rdv_mav.mavlink.signing import KeyFileError
    from rdv_mav.scenarios.load import load_scenario

    if args.clock != "lockstep" or not args.out:
        print("rdv-mav bridge: --vehicles needs --clock lockstep and --out DIR (each bridge writes DIR/bridgeI/ and "
              "DIR/bridgeI.log); run a realtime bridge as its own process with --vehicle I", file=sys.stderr)  # fmt: skip
        return 2
    bridges = []
    try:
        sc = load_scenario(args.config, args.set)
        vids = parse_vehicles(args.vehicles, sc.n)
        own: dict[int, list[str]] = {}
        for it in args.vehicle_set:
            head, sep, rest = it.partition(":")
            if not sep or not head.isdigit() or int(head) not in vids or "=" not in rest:
                raise ValueError(f"--vehicle-set {it!r}: expected I:KEY=VALUE with I one of --vehicles {args.vehicles}")
            own.setdefault(int(head), []).append(rest)
        for vid in vids:
            vsc = load_scenario(args.config, [*args.set, *own.get(vid, [])]) if vid in own else sc
            cfg = parse_bridge(vsc)
            if cfg.autopilot_url:
                raise ValueError("--vehicles: bridge.autopilot_url is set; host only bridges on the default UDP "
                                 "link (run the others with --vehicle I)")  # fmt: skip
            out = check_out_dir(Path(args.out) / f"bridge{vid}", "bridge", force=args.force)
            out.mkdir(parents=True, exist_ok=True)
            bridges.append(Bridge(vsc, cfg, vid - 1, clock="lockstep", out_dir=out,
                                  logger=member_logger(vid, Path(args.out) / f"bridge{vid}.log")))  # fmt: skip
    except (ConfigError, ClassConditionError, ValueError, KeyFileError) as e:
        print(f"rdv-mav bridge: {e}", file=sys.stderr)
        return 2
    try:
        prof = os.environ.get("RDV_MAV_PROFILE_BRIDGE")  # developer aid: cProfile a host ("host:FILE")
        if prof and prof.startswith("host:"):
            import cProfile

            cProfile.runctx("run_hosted(bridges)", globals(), {"run_hosted": run_hosted, "bridges": bridges},
                            prof.split(":", 1)[1])  # fmt: skip
        else:
            run_hosted(bridges)
    except OSError as e:
        print(f"rdv-mav bridge: vehicles {args.vehicles}: {e}{_port_hint(e, bridges[0].cfg, bridges[0].i)}", file=sys.stderr)
        return 2
    return 0


def _port_hint(e: OSError, cfg: Any, i: int) -> str:
    """Which setting names the port an OSError is about (``address in use``): the autopilot link's
    (``bridge.autopilot_port_base + i``), the neighbour link's (``bridge.neighbour_port_base + i``) or a
    camera pipeline's (``bridge.sensing_port_base + i``);
    nothing for an error that is not about a port (a key folder, a disk)."""
    import errno

    if e.errno not in (errno.EADDRINUSE, errno.EADDRNOTAVAIL, errno.EACCES):
        return ""
    text = str(e)
    ports = [("bridge.neighbour_port_base", cfg.neighbour_port_base + i), ("bridge.autopilot_port_base", cfg.autopilot_port_base + i)]
    if cfg.sensing_port_base:
        ports.append(("bridge.sensing_port_base", cfg.sensing_port_base + i))
    for key, port in ports:
        if f":{port}:" in text:
            return f" (is another process using port {port}? see {key})"
    return (" (is another bridge using the port? see bridge.autopilot_port_base, bridge.neighbour_port_base"
            + (" and bridge.sensing_port_base)" if cfg.sensing_port_base else ")"))
