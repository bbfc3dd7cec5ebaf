"""``rdv-mav sitl``: command-line front end of the bundled SITL."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from rdv_mav.cli_args import add_scenario_args

EXIT_OK, EXIT_CONFIG, EXIT_NOT_RELEASED = 0, 2, 4


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "sitl",
        help="run the bundled multi-quadrotor SITL (speaks MAVLink like PX4)",
        description="Simulate every vehicle of a scenario as a PX4-like MAVLink vehicle on UDP (instance i binds "
        "14580+i, sends to 14540+i and to 14550 by default; see docs/sitl.md). Vehicles stay frozen at the "
        "scenario's initial state until armed and in OFFBOARD. Writes ground_truth.csv and summary.json into --out.",
    )
    add_scenario_args(p, duration_help="stop S simulated seconds after release (default: run until Ctrl-C)")
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime", help="default: realtime")
    p.add_argument("--speed", type=float, metavar="F", help="realtime speed-up (default: sitl.speed, 1.0)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/<scenario>-sitl)")
    p.add_argument("--force", action="store_true", help="write into --out even if it holds another command's files")
    return p


def run(args: argparse.Namespace) -> int:
    from rdv_mav.config import ConfigError
    from rdv_mav.config.outdir import check_out_dir, default_out_dir
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl
    from sim.server import Sitl
    from sim.transport import TransportError

    for flag, val in (("--speed", args.speed), ("--duration", args.duration)):
        if val is not None and not val > 0:
            print(f"rdv-mav sitl: {flag} {val}: must be > 0", file=sys.stderr)
            return EXIT_CONFIG
    try:
        sc = load_scenario(args.config, args.set)
        cfg = parse_sitl(sc)
        out = check_out_dir(args.out or default_out_dir(sc.name, "sitl"), "sitl", force=args.force)
    except (ConfigError, ValueError) as e:  # OutDirError is a ValueError
        print(f"rdv-mav sitl: {e}", file=sys.stderr)
        return EXIT_CONFIG
    sitl = Sitl(
        sc, cfg, clock=args.clock, speed=args.speed, seed=args.seed, duration_s=args.duration, out_dir=out,
        disturbances=False if args.no_disturbances else None,
    )  # fmt: skip
    try:
        prof = os.environ.get("RDV_MAV_PROFILE_SITL")  # developer aid: cProfile the SITL of a swarm
        if prof:
            import cProfile

            box: dict[str, dict[str, Any]] = {}
            cProfile.runctx("box['s'] = sitl.run()", globals(), {"sitl": sitl, "box": box}, prof)
            summary = box["s"]
        else:
            summary = sitl.run()
    except TransportError as e:
        print(f"rdv-mav sitl: {e}", file=sys.stderr)
        return EXIT_CONFIG
    print(f"[sitl] {summary['exit_reason']}; wrote {out}/summary.json and ground_truth.csv", file=sys.stderr)
    if summary["release_time_s"] is None and summary["exit_reason"].startswith("no release"):
        return EXIT_NOT_RELEASED
    return EXIT_OK
