"""``rdv-mav bench --suite core``: controller step time and in-process simulator speed.

* Controller step, one vehicle with 2 and 4 neighbours: the fast float kernel against the numpy
  reference implementation (:mod:`rdv_mav.control.reference`) on the same seeded inputs;
  per-call times, median and p99.
* Simulator speed, the paper scenario with disturbances at 250 Hz and 1 kHz control: simulated
  seconds per wall second, median of repeats, beside a physics-only baseline (the same RK4
  integrator and disturbance model with the controller replaced by a constant hover command).
"""

from __future__ import annotations

import functools
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from rdv_mav.config.controller import build_controller
from rdv_mav.control import LocalInput, NeighbourInput
from rdv_mav.control.reference import reference_compute
from rdv_mav.dynamics import DisturbanceModel
from rdv_mav.geometry import quat_normalize, quat_to_rot
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator, build_rigid_body, initial_states

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper_table1.toml"


def machine_line(info: dict, quick: bool, numpy: bool = False) -> str:
    """The first line of every suite's output: the machine, the load, and a --quick warning."""
    np_part = f", numpy {info['numpy']}" if numpy else ""
    return (f"machine: {info['cpu']} ({info['cores']} cores), Python {info['python']}{np_part}, "
            f"load {info['loadavg_1min']:.2f}" + ("   [--quick: not for reporting]" if quick else ""))  # fmt: skip


def swarm_cmd(config: Path, clock: str, duration: float, out: Path, sets: list[str], quiet: bool = False) -> list[str]:
    """``rdv-mav swarm`` as a child process of this interpreter, with ``--set`` overrides."""
    return [sys.executable, "-m", "rdv_mav", "swarm", str(config), "--clock", clock, "--duration", str(duration),
            *(["--quiet"] if quiet else []), "--out", str(out), *[a for s in sets for a in ("--set", s)]]  # fmt: skip


def median_of(rows: list[dict], key: str):
    """Median of ``rows[*][key]`` over the rows where it is a number; None when there is none."""
    xs = [r[key] for r in rows if isinstance(r.get(key), (int, float)) and not isinstance(r.get(key), bool)]
    return statistics.median(xs) if xs else None


def write_json(json_path: str | None, doc: dict) -> None:
    """``--json FILE``: the suite's results, and a line saying where they went."""
    if json_path:
        Path(json_path).write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {json_path}")


def machine_info() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "platform": platform.platform(),
        "loadavg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }


def _inputs(n_neighbours: int, count: int, seed: int = 11) -> list[LocalInput]:
    rng = np.random.default_rng(seed)

    def v3(s):
        return tuple(float(c) for c in rng.normal(0, s, 3))

    def rot():
        return quat_to_rot(quat_normalize(tuple(float(c) for c in rng.normal(size=4))))

    out = []
    for _ in range(count):
        R = np.array(rot()).reshape(3, 3)
        up = tuple(float(c) for c in -R.T @ np.array([0.0, 0.0, 1.0]))
        nbs = tuple(
            NeighbourInput(j + 2, v3(3.0), v3(1.0), rot(), v3(0.5), float(rng.uniform(15, 25)), float(rng.normal()))
            for j in range(n_neighbours)
        )
        out.append(LocalInput(up, v3(0.5), nbs))
    return out


def _controller(n_neighbours: int):
    """Vehicle 1 of a star graph with n neighbours and the paper's gains (2·n·a < m g holds)."""
    sets = [f"graph.edges={[[1, j + 2] for j in range(n_neighbours)]}", f"graph.weights={[1.0] * n_neighbours}"]
    vehicles = "[" + ",".join("{position_m=[%d,0,0], quaternion_wxyz=[1,0,0,0]}" % k for k in range(n_neighbours + 1)) + "]"
    sc = load_scenario(PAPER, [f"vehicles={vehicles}", *sets])
    return build_controller(sc, 0)


def _per_call_ns(fn, inputs, reps: int) -> list[float]:
    perf = time.perf_counter_ns
    times = []
    n = len(inputs)
    for k in range(reps):
        inp = inputs[k % n]
        t0 = perf()
        fn(inp)
        times.append(perf() - t0)
    return times


def _stats_us(ns: list[float]) -> dict:
    a = np.asarray(ns) / 1e3
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "calls": len(a)}


def bench_controller(quick: bool) -> list[dict]:
    rows = []
    for nn in (2, 4):
        ctrl = _controller(nn)
        inputs = _inputs(nn, 1000)
        _per_call_ns(ctrl.compute, inputs, 2000)  # warm-up
        fast = _stats_us(_per_call_ns(ctrl.compute, inputs, 5000 if quick else 50000))
        ref = _stats_us(_per_call_ns(functools.partial(reference_compute, ctrl), inputs, 300 if quick else 3000))
        rows.append(
            {
                "neighbours": nn,
                "fast": fast,
                "numpy_reference": ref,
                "speedup_median": ref["median_us"] / fast["median_us"],
            }
        )
    return rows


def _physics_only(sc, duration_s: float, seed: int) -> float:
    """Baseline: same integrator, disturbance model and tick structure, constant hover command."""
    body = build_rigid_body(sc)
    dist = DisturbanceModel(sc.disturbances, sc.n, seed)
    states = initial_states(sc)
    rate = sc.controller.control_rate_hz
    dt = sc.controller.period_s
    hover = sc.vehicle.mass_kg * sc.gravity_mps2
    zero = (0.0, 0.0, 0.0)
    t0 = time.perf_counter()
    for k in range(int(round(duration_s * rate))):
        t = k * dt
        for i in range(sc.n):
            d = dist.at_time(i, t)
            states[i] = body.step(states[i], hover, zero, dt, d.force_N, d.torque_Nm)
    return duration_s / (time.perf_counter() - t0)


def bench_simulator(quick: bool) -> list[dict]:
    rows = []
    duration = 5.0 if quick else 30.0
    repeats = 1 if quick else 3
    for rate in (250.0, 1000.0):
        sc = load_scenario(PAPER, [f"controller.control_rate_hz={rate}"])
        full, base = [], []
        for r in range(repeats):
            res = FixedStepSimulator(sc, seed=r).run(duration)
            full.append(res.summary["realtime_factor"])
            base.append(_physics_only(sc, duration, r))
        rows.append(
            {
                "control_rate_hz": rate,
                "simulated_s": duration,
                "repeats": repeats,
                "closed_loop_realtime_factor_median": statistics.median(full),
                "closed_loop_realtime_factor_all": full,
                "physics_only_realtime_factor_median": statistics.median(base),
            }
        )
    return rows


def run_core_suite(json_path: str | None = None, quick: bool = False) -> int:
    info = machine_info()
    print(machine_line(info, quick, numpy=True))
    print("\ncontroller step, one vehicle (RC: eq. 7 + eq. 8 + eq. 5 with both derivative levels)")
    print(f"  {'neighbours':>10} {'fast median':>12} {'fast p99':>10} {'numpy ref median':>17} {'speed-up':>9}")
    ctrl = bench_controller(quick)
    for r in ctrl:
        print(f"  {r['neighbours']:>10} {r['fast']['median_us']:>10.1f}us {r['fast']['p99_us']:>8.1f}us "
              f"{r['numpy_reference']['median_us']:>15.1f}us {r['speedup_median']:>8.1f}x")  # fmt: skip
    print("\nin-process simulator, paper scenario (5 vehicles) with disturbances, RK4 1 step per tick")
    print(f"  {'control':>8} {'closed loop':>14} {'physics only':>14}   (simulated s per wall s, median)")
    sim = bench_simulator(quick)
    for r in sim:
        print(f"  {r['control_rate_hz']:>6.0f}Hz {r['closed_loop_realtime_factor_median']:>13.1f}x "
              f"{r['physics_only_realtime_factor_median']:>13.1f}x")  # fmt: skip
    targets = {
        "controller_4_neighbours_median_le_50us": bool(ctrl[1]["fast"]["median_us"] <= 50.0),
        "paper_scenario_250Hz_ge_20x_realtime": bool(sim[0]["closed_loop_realtime_factor_median"] >= 20.0),
    }
    print("\ntargets: " + ", ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in targets.items()))
    write_json(json_path, {"suite": "core", "quick": quick, "machine": info, "controller": ctrl, "simulator": sim,
                           "targets": targets})  # fmt: skip
    return 0
