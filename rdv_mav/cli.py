"""``rdv-mav``: command-line entry point.

Exit codes: 0 success; 2 bad command line or config (one line on stderr naming the key and the
fix); 3 the run produced a NaN/inf (the summary says when); 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rdv_mav import __version__
from rdv_mav.cli_args import add_scenario_args

EXIT_OK, EXIT_CONFIG, EXIT_NAN, EXIT_INTERRUPTED = 0, 2, 3, 130

# Subcommands living in their own packages: each module has add_parser(sub) and run(args) -> int.
SUBCOMMANDS = {
    "sitl": "sim.cli",
    "bridge": "rdv_mav.bridge.cli",
    "swarm": "rdv_mav.swarm.cli",
    "link": "rdv_mav.link.cli",
    "replay": "rdv_mav.replay.cli",
    "plot": "rdv_mav.plotting.cli",
    "montecarlo": "rdv_mav.montecarlo.cli",
    "keygen": "rdv_mav.bridge.keygen_cli",
    "land": "rdv_mav.bridge.land",
    "soak": "rdv_mav.soak.cli",
}
# rdv-mav bench --suite NAME: (module, function(json_path=, quick=) -> exit code)
BENCH_SUITES = {
    "core": ("rdv_mav.bench.core", "run_core_suite"),
    "sitl": ("rdv_mav.bench.sitl", "run_sitl_suite"),
    "swarm": ("rdv_mav.bench.swarm", "run_swarm_suite"),
    "lockstep": ("rdv_mav.bench.lockstep", "run_lockstep_suite"),
    "loaded": ("rdv_mav.bench.loaded", "run_loaded_suite"),
    "link": ("rdv_mav.link.bench", "run_link_bench"),
    "scale": ("rdv_mav.bench.scale", "run_scale_bench"),
    "timing": ("rdv_mav.bench.timing", "run_timing_suite"),
    "flood": ("rdv_mav.bench.flood", "run_flood_suite"),
    "sensing": ("rdv_mav.bench.sensing", "run_sensing_suite"),
}


class SimProgress:
    """The simulators' ``progress(t_s, t_end_s, spread_m)`` callback as :class:`rdv_mav.progress.Progress` lines."""

    def __init__(self, prog) -> None:
        self.prog = prog

    def __call__(self, t: float, t_end: float, spread: float) -> None:
        wall = self.prog.elapsed()
        speed = t / wall if wall > 0 else 0.0
        self.prog.update(f"t = {t:7.1f} / {t_end:.1f} s   spread {spread:9.3f} m   {speed:5.1f}x real time   "
                         f"ETA {self.prog.eta(t / t_end if t_end > 0 else 1.0)}")  # fmt: skip


def check_run_size(sc, duration_s: float, engine: str) -> None:
    """Refuse (ConfigError) a run whose recorded trajectory would not fit in half this machine's
    memory, before anything is allocated: 17 float64 per vehicle and sample (x, v, ω, q, u, τ) in
    the batched engine, about 5 times that as Python objects in the per-vehicle one."""
    import os

    from rdv_mav.config import ConfigError

    samples = duration_s * sc.simulation.trajectory_rate_hz + 2
    need = samples * sc.n * 17 * 8 * (1 if engine == "batched" else 5)
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return
    if need > have / 2:
        raise ConfigError(
            f"{sc.source}: {duration_s:g} s x {sc.simulation.trajectory_rate_hz:g} Hz x {sc.n} vehicles: the recorded "
            f"trajectory would take about {need / 2**30:.3g} GB, more than half this machine's memory "
            f"({have / 2**30:.3g} GB); shorten --duration or lower simulation.trajectory_rate_hz"
        )


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rdv-mav",
        description="Distributed rendezvous control for thrust-propelled vehicles (Roza, Maggiore, Scardovi) "
        "over MAVLink: in-process simulation, the bundled SITL, benchmarks.",
    )
    ap.add_argument("--version", action="version", version=f"rdv-mav {__version__}")
    ap.add_argument("--log-level", choices=["debug", "info", "warning", "error"], default=None,
                    help="what the daemons and commands log on stderr (default: info, or $RDV_MAV_LOG_LEVEL; "
                         "a swarm's SITL and bridges inherit it)")  # fmt: skip
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "simulate",
        help="run a scenario in the in-process simulator (no sockets)",
        description="Run a scenario with the controller in the loop and write summary.json, "
        "trajectory.npz, scenario.json and figure.png into --out.",
    )
    add_scenario_args(p)
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/<scenario>-simulate)")
    p.add_argument("--force", action="store_true", help="write into --out even if it holds another run's files")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--engine", choices=["per-vehicle", "batched"], default="per-vehicle",
                   help="per-vehicle: the reference controller and integrator, the faster one below ~20 vehicles "
                   "(default); batched: numpy over all vehicles at once, for large swarms (docs/batched.md)")  # fmt: skip

    for module in SUBCOMMANDS.values():
        importlib.import_module(module).add_parser(sub)

    b = sub.add_parser(
        "bench",
        help="benchmarks (controller step time, simulator speed)",
        description="Measure controller step time and simulator speed, each beside a baseline in the same run.",
    )
    b.add_argument("--suite", default="core", choices=list(BENCH_SUITES), help="benchmark suite (default: core)")
    b.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    b.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run, not for reporting)")
    b.add_argument("--full", action="store_true", help="--suite swarm: the full-length runs (300 s paper swarm)")
    return ap


def _cmd_simulate(args: argparse.Namespace) -> int:
    from rdv_mav.config import ConfigError
    from rdv_mav.config.outdir import OutDirError, check_out_dir, default_out_dir
    from rdv_mav.control.errors import ClassConditionError
    from rdv_mav.progress import Progress
    from rdv_mav.scenarios.load import load_scenario
    from rdv_mav.simulation import FixedStepSimulator
    from rdv_mav.simulation.output import write_run

    if args.engine == "batched":
        from rdv_mav.batched import BatchedSimulator as Simulator
    else:
        Simulator = FixedStepSimulator

    from rdv_mav.config.scenario import MAX_DURATION_S

    if args.duration is not None and not 0 < args.duration <= MAX_DURATION_S:
        print(f"rdv-mav simulate: --duration {args.duration}: must be > 0 and <= {MAX_DURATION_S:g} s (one simulated day; "
              "split a longer study into runs)", file=sys.stderr)  # fmt: skip
        return EXIT_CONFIG
    if args.seed is not None and args.seed < 0:
        print(f"rdv-mav simulate: --seed {args.seed}: must be >= 0", file=sys.stderr)
        return EXIT_CONFIG
    try:
        sc = load_scenario(args.config, args.set, mavlink=False)
        duration = sc.simulation.duration_s if args.duration is None else args.duration
        check_run_size(sc, duration, args.engine)
        if args.engine == "batched":  # the batched engine has no drag term (D76): refuse rather than predict wrong
            from rdv_mav.simulation.fixed_step import vehicle_drag

            if vehicle_drag(sc) is not None:
                raise ConfigError(f"{sc.source}: sitl.thrust.drag_N_per_mps: the batched engine models no drag; "
                                  "use --engine per-vehicle")  # fmt: skip
        out = check_out_dir(args.out if args.out else default_out_dir(sc.name, "simulate"), "simulate", force=args.force)
        sim = Simulator(sc, seed=args.seed, disturbances=False if args.no_disturbances else None)
    except (ConfigError, ClassConditionError, OutDirError) as e:
        print(f"rdv-mav simulate: {e}", file=sys.stderr)
        return EXIT_CONFIG
    prog = Progress("simulate", enabled=not args.quiet)
    prog.phase(f"{sc.n} vehicles, {duration:g} s simulated at {sc.controller.control_rate_hz:g} Hz ({args.engine} engine)")
    try:
        res = sim.run(args.duration, progress=SimProgress(prog))  # quiet: only an ETA over an hour is said
    except KeyboardInterrupt:
        prog.close()
        print("rdv-mav simulate: interrupted, nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    prog.phase(f"simulated in {prog.elapsed():.1f} s; writing {out}/")
    from rdv_mav.plotting import draw_run_figures

    summary = write_run(out, res, sc, {"overrides": args.set}, figures=draw_run_figures)
    s = summary
    ttr = s.get("time_to_rendezvous_s")
    print(f"wrote {out}/summary.json, trajectory.npz, scenario.json" + (", figure.png" if s.get("figure") else ""))
    if s.get("figure_error"):
        print(f"note: {s['figure_error']}", file=sys.stderr)
    if s["nan_detected"]:
        print(f"NaN/inf detected at t = {s['nan_time_s']:.3f} s; run stopped there", file=sys.stderr)
        return EXIT_NAN
    print(
        f"t = {s['t_final_s']:.1f} s: max pairwise distance {s['max_pairwise_distance_m']:.3g} m, "
        f"max pairwise speed {s['max_pairwise_speed_mps']:.3g} m/s, group speed {s['group_speed_mps']:.3f} m/s, "
        f"time to rendezvous (< {s['rendezvous_tolerance_m']:g} m) "
        + (f"{ttr:.2f} s" if ttr is not None else "not reached")
        + f"; {s['realtime_factor']:.1f}x real time"
    )
    return EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    module, func = BENCH_SUITES[args.suite]
    if args.full and args.suite != "swarm":
        print("rdv-mav bench: --full applies to --suite swarm only", file=sys.stderr)
        return EXIT_CONFIG
    extra = {"full": True} if args.full else {}
    return getattr(importlib.import_module(module), func)(json_path=args.json, quick=args.quick, **extra)


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.log_level:
        import os

        from rdv_mav import logs

        os.environ[logs.ENV] = args.log_level  # the child processes of a swarm inherit it
        logs.setup(args.log_level)
    if args.command is None:
        ap.print_help()
        return EXIT_CONFIG
    if args.command == "simulate":
        return _cmd_simulate(args)
    if args.command == "bench":
        return _cmd_bench(args)
    if args.command in SUBCOMMANDS:
        return importlib.import_module(SUBCOMMANDS[args.command]).run(args)
    ap.error(f"unknown command {args.command}")
    return EXIT_CONFIG
