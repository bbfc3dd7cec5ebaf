"""``rdv-mav swarm``: the paper's scenario end to end over MAVLink."""

from __future__ import annotations

import argparse
import sys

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
    p.add_argument("--force", action="store_true", help="write into --out even if it holds another run's files")
    p.add_argument("--quiet", action="store_true", help="no progress lines (events such as a killed child are still reported)")
    p.add_argument("--no-plots", action="store_true", help="skip figure.png and figure_centroid.png (as rdv-mav montecarlo)")
    p.add_argument("--kill-bridge", action="append", default=[], metavar="I@T[:R]",
                   help="fault injection (repeatable): SIGKILL bridge I when the SITL's clock reaches T s and start it "
                   "again R wall seconds later (default 2; 'never' for no restart); the restart logs to bridgeI-restartK/")  # fmt: skip
    p.add_argument("--bridge-set", action="append", default=[], metavar="I:KEY=VALUE",
                   help="an override for bridge I only (repeatable), e.g. --bridge-set '3:bridge.signing_key_dir=\"other\"'")  # fmt: skip
    p.add_argument("--host-bridges", nargs="?", type=int, const=0, default=None, metavar="K",
                   help="lockstep: run the bridges in K processes (default: one per core), "
                   "each bridge still its own MAVLink endpoint with its own sockets, state, tlog and log; fewer "
                   "process wake-ups per tick, the same bytes")  # fmt: skip
    return p


def host_processes(k: int | None, n: int, clock: str, kills: list) -> int | None:
    """``--host-bridges [K]`` checked: None (one process per bridge) or the number of host processes."""
    if k is None:
        return None
    if clock != "lockstep":
        raise ValueError("--host-bridges needs --clock lockstep (a realtime bridge keeps its own process and timer)")
    if kills:
        raise ValueError("--host-bridges with --kill-bridge or a process fault ([[faults]] bridge_kill, bridge_pause, "
                         "clock_step): a killed or paused host would take its other bridges with it; drop one of the two")  # fmt: skip
    if k < 0:
        raise ValueError(f"--host-bridges {k}: must be >= 1 (or given without a number: one per core)")
    if k == 0:
        import os

        k = os.cpu_count() or 1  # the SITL waits while the bridges compute (lockstep is a chain): every core for them
    return min(k, n)


def _bridge_sets(items: list[str], n: int) -> dict[int, list[str]]:
    out: dict[int, list[str]] = {}
    for it in items:
        head, sep, rest = it.partition(":")
        if not sep or not head.isdigit() or not 1 <= int(head) <= n or "=" not in rest:
            raise ValueError(f"--bridge-set {it!r}: expected I:KEY=VALUE with I in 1..{n}")
        out.setdefault(int(head) - 1, []).append(rest)
    return out


def run(args: argparse.Namespace) -> int:
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.config import ConfigError
    from rdv_mav.config.outdir import OutDirError, check_out_dir, default_out_dir
    from rdv_mav.progress import Progress
    from rdv_mav.scenarios.load import load_scenario
    from rdv_mav.swarm.launcher import run_swarm, score
    from sim.config import parse_sitl

    try:
        sc = load_scenario(args.config, args.set)  # mavlink=True: at most 255 vehicles
        parse_sitl(sc)
        parse_bridge(sc)
        out = check_out_dir(args.out if args.out else default_out_dir(sc.name, "swarm"), "swarm", force=args.force)
    except (ConfigError, OutDirError) as e:
        print(f"rdv-mav swarm: {e}", file=sys.stderr)
        return 2
    from rdv_mav.swarm.launcher import BridgeKill

    try:
        kills = [BridgeKill.parse(k, sc.n) for k in args.kill_bridge]
        from rdv_mav.swarm.faults import check

        check(parse_sitl(sc).fault_entries, args.clock)
        bridge_sets = _bridge_sets(args.bridge_set, sc.n)
        from rdv_mav.config.faults import PROCESS_KINDS

        process_faults = [f for f in parse_sitl(sc).fault_entries if f.kind in PROCESS_KINDS]
        hosts = host_processes(args.host_bridges, sc.n, args.clock, [*kills, *process_faults])
        for extra in bridge_sets.values():  # each bridge's own config must load too, before anything starts
            parse_bridge(load_scenario(args.config, [*args.set, *extra]))
    except (ValueError, ConfigError) as e:
        print(f"rdv-mav swarm: {e}", file=sys.stderr)
        return 2
    from rdv_mav.config.scenario import MAX_DURATION_S

    if args.duration is not None and not 0 < args.duration <= MAX_DURATION_S:
        print(f"rdv-mav swarm: --duration {args.duration}: must be > 0 and <= {MAX_DURATION_S:g} s (one simulated day; "
              "split a longer study into runs)", file=sys.stderr)  # fmt: skip
        return 2
    duration = args.duration if args.duration is not None else sc.simulation.duration_s
    sitl_cfg = parse_sitl(sc)
    launch = run_swarm(sc, args.config, clock=args.clock, duration_s=duration, seed=args.seed,
                       no_disturbances=args.no_disturbances, sets=args.set, out=out, kills=kills,
                       log=lambda m: print(m, file=sys.stderr, flush=True),
                       progress=Progress("swarm", enabled=not args.quiet), bridge_sets=bridge_sets,
                       faults=sitl_cfg.fault_entries, release_s=sitl_cfg.lockstep_release_s,
                       host_bridges=hosts)  # fmt: skip
    if args.no_plots:
        s = score(sc, out, launch)
    else:
        from rdv_mav.plotting import draw_run_figures

        s = score(sc, out, launch, figures=draw_run_figures)
    print(f"wrote {out}/summary.json" + (", figure.png" if s.get("figure") else "") + f" (logs: {out}/*.log)")
    if s.get("partial"):
        what = [f"{n}: no summary ({launch['ended'].get(n, 'did not run')})" for n in s["missing_summaries"]]
        what += [f"{n}: partial summary" for n in s["partial_summaries"]]
        print("rdv-mav swarm: summary.json is marked partial: " + "; ".join(what), file=sys.stderr)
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
          + (f"; {s['realtime_factor']:.1f}x real time" if s.get("realtime_factor") else "") + _degraded(s))  # fmt: skip
    return 0


def _degraded(s: dict) -> str:
    """The last line's note when the realtime SITL fell behind the wall clock (summary: timing_degraded)."""
    if not s.get("timing_degraded"):
        return ""
    p = s.get("realtime_pacing") or {}
    out = "; TIMING DEGRADED:"
    if p.get("seconds_below_threshold"):
        out += (f" the SITL fell behind the wall clock for {p.get('seconds_below_threshold', 0):g} s "
                f"(realtime factor min {p.get('min', 0):.2f}, p5 {p.get('p5', 0):.2f})")
    behind = s.get("bridges_autopilot_clock_behind_s") or {}
    if behind:
        out += f" autopilot clock up to {max(v or 0.0 for v in behind.values()):.2f} s behind the bridges'"
    return out
