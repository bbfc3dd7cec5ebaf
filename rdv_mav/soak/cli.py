"""``rdv-mav soak``: missions back to back in realtime with random faults, every invariant checked
after each (docs/soak.md)."""

from __future__ import annotations

import argparse
import sys

from rdv_mav.cli_args import add_scenario_args


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "soak",
        help="fly missions back to back in realtime with random faults and check the invariants after each",
        description="Fly the scenario's mission again and again in realtime (rdv-mav swarm's launcher), each with its "
        "own seed and a random [[faults]] schedule (0-3 faults), alternating the autopilot personality, and check "
        "after each: separation among vehicles under control, the fence, every vehicle landed and disarmed, every "
        "bridge tlog re-executing bit-exactly, no traceback, clean exits, RSS and descriptors flat. Writes "
        "OUT/soak_report.md and .json after every mission; exit 0 only if every invariant held.",
    )
    add_scenario_args(p, run=False)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--hours", type=float, metavar="H", help="how long to keep starting missions (default 1)")
    g.add_argument("--minutes", type=float, metavar="M", help="the same in minutes (e.g. 4 for a short soak)")
    p.add_argument("--missions", type=int, metavar="N", help="stop after N missions even if time is left")
    p.add_argument("--seed", type=int, default=1, metavar="S", help="the soak's seed: missions use S*100003 + k (default 1)")
    p.add_argument("--autopilot", choices=["px4", "ardupilot", "both"], default="both",
                   help="the SITL personality; both: in turn, px4 first (default)")  # fmt: skip
    p.add_argument("--kinds", metavar="K,K", help="fault kinds to draw from (default: bridge_kill, bridge_pause, "
                   "link_partition; also gps_off, stream_off, motor_off)")  # fmt: skip
    p.add_argument("--no-faults", action="store_true", help="fly the missions without faults (a baseline)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/<scenario>-soak)")
    p.add_argument("--force", action="store_true", help="write into --out even if it holds another run's files")
    p.add_argument("--rejudge", metavar="DIR", help="check the missions of an earlier soak folder again with today's "
                   "invariants (exits and resources are kept from its report) and rewrite its report; flies nothing")  # fmt: skip
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.config import ConfigError
    from rdv_mav.config.outdir import OutDirError, check_out_dir, default_out_dir
    from rdv_mav.scenarios.load import load_scenario
    from rdv_mav.soak.runner import SoakPlan, run_soak
    from rdv_mav.soak.schedule import DEFAULT_KINDS, KIND_DRAWS

    if args.rejudge:
        from rdv_mav.soak.runner import rejudge

        try:
            rep = rejudge(Path(args.rejudge), log=lambda m: print(m, file=sys.stderr, flush=True))
        except (OSError, ValueError, KeyError) as e:
            print(f"rdv-mav soak: --rejudge {args.rejudge}: not a soak folder with a readable soak_report.json ({e})",
                  file=sys.stderr)  # fmt: skip
            return 2
        print(f"[soak] re-judged {rep['missions']} missions, {rep['missions_clean']} clean; violations: "
              f"{rep['violations'] or 'none'}", file=sys.stderr)  # fmt: skip
        return 0 if rep["missions"] and rep["missions_clean"] == rep["missions"] else 1
    kinds = tuple(k.strip() for k in args.kinds.split(",")) if args.kinds else DEFAULT_KINDS
    bad = [k for k in kinds if k not in KIND_DRAWS]
    hours = args.hours if args.hours is not None else (args.minutes / 60.0 if args.minutes is not None else 1.0)
    if bad or not kinds:
        print(f"rdv-mav soak: --kinds {args.kinds}: unknown {bad}; choose from {', '.join(KIND_DRAWS)}", file=sys.stderr)
        return 2
    if not 0 < hours <= 168 or (args.missions is not None and args.missions < 1):
        print("rdv-mav soak: --hours/--minutes must be > 0 (at most a week) and --missions >= 1", file=sys.stderr)
        return 2
    try:
        sc = load_scenario(args.config, args.set)
        if not parse_bridge(sc).phases.enabled:
            raise ConfigError(f"{sc.source}: the soak flies missions from the ground: set [bridge.phases] enabled = true "
                              "(e.g. configs/small_quad_mission.toml)")  # fmt: skip
        out = check_out_dir(args.out if args.out else default_out_dir(sc.name, "soak"), "soak", force=args.force)
    except (ConfigError, OutDirError) as e:
        print(f"rdv-mav soak: {e}", file=sys.stderr)
        return 2
    aps = ("px4", "ardupilot") if args.autopilot == "both" else (args.autopilot,)
    plan = SoakPlan(args.config, Path(out), hours * 3600.0, args.seed, aps, kinds, faults=not args.no_faults,
                    sets=tuple(args.set), max_missions=args.missions)  # fmt: skip
    print(f"[soak] {sc.name}: missions for {hours * 60:.0f} min in realtime, seed {args.seed}, autopilots {', '.join(aps)}, "
          f"faults {'off' if args.no_faults else ', '.join(kinds)}; report in {out}/soak_report.md", file=sys.stderr)  # fmt: skip
    try:
        report = run_soak(plan, log=lambda m: print(m, file=sys.stderr, flush=True))
    except ConfigError as e:
        print(f"rdv-mav soak: {e}", file=sys.stderr)
        return 2
    print(f"[soak] {report['missions']} missions, {report['missions_clean']} clean; violations: "
          f"{report['violations'] or 'none'} ({out}/soak_report.md)", file=sys.stderr)  # fmt: skip
    return 0 if report["missions"] and report["missions_clean"] == report["missions"] else 1
