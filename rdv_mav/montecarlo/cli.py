"""``rdv-mav montecarlo``: K seeded trials of a scenario, resumable, locally or on a Dask cluster."""

from __future__ import annotations

import argparse
import signal
import sys

EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "montecarlo",
        help="K seeded trials of a scenario (random graphs, initial conditions, disturbances); resumable",
        description="Run trials 0..K-1 of a Monte Carlo study (docs/montecarlo.md): each trial's seed is derived from "
        "the base seed and its index, so results do not depend on workers or chunking. Writes results.jsonl and "
        "results.csv as trials finish (rerun the same command to resume after an interruption), then summary.json, "
        "convergence.png, time_to_rendezvous.png, worst_attitudes.png and one config per non-converged trial in "
        "nonconverged/.",
    )
    p.add_argument("config", help="study file (TOML with a [montecarlo] table), e.g. configs/montecarlo_paper.toml")
    p.add_argument("--trials", type=int, required=True, metavar="K", help="number of trials (0..K-1)")
    p.add_argument("--workers", type=int, metavar="W", help="local worker processes (default: the machine's cores)")
    p.add_argument("--dask", metavar="ADDRESS", help="run on an existing dask.distributed cluster, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--out", metavar="DIR", help="results folder (default: runs/<study>-montecarlo); rerunning into "
                   "the same folder resumes the study")
    p.add_argument("--force", action="store_true", help="use --out even if it holds another command's run files")
    p.add_argument("--engine", choices=["batched", "per-vehicle"], help="default: montecarlo.engine (batched)")
    p.add_argument("--chunk-size", type=int, metavar="N", help="trials per task (default: montecarlo.chunk_size)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds per trial (default: montecarlo.duration_s)")
    p.add_argument("--base-seed", type=int, metavar="N", help="default: montecarlo.base_seed")
    p.add_argument("--no-disturbances", action="store_true", help="turn the disturbance model off")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a value of the scenario (e.g. --set initial_conditions.upside_down_fraction=0.5) or of the "
        "study (--set montecarlo.min_hold_s=20), TOML syntax (repeatable)",
    )
    return p


def _fail(msg: str) -> int:
    print(f"rdv-mav montecarlo: {msg}", file=sys.stderr)
    return EXIT_CONFIG


def _sigterm(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from rdv_mav.config import ConfigError
    from rdv_mav.config.outdir import OutDirError, check_out_dir, default_out_dir, write_json_atomic
    from rdv_mav.montecarlo.engines import EngineUnavailable, get_engine
    from rdv_mav.montecarlo.results import StoreMismatch
    from rdv_mav.montecarlo.runner import ClusterUnavailable, default_workers, run_study, write_regressions
    from rdv_mav.montecarlo.study import load_study

    if args.trials < 1:
        return _fail(f"--trials {args.trials}: must be >= 1")
    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers {args.workers}: must be >= 1")
    if args.chunk_size is not None and args.chunk_size < 1:
        return _fail(f"--chunk-size {args.chunk_size}: must be >= 1")
    if args.dask and args.workers is not None:
        return _fail("--workers and --dask: give one (the cluster decides its workers)")
    try:
        study = load_study(args.config, args.set, duration_s=args.duration, no_disturbances=args.no_disturbances,
                           base_seed=args.base_seed)  # fmt: skip
        engine = args.engine or study.default_engine
        get_engine(engine)
        sitl = study.scenario_raw.get("sitl")  # the batched engine has no drag term (D76): refuse, do not mispredict
        th = sitl.get("thrust") if isinstance(sitl, dict) else None
        if engine == "batched" and isinstance(th, dict) and th.get("drag_N_per_mps", 0.0) not in (0, 0.0, [0, 0, 0]):
            raise ConfigError(f"{study.origin}: sitl.thrust.drag_N_per_mps: the batched engine models no drag; "
                              "use --engine per-vehicle")  # fmt: skip
        out = check_out_dir(args.out if args.out else default_out_dir(study.name, "montecarlo"), "montecarlo",
                            force=args.force)  # fmt: skip
    except (ConfigError, EngineUnavailable, OutDirError) as e:
        return _fail(str(e))
    log = (lambda m: None) if args.quiet else (lambda m: print(f"[montecarlo] {m}", file=sys.stderr, flush=True))
    # SIGINT and SIGTERM stop the study with its finished trials kept, as they stop the SITL, the
    # bridge and the swarm; installed explicitly, since Python leaves SIGINT ignored when it was
    # ignored at start (a background job of a non-interactive shell, a pytest-xdist worker's child)
    old = signal.signal(signal.SIGTERM, _sigterm)
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        res = run_study(
            study, args.trials, out, engine=engine, workers=args.workers or default_workers(), dask_address=args.dask,
            chunk_size=args.chunk_size, progress_stream=None if args.quiet else sys.stderr, log=log,
        )  # fmt: skip
    except (StoreMismatch, ClusterUnavailable) as e:
        return _fail(str(e))
    except KeyboardInterrupt:
        print(f"rdv-mav montecarlo: interrupted; finished trials are in {out}/results.jsonl; "
              "rerun the same command to resume", file=sys.stderr)  # fmt: skip
        return EXIT_INTERRUPTED
    except OSError as e:
        print(f"rdv-mav montecarlo: {e}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        signal.signal(signal.SIGTERM, old)
        signal.signal(signal.SIGINT, old_int)
    s = res.summary
    s_out = {"component": "montecarlo", "study": study.name, "config": study.origin, **study.identity(engine, args.chunk_size or study.default_chunk_size), "trials_requested": args.trials,
             "ran_now": res.ran_now, "resumed_from": res.resumed_from, "errors": res.errors, **s}  # fmt: skip
    write_json_atomic(out / "summary.json", s_out)
    regs = write_regressions(study, res.records, out / "nonconverged")
    written = ["results.csv", "results.jsonl", "summary.json"]
    if not args.no_plots:
        if not args.quiet:
            print("[montecarlo] drawing the figures", file=sys.stderr, flush=True)
        from rdv_mav.montecarlo.plots import write_plots
        from rdv_mav.plotting.figure3 import PlotsUnavailable

        try:
            written += [p.name for p in write_plots(res.records, out, study.name, study.worst_plotted)]
        except PlotsUnavailable as e:
            print(f"note: {e}", file=sys.stderr)
    ov = s["overall"]
    print(f"wrote {out}/" + ", ".join(written) + (f", nonconverged/ ({len(regs)} configs)" if regs else ""))
    if ov["trials"]:
        lo, hi = ov["wilson95"]
        ttr = s.get("time_to_rendezvous_s") or {}
        print(f"{ov['converged']}/{ov['trials']} converged ({ov['rate']:.4f}, 95 % Wilson [{lo:.4f}, {hi:.4f}])"
              + (f"; time to rendezvous median {ttr['median']:.1f} s, p95 {ttr['p95']:.1f} s" if ttr else "")
              + (f"; {s['trials_rejected']} rejected" if s["trials_rejected"] else ""))  # fmt: skip
    if res.errors:
        print(f"rdv-mav montecarlo: {res.errors} trial(s) failed in the engine (see results.jsonl); rerun to retry",
              file=sys.stderr)  # fmt: skip
        return EXIT_FAILED
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m rdv_mav.montecarlo.cli``) until ``rdv-mav montecarlo`` is wired in."""
    ap = argparse.ArgumentParser(prog="rdv-mav")
    sub = ap.add_subparsers(dest="command", required=True)
    add_parser(sub)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
