"""``rdv-mav swarm``: the paper's scenario end to end over MAVLink."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rdv_mav.cli_args import add_scenario_args


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "swarm",
        help="run the SITL and one bridge process per vehicle, end to end over MAVLink",
        description="Start the bundled SITL and one rdv-mav bridge process per vehicle, wait for the run to end, stop "
        "everything, and write one folder: every process's log and summary, a summary.json scored on the SITL's "
        "ground truth (same fields as rdv-mav simulate) and figure.png.",
    )
    add_scenario_args(p, duration_help="simulated seconds after the release (default: simulation.duration_s)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep", help="default: lockstep")
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/<scenario>-swarm)")
    p.add_argument("--kill-bridge", action="append", default=[], metavar="I@T[:R]",
                   help="fault injection (repeatable): SIGKILL bridge I when the SITL's clock reaches T s and start it "
                   "again R wall seconds later (default 2; 'never' for no restart); the restart logs to bridgeI-restartK/")  # fmt: skip
    return p


def run(args: argparse.Namespace) -> int:
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.config import ConfigError, load_scenario
    from rdv_mav.swarm.launcher import run_swarm, score
    from sim.config import parse_sitl

    try:
        sc = load_scenario(args.config, args.set)
        parse_sitl(sc)
        parse_bridge(sc)
    except ConfigError as e:
        print(f"rdv-mav swarm: {e}", file=sys.stderr)
        return 2
    from rdv_mav.swarm.launcher import BridgeKill

    try:
        kills = [BridgeKill.parse(k, sc.n) for k in args.kill_bridge]
    except ValueError as e:
        print(f"rdv-mav swarm: {e}", file=sys.stderr)
        return 2
    duration = args.duration if args.duration is not None else sc.simulation.duration_s
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-swarm"
    launch = run_swarm(sc, args.config, clock=args.clock, duration_s=duration, seed=args.seed,
                       no_disturbances=args.no_disturbances, sets=args.set, out=out, kills=kills,
                       log=lambda m: print(m, file=sys.stderr, flush=True))  # fmt: skip
    s = score(sc, out, launch)
    print(f"wrote {out}/summary.json" + (", figure.png" if s.get("figure") else "") + f" (logs: {out}/*.log)")
    if launch["stopped_by"]:
        print(f"rdv-mav swarm: stopped early: {launch['stopped_by']}", file=sys.stderr)
        return 130 if launch["stopped_by"].startswith("signal") else 1
    if "max_pairwise_distance_m" not in s:
        print("rdv-mav swarm: no ground truth recorded (did the vehicles get released? see sitl.log)", file=sys.stderr)
        return 1
    ttr = s.get("time_to_rendezvous_s")
    print(f"t = {s['t_final_s']:.1f} s: max pairwise distance {s['max_pairwise_distance_m']:.3g} m, max pairwise speed "
          f"{s['max_pairwise_speed_mps']:.3g} m/s, group speed {s['group_speed_mps']:.3f} m/s, time to rendezvous "
          f"(< {s['rendezvous_tolerance_m']:g} m) " + (f"{ttr:.2f} s" if ttr is not None else "not reached")
          + (f"; {s['realtime_factor']:.1f}x real time" if s.get("realtime_factor") else ""))  # fmt: skip
    return 0
