"""Evidence for the minimum-separation guard (docs/separation.md): dense random starts inside the
guaranteed set never come closer than the limit, in-process (many) and over MAVLink on the SITL's
ground truth (a few, lockstep, rate mode); a start outside the set fails.

    nice -n 10 .venv/bin/python tools/separation_study.py --samples 120 --mavlink 3 \
        --out docs/results/separation

writes ``separation.json`` (every sample, the commands, the machine, the date) and ``separation.md``.

Starts (seeded, ``--seed``): n vehicles (6, 8, 10 in turn) placed one by one uniformly in a cube of
side ``--cube-m`` around (3, 3, -20) m with velocities uniform in a ball of radius ``--speed-mps``,
a vehicle redrawn until every pair it forms is inside the guaranteed set (``h >= 0``, the barrier of
rdv_mav/control/separation.py); ring graph with a_ij = 0.5 N; the rest of configs/separation_dense.toml
(rate mode, D = 1 m). Outside: two level vehicles head-on 4 m apart closing at c, the set's boundary
speed ``c_set`` (h = 0) and, by bisection over in-process runs, the smallest failing speed ``c_fail``;
the failing start is also flown over MAVLink.
"""

from __future__ import annotations

import argparse
import copy
import datetime as _dt
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdv_mav.bench.core import machine_info  # noqa: E402
from rdv_mav.config.controller import separation_params  # noqa: E402
from rdv_mav.config.scenario import parse_scenario, read_toml_file  # noqa: E402
from rdv_mav.control.separation import barrier_value  # noqa: E402
from rdv_mav.scenarios import toml_out  # noqa: E402
from rdv_mav.simulation import FixedStepSimulator  # noqa: E402

BASE = ROOT / "configs" / "separation_dense.toml"
CENTRE = (3.0, 3.0, -20.0)


def scenario_raw(x: list, v: list, duration_s: float) -> dict:
    """The base config with these vehicles (positions, velocities in NED) on a ring graph."""
    raw = copy.deepcopy(read_toml_file(BASE))
    n = len(x)
    raw["vehicles"] = [{"name": f"uav{k + 1}", "position_m": [float(c) for c in x[k]],
                        "velocity_mps": [float(c) for c in v[k]], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]}
                       for k in range(n)]  # fmt: skip
    edges = [[1, 2]] if n == 2 else [[k + 1, (k + 1) % n + 1] for k in range(n)]
    raw["graph"] = {"edges": edges, "weights": [0.5] * len(edges)}
    raw["simulation"]["duration_s"] = duration_s
    raw["bridge"]["peer_hosts"] = ["127.0.0.1"] * n
    raw["scenario"]["name"] = f"separation_study_{n}"
    return raw


def draw_start(rng: random.Random, n: int, cube: float, speed: float, params) -> tuple[list, list]:
    x: list[np.ndarray] = []
    v: list[np.ndarray] = []
    for _ in range(n):
        for _attempt in range(100000):
            p = np.array([CENTRE[k] + rng.uniform(-cube / 2, cube / 2) for k in range(3)])
            while True:
                w = np.array([rng.uniform(-1, 1) for _ in range(3)])
                if w @ w <= 1.0:
                    break
            w = w * speed
            if all(barrier_value(params, tuple(q - p), tuple(u - w)) >= 0.0 for q, u in zip(x, v)):
                x.append(p)
                v.append(w)
                break
        else:
            raise RuntimeError(f"cannot place {n} vehicles in a {cube} m cube inside the set")
    return x, v


def min_pair_distance(x: list) -> float:
    return min(float(np.linalg.norm(x[i] - x[j])) for i in range(len(x)) for j in range(i + 1, len(x)))


def in_process(raw: dict) -> dict:
    sc = parse_scenario(raw, "<study>", mavlink=False)
    s = FixedStepSimulator(sc).run().summary
    return {"closest_approach_m": s["closest_approach_m"], "pair": s["closest_approach_pair"],
            "infeasible_ticks": sum(s["separation"]["infeasible_ticks"]),
            "active_ticks": sum(s["separation"]["active_ticks"])}  # fmt: skip


def over_mavlink(raw: dict, out_dir: Path, port_seed: int, bias_m: float) -> dict:
    raw = copy.deepcopy(raw)
    raw["sitl"]["gnss_bias_m"] = bias_m
    raw["sitl"]["ground_truth_rate_hz"] = 250.0
    base = 30000 + (port_seed * 97) % 25000
    raw["sitl"].update({"bind_port_base": base, "offboard_port_base": base + 20, "gcs_port": base + 40})
    raw["bridge"]["neighbour_port_base"] = base + 60
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = out_dir / "config.toml"
    cfg.write_text(toml_out.dumps(raw))
    run = out_dir / "run"
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "swarm", str(cfg), "--clock", "lockstep", "--quiet", "--force",
                        "--out", str(run)], cwd=ROOT, capture_output=True, text=True, timeout=1800)  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-2000:])
    s = json.loads((run / "summary.json").read_text())
    b = [json.loads((run / f"bridge{k + 1}" / "summary.json").read_text()) for k in range(len(raw["vehicles"]))]
    return {"closest_approach_m": s["closest_approach_m"], "pair": s["closest_approach_pair"],
            "deterministic": s.get("deterministic"), "gnss_bias_m": bias_m, "wall_s": time.monotonic() - t0,
            "infeasible_ticks": sum(x["counters"].get("separation_infeasible_ticks", 0) for x in b),
            "output_mode": b[0]["output_mode"]}  # fmt: skip


def head_on(c: float, gap0: float = 4.0, duration_s: float = 6.0) -> dict:
    x = [np.array([0.0, 0.0, -20.0]), np.array([gap0, 0.0, -20.0])]
    v = [np.array([c / 2, 0.0, 0.0]), np.array([-c / 2, 0.0, 0.0])]
    return scenario_raw(x, v, duration_s)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=120)
    ap.add_argument("--mavlink", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cube-m", type=float, default=6.0)
    ap.add_argument("--speed-mps", type=float, default=0.5)
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--bias-m", type=float, default=0.2, help="SITL GNSS bias in the MAVLink runs")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "separation")
    a = ap.parse_args()
    params = separation_params(parse_scenario(read_toml_file(BASE), str(BASE)))
    D = params.min_distance_m
    rng = random.Random(a.seed)
    t_start = time.monotonic()
    samples = []
    for k in range(a.samples):
        n = (6, 8, 10)[k % 3]
        x, v = draw_start(rng, n, a.cube_m, a.speed_mps, params)
        r = in_process(scenario_raw(x, v, a.duration_s))
        r.update({"sample": k, "n": n, "start_min_distance_m": min_pair_distance(x)})
        samples.append(r)
        print(f"[in-process {k + 1}/{a.samples}] n={n} start {r['start_min_distance_m']:.2f} m -> closest "
              f"{r['closest_approach_m']:.3f} m", file=sys.stderr, flush=True)  # fmt: skip
    mav = []
    tmp = Path(tempfile.mkdtemp(prefix="separation_study_"))
    for k in range(a.mavlink):
        n = (4, 6)[k % 2]
        x, v = draw_start(rng, n, a.cube_m * (n / 10) ** (1 / 3), a.speed_mps, params)
        r = over_mavlink(scenario_raw(x, v, a.duration_s), tmp / f"mav{k}", a.seed * 10 + k, a.bias_m)
        r.update({"sample": k, "n": n, "start_min_distance_m": min_pair_distance(x)})
        mav.append(r)
        print(f"[mavlink {k + 1}/{a.mavlink}] n={n} -> closest {r['closest_approach_m']:.3f} m", file=sys.stderr, flush=True)
    # outside: the head-on family
    lo, hi = 0.0, 20.0
    for _ in range(40):  # c_set: h = 0 at the start
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if barrier_value(params, (4.0, 0.0, 0.0), (-mid, 0.0, 0.0)) >= 0.0 else (lo, mid)
    c_set = lo
    inside = in_process(head_on(c_set))
    lo, hi = c_set, 20.0
    if in_process(head_on(hi))["closest_approach_m"] >= D:
        raise RuntimeError("even 20 m/s head-on does not fail")
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if in_process(head_on(mid))["closest_approach_m"] >= D else (lo, mid)
    c_fail = hi
    fail = in_process(head_on(c_fail))
    fail_mav = over_mavlink(head_on(c_fail), tmp / "fail", a.seed * 10 + 9, a.bias_m)
    cl = [s["closest_approach_m"] for s in samples]
    res = {
        "what": "separation guard: closest approach from dense starts inside the guaranteed set, and a start outside",
        "command": " ".join(["tools/separation_study.py", *sys.argv[1:]]),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "wall_s": time.monotonic() - t_start,
        "config": str(BASE.relative_to(ROOT)),
        "params": params._asdict(),
        "limit_m": D,
        "in_process": {"samples": samples, "n_samples": len(samples), "min_closest_approach_m": min(cl),
                       "median_closest_approach_m": float(np.median(cl)), "below_limit": sum(c < D for c in cl),
                       "infeasible_ticks": sum(s["infeasible_ticks"] for s in samples)},  # fmt: skip
        "mavlink": {"samples": mav, "limit_true_m": D - 2 * a.bias_m,
                    "min_closest_approach_m": min((m["closest_approach_m"] for m in mav), default=None)},  # fmt: skip
        "outside": {"family": "two level vehicles head-on, 4 m apart, closing at c (m/s)", "c_set_mps": c_set,
                    "at_c_set": inside, "c_fail_mps": c_fail, "at_c_fail": fail, "at_c_fail_mavlink": fail_mav},  # fmt: skip
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    js = a.out.with_suffix(".json")
    js.write_text(json.dumps(res, indent=1) + "\n")
    ip, mv, o = res["in_process"], res["mavlink"], res["outside"]
    md = [
        "# Separation guard: dense starts and a start outside the set",
        "",
        f"`{res['command']}` ({res['date']}, {res['wall_s']:.0f} s wall; machine in {js.name}). "
        f"Config {res['config']}: D = {D:g} m, a_cap = {params.max_accel_mps2:g} m/s², a_b = {params.brake_accel_mps2:g} m/s², "
        f"a_t = {params.turn_accel_mps2:g} m/s², τ = {params.turn_time_s:.3f} s, γ = {params.gamma_per_s:g} /s.",
        "",
        "| runs | starts | closest approach (min / median) | below the limit | infeasible ticks |",
        "|---|---|---|---|---|",
        f"| in-process, {ip['n_samples']} | 6/8/10 vehicles, {a.cube_m:g} m cube, |v| ≤ {a.speed_mps:g} m/s, all pairs h ≥ 0 "
        f"| {ip['min_closest_approach_m']:.3f} / {ip['median_closest_approach_m']:.3f} m | {ip['below_limit']} (limit {D:g} m) "
        f"| {ip['infeasible_ticks']} |",
    ]
    if mav:
        md.append(f"| MAVLink lockstep rate mode, {len(mav)} (SITL ground truth at 250 Hz, GNSS bias {a.bias_m:g} m) "
                  f"| 4/6 vehicles, same draw | {mv['min_closest_approach_m']:.3f} m | "
                  f"{sum(m['closest_approach_m'] < mv['limit_true_m'] for m in mav)} (true limit D - 2 bias = {mv['limit_true_m']:g} m) "
                  f"| {sum(m['infeasible_ticks'] for m in mav)} |")  # fmt: skip
    md += [
        "",
        f"Outside the set ({o['family']}): the set's boundary is c_set = {o['c_set_mps']:.3f} m/s (closest approach there "
        f"{o['at_c_set']['closest_approach_m']:.3f} m); the smallest failing speed found by bisection is c_fail = "
        f"{o['c_fail_mps']:.3f} m/s: closest approach {o['at_c_fail']['closest_approach_m']:.3f} m in-process and "
        f"{o['at_c_fail_mavlink']['closest_approach_m']:.3f} m over MAVLink on ground truth (limit {D:g} m). "
        f"Starts between c_set and c_fail are outside the guarantee and did not fail: the set is conservative "
        f"(docs/separation.md, 'How tight the set is').",
        "",
    ]
    a.out.with_suffix(".md").write_text("\n".join(md))
    print(f"wrote {js} and {a.out.with_suffix('.md')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
