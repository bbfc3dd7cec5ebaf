#!/usr/bin/env python3
"""Degradation study: the swarm over MAVLink with an impaired neighbour radio.

Runs the paper scenario end to end (SITL + 5 bridge processes, lockstep, so every run is
deterministic) with every neighbour link impaired through the SITL's radio (rdv_mav/link, the
same model as ``rdv-mav link``), and records time to rendezvous and final spread against

* loss, random (i.i.d.) and bursty (Gilbert, mean burst 10 messages), at no added delay;
* delay (jitter 30 % of it), without loss and with 20 % random / bursty loss.

Noise-free, 100 Hz control, torque mode, so that only the link matters. Writes
``docs/degradation.md`` (table + the command), ``docs/figures/degradation.png`` and
``docs/degradation.json`` (every run's numbers; finished runs are reused when the study is run
again with the same settings, so an interrupted study resumes).

    python tools/degradation_study.py            # the full study (about 25 min on 2 cores)
    python tools/degradation_study.py --quick    # 3 short runs, a smoke test of the pipeline
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdv_mav.bench.swarm import _ports  # noqa: E402
from rdv_mav.plotting import draw_run_figures  # noqa: E402
from rdv_mav.scenarios.load import load_scenario  # noqa: E402
from rdv_mav.swarm.launcher import run_swarm, score  # noqa: E402

CONFIG = ROOT / "configs" / "paper_table1.toml"
BASE = ["disturbances.enabled=false", "controller.control_rate_hz=100", "sitl.lockstep_timeout_s=5"]  # no missed ticks under load
LOSSES = [0.1, 0.2, 0.35, 0.5]
DELAYS_MS = [50, 100, 200, 300, 500, 1000]
BURST_LEN = 10


def cases(quick: bool) -> list[dict]:
    out = [{"family": "baseline", "loss": 0.0, "kind": "none", "delay_ms": 0}]
    if quick:
        return out + [{"family": "loss", "loss": 0.2, "kind": "random", "delay_ms": 0},
                      {"family": "delay", "loss": 0.0, "kind": "none", "delay_ms": 100}]  # fmt: skip
    for kind in ("random", "bursty"):
        out += [{"family": "loss", "loss": p, "kind": kind, "delay_ms": 0} for p in LOSSES]
    out += [{"family": "delay", "loss": 0.0, "kind": "none", "delay_ms": d} for d in DELAYS_MS]
    for kind in ("random", "bursty"):
        out += [{"family": "delay+loss", "loss": 0.2, "kind": kind, "delay_ms": d} for d in DELAYS_MS]
    return out


def sets_for(c: dict) -> list[str]:
    s = list(BASE)
    if c["delay_ms"]:
        s += [f"sitl.radio.delay_ms={c['delay_ms']}", f"sitl.radio.jitter_ms={0.3 * c['delay_ms']:g}"]
    if c["kind"] == "random":
        s += [f"sitl.radio.loss={c['loss']}"]
    elif c["kind"] == "bursty":
        s += [f"sitl.radio.burst_loss={c['loss']}", f"sitl.radio.burst_length={BURST_LEN}"]
    return s


def key(c: dict, duration: float, seed: int) -> str:
    return json.dumps({**c, "duration": duration, "seed": seed, "base": BASE, "burst": BURST_LEN}, sort_keys=True)


def run_case(c: dict, duration: float, seed: int) -> dict:
    sets = sets_for(c)
    sc = load_scenario(CONFIG, sets)
    sets = sets + _ports()  # random high ports: never the defaults a user's SITL may hold
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        launch = run_swarm(sc, str(CONFIG), clock="lockstep", duration_s=duration, seed=seed, no_disturbances=True,
                           sets=sets, out=out, log=lambda m: None)  # fmt: skip
        s = score(sc, out, launch, figures=draw_run_figures)
        nb = {}
        for i in range(1, sc.n + 1):
            p = out / f"bridge{i}" / "summary.json"
            if p.exists():
                for j, st in json.loads(p.read_text())["neighbours"].items():
                    nb[f"{i}<-{j}"] = {k: st[k] for k in ("received", "lost", "out_of_order", "stale_ticks", "faded_out_ticks")}
    return {
        **c,
        "sets": sets,
        "time_to_rendezvous_s": s.get("time_to_rendezvous_s"),
        "final_spread_m": s.get("max_pairwise_distance_m"),
        "peak_spread_m": s.get("peak_spread_m"),
        "group_speed_mps": s.get("group_speed_mps"),
        "wall_s": launch.get("wall_time_s"),
        "stopped_by": launch.get("stopped_by"),
        "neighbour_links": nb,
    }


def fmt(x, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def write_docs(rows: list[dict], duration: float, seed: int, tol: float, command: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = ROOT / "docs" / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    base = next(r for r in rows if r["family"] == "baseline")
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5), sharex="col")
    for kind, mk in (("random", "o-"), ("bursty", "s--")):
        rs = [base] + [r for r in rows if r["family"] == "loss" and r["kind"] == kind]
        xs = [100 * r["loss"] for r in rs]
        ax[0, 0].plot(xs, [r["time_to_rendezvous_s"] if r["time_to_rendezvous_s"] is not None else float("nan") for r in rs], mk, label=kind)
        ax[1, 0].semilogy(xs, [max(r["final_spread_m"], 1e-12) for r in rs], mk, label=kind)
    for fam, kind, mk, lab in (("delay", "none", "o-", "no loss"), ("delay+loss", "random", "s--", "20 % random"),
                               ("delay+loss", "bursty", "^:", "20 % bursty")):  # fmt: skip
        rs = ([base] if fam == "delay" else []) + [r for r in rows if r["family"] == fam and r["kind"] == kind]
        xs = [r["delay_ms"] for r in rs]
        ax[0, 1].plot(xs, [r["time_to_rendezvous_s"] if r["time_to_rendezvous_s"] is not None else float("nan") for r in rs], mk, label=lab)
        ax[1, 1].semilogy(xs, [max(r["final_spread_m"], 1e-12) for r in rs], mk, label=lab)
    ax[0, 0].set_ylabel(f"time to rendezvous (< {tol:g} m), s")
    ax[1, 0].set_ylabel(f"max pairwise distance at t = {duration:g} s, m")
    ax[1, 0].set_xlabel("neighbour-link loss, % (no added delay)")
    ax[1, 1].set_xlabel("neighbour-link delay, ms (jitter ±30 %)")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    ax[1, 0].axhline(tol, color="k", lw=0.6)
    ax[1, 1].axhline(tol, color="k", lw=0.6)
    fig.suptitle("Paper scenario over MAVLink (lockstep, noise-free, 100 Hz): impaired neighbour radio\n"
                 "missing points: no rendezvous within the run", fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(figs / "degradation.png", dpi=110)
    plt.close(fig)

    lines = [
        "# Degradation study: the neighbour link",
        "",
        f"Regenerate with `{command}`. Paper scenario end to end over MAVLink (SITL + 5 bridge processes,",
        f"lockstep), noise-free, torque mode, 100 Hz control, {duration:g} s, seed {seed}; every neighbour",
        "link impaired through the SITL's radio (the model of docs/link.md, also behind `rdv-mav link`).",
        "The radio's minimum latency of one tick (10 ms) is always there. Bursty = Gilbert loss with mean",
        f"burst {BURST_LEN} messages; jitter is uniform ±30 % of the delay (it reorders; out-of-order",
        "messages are dropped by the bridge as older than the one it holds).",
        "",
        "![degradation](figures/degradation.png)",
        "",
        f"| family | loss | kind | delay ms | time to rendezvous (< {tol:g} m) s | final spread m | peak spread m | group speed m/s | wall s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['family']} | {100 * r['loss']:.0f} % | {r['kind']} | {r['delay_ms']} | "
                     f"{fmt(r['time_to_rendezvous_s'], '.1f')} | {fmt(r['final_spread_m'], '.3g')} | "
                     f"{fmt(r['peak_spread_m'], '.1f')} | {fmt(r['group_speed_mps'], '.3f')} | {fmt(r['wall_s'], '.0f')} |")  # fmt: skip
    def last_ok(rs, field):
        ok = [r[field] for r in rs if r["time_to_rendezvous_s"] is not None]
        bad = [r[field] for r in rs if r["time_to_rendezvous_s"] is None]
        return (max(ok) if ok else None), (min(bad) if bad else None)

    lines += ["", "## Where it stops converging", ""]
    for fam, kind, lab in (("loss", "random", "random loss"), ("loss", "bursty", "bursty loss"),
                           ("delay", "none", "delay, no loss"), ("delay+loss", "random", "delay, 20 % random loss"),
                           ("delay+loss", "bursty", "delay, 20 % bursty loss")):  # fmt: skip
        rs = [r for r in rows if r["family"] == fam and r["kind"] == kind]
        f = "loss" if fam == "loss" else "delay_ms"
        ok, bad = last_ok(rs, f)
        unit = (lambda x: f"{100 * x:.0f} %") if f == "loss" else (lambda x: f"{x} ms")
        lines.append(f"- {lab}: rendezvous up to {unit(ok) if ok is not None else '—'}"
                     + (f"; none from {unit(bad)}" if bad is not None else " (the largest level run)"))  # fmt: skip
    lines += [
        "",
        "How to read it:",
        "- Neighbour states are extrapolated to the control instant with the thrust they carry, so i.i.d.",
        "  loss costs little: a lost message is replaced by the next one 10 ms later. Bursts age the data by",
        "  their length and cost more.",
        "- Data older than `bridge.fade_start_s` (0.1 s) fade out smoothly and are gone at `fade_end_s`",
        "  (0.5 s). From about 0.4 s of delay the neighbours are mostly or entirely faded out: the weights of",
        "  the consensus law shrink and the graph falls apart; at 1 s every neighbour is faded out at every",
        "  tick (`faded_out_ticks` in docs/degradation.json), so the numbers do not depend on loss. With no",
        "  neighbour, vehicle 3 (which starts exactly upside down, noise-free) sits on the thrust-direction",
        "  law's measure-zero equilibrium `q̃ = -e3` and thrusts itself downward at 2 g: 250 s x 2 g / 5",
        "  vehicles = 981 m/s is the group speed in those rows, and the 6e5 m spread. Widening the fade window would separate the controller's own delay tolerance from this",
        "  policy; it is a config value, not a property of the law.",
        "",
        "Every run's numbers, with each bridge's per-neighbour counters: `docs/degradation.json`.",
        "",
    ]
    (ROOT / "docs" / "degradation.md").write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=250.0, help="simulated seconds per run (default 250)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="3 runs of 20 s into /tmp (does not touch docs/)")
    args = ap.parse_args(argv)
    duration = 20.0 if args.quick else args.duration
    results_path = Path(tempfile.gettempdir()) / "rdv_degradation_quick.json" if args.quick else ROOT / "docs" / "degradation.json"
    done = {}
    if results_path.exists() and not args.quick:
        for r in json.loads(results_path.read_text()).get("runs", []):
            done[r["_key"]] = r
    todo = cases(args.quick)
    rows = []
    t0 = time.perf_counter()
    for k, c in enumerate(todo):
        kk = key(c, duration, args.seed)
        if kk in done:
            rows.append(done[kk])
            print(f"[{k + 1}/{len(todo)}] {c} (done before)", flush=True)
            continue
        r = run_case(c, duration, args.seed)
        r["_key"] = kk
        rows.append(r)
        el = time.perf_counter() - t0
        print(f"[{k + 1}/{len(todo)}] {c['family']:>10} loss {100 * c['loss']:4.0f} % {c['kind']:>6} delay {c['delay_ms']:5d} ms: "
              f"ttr {fmt(r['time_to_rendezvous_s'], '.1f')} s, final {fmt(r['final_spread_m'], '.3g')} m "
              f"({r['wall_s']:.0f} s wall; elapsed {el:.0f} s)", flush=True)  # fmt: skip
        if r["stopped_by"]:
            print(f"  run stopped early: {r['stopped_by']}", file=sys.stderr)
        results_path.write_text(json.dumps({"duration_s": duration, "seed": args.seed, "runs": rows}, indent=1) + "\n")
    if args.quick:
        print(f"wrote {results_path} (quick: docs/ untouched)")
        return 0
    tol = load_scenario(CONFIG).rendezvous_tolerance_m
    write_docs(rows, duration, args.seed, tol, "python tools/degradation_study.py")
    print(f"wrote docs/degradation.md, docs/figures/degradation.png, {results_path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
