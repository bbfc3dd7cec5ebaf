"""``rdv-mav bench --suite swarm``: the whole swarm over MAVLink (SITL + 5 bridge processes).

* Lockstep, paper scenario (disturbances on), 100 Hz and 250 Hz control: wall time, speed-up over
  real time, per-tick bridge compute time; beside the in-process simulator on the same scenario.
* Realtime at 250 Hz and 500 Hz: loop-period jitter (|period - nominal|, p99 over bridges) and the
  age of the attitude telemetry when the controller used it (telemetry-to-setpoint latency).
"""

from __future__ import annotations

import json
import random
import subprocess
import tempfile
from pathlib import Path

from rdv_mav.bench.core import PAPER, machine_info, machine_line, swarm_cmd, write_json
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator


def _ports(n: int = 5) -> list[str]:
    w = max(20, n + 2)
    base = random.Random().randrange(30000, 60000 - 4 * w)
    return [f"sitl.bind_port_base={base}", f"sitl.offboard_port_base={base + w}", f"sitl.gcs_port={base + 2 * w}",
            f"bridge.neighbour_port_base={base + 3 * w}"]  # fmt: skip


def n_vehicle_config(n: int, path: Path) -> Path:
    """The paper's config with ``n`` vehicles: level, at rest, 10 m apart on a line, path graph."""
    text = PAPER.read_text()
    head = text[: text.index("[[vehicles]]")]
    tail = text[text.index("[controller]") :]
    veh = "".join(f'[[vehicles]]\nname = "uav{i + 1}"\nposition_m = [{10.0 * i}, 0.0, 0.0]\nvelocity_mps = [0.0, 0.0, 0.0]\n'
                  f"quaternion_wxyz = [1.0, 0.0, 0.0, 0.0]\nomega_radps = [0.0, 0.0, 0.0]\n\n" for i in range(n))  # fmt: skip
    graph = f"[graph]\nedges = {[[i + 1, i + 2] for i in range(n - 1)]}\nweights = {[1.0] * (n - 1)}\n\n"
    tail = "\n".join(ln for ln in tail.splitlines() if not ln.strip().startswith("peer_hosts")) + "\n"
    path.write_text(head + veh + graph + tail)
    return path


def _swarm(clock: str, rate: float, duration: float, config: Path = PAPER, n: int = 5) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        sets = [*_ports(n), f"controller.control_rate_hz={rate}"]
        if 1000.0 % rate:
            raise ValueError(rate)
        cmd = swarm_cmd(config, clock, duration, out, sets)
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if p.returncode != 0:
            raise RuntimeError(f"swarm failed: {p.stderr[-2000:]}")
        return json.loads((out / "summary.json").read_text())


def run_swarm_suite(json_path: str | None = None, quick: bool = False) -> int:
    info = machine_info()
    print(machine_line(info, quick))
    dur = 5.0 if quick else 30.0
    print(f"\nlockstep swarm, paper scenario with disturbances, {dur:g} s simulated (SITL + 5 bridge processes)")
    print(f"  {'control':>8} {'speed-up':>9} {'wall s':>7} {'bridge compute p50/p99 us':>27} {'in-process':>11}")
    lock = []
    for rate in (100.0, 250.0):
        s = _swarm("lockstep", rate, dur)
        comp = [b["compute_us"] for b in s["bridges"].values()]
        sc = load_scenario(PAPER, [f"controller.control_rate_hz={rate}"])
        ref = FixedStepSimulator(sc).run(dur).summary["realtime_factor"]
        row = {"control_rate_hz": rate, "simulated_s": dur, "realtime_factor": s["realtime_factor"], "wall_time_s": s["wall_time_s"],
               "bridge_compute_us_p50": max(c["p50"] for c in comp), "bridge_compute_us_p99": max(c["p99"] for c in comp),
               "in_process_realtime_factor": ref, "lost_setpoints": s["lockstep_lost_setpoints"]}  # fmt: skip
        lock.append(row)
        print(f"  {rate:>6.0f}Hz {row['realtime_factor']:>8.2f}x {row['wall_time_s']:>7.1f} "
              f"{row['bridge_compute_us_p50']:>12.0f} / {row['bridge_compute_us_p99']:<12.0f} {ref:>10.1f}x", flush=True)  # fmt: skip
    rdur = 4.0 if quick else 15.0
    print(f"\nrealtime swarm, {rdur:g} s: loop period and telemetry age at use (worst bridge)")
    rt = []
    for rate in (250.0, 500.0):
        s = _swarm("realtime", rate, rdur)
        nominal = 1000.0 / rate
        per = [b["loop_period_ms"] for b in s["bridges"].values()]
        jit = [b["loop_jitter_ms"] for b in s["bridges"].values()]
        age = [b["telemetry_age_ms"] for b in s["bridges"].values()]
        row = {"control_rate_hz": rate, "period_p50_ms": max(p["p50"] for p in per),
               "jitter_p99_ms": max(j["p99"] for j in jit), "jitter_max_ms": max(j["max"] for j in jit),
               "telemetry_age_p99_ms": max(a["p99"] for a in age), "telemetry_age_max_ms": max(a["max"] for a in age)}  # fmt: skip
        rt.append(row)
        print(f"  {rate:>5.0f} Hz: period p50 {row['period_p50_ms']:.3f} ms (nominal {nominal:.3f}), jitter |period - nominal| "
              f"p99 {row['jitter_p99_ms']:.3f} ms, max {row['jitter_max_ms']:.2f} ms; telemetry age at use p99 "
              f"{row['telemetry_age_p99_ms']:.2f} ms, max {row['telemetry_age_max_ms']:.2f} ms", flush=True)  # fmt: skip
    print(f"\nrealtime capacity at 250 Hz, {rdur:g} s per size: worst bridge's jitter p99 (limit 2 ms)")
    cap = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (5, 6, 7, 8, 10, 12, 15) if not quick else (5, 8):
            s = _swarm("realtime", 250.0, rdur, n_vehicle_config(n, Path(tmp) / f"n{n}.toml"), n)
            jit = [b["loop_jitter_ms"]["p99"] for b in s["bridges"].values() if b.get("loop_jitter_ms")]
            row = {"vehicles": n, "jitter_p99_ms": max(jit) if len(jit) == n else None,
                   "bridges_reporting": len(jit)}  # fmt: skip
            cap.append(row)
            print(f"  {n:>3} vehicles: jitter p99 {row['jitter_p99_ms'] if row['jitter_p99_ms'] is None else round(row['jitter_p99_ms'], 3)} ms"
                  f" ({len(jit)}/{n} bridges)", flush=True)  # fmt: skip
            if row["jitter_p99_ms"] is None or row["jitter_p99_ms"] > 2.0:
                break
    held = [r["vehicles"] for r in cap if r["jitter_p99_ms"] is not None and r["jitter_p99_ms"] <= 2.0]
    print(f"  holds {max(held) if held else 'fewer than 5'} vehicles at 250 Hz with jitter p99 <= 2 ms")
    targets = {
        "lockstep_100Hz_ge_10x": bool(lock[0]["realtime_factor"] >= 10.0),
        "lockstep_250Hz_ge_4x": bool(lock[1]["realtime_factor"] >= 4.0),
        "realtime_250Hz_jitter_p99_le_2ms": bool(rt[0]["jitter_p99_ms"] <= 2.0),
    }
    print("\ntargets: " + ", ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in targets.items()))
    write_json(json_path, {"suite": "swarm", "quick": quick, "machine": info, "lockstep": lock, "realtime": rt,
                           "capacity_250Hz": cap, "targets": targets})  # fmt: skip
    return 0
