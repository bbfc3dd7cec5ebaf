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
import sys
import tempfile
from pathlib import Path

from rdv_mav.bench.core import PAPER, machine_info
from rdv_mav.config import load_scenario
from rdv_mav.simulation import FixedStepSimulator


def _ports() -> list[str]:
    base = random.Random().randrange(30000, 50000)
    return [f"sitl.bind_port_base={base}", f"sitl.offboard_port_base={base + 20}", f"sitl.gcs_port={base + 40}",
            f"bridge.neighbour_port_base={base + 60}"]  # fmt: skip


def _swarm(clock: str, rate: float, duration: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        sets = [*_ports(), f"controller.control_rate_hz={rate}"]
        if 1000.0 % rate:
            raise ValueError(rate)
        cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(PAPER), "--clock", clock, "--duration", str(duration),
               "--out", str(out), *[a for s in sets for a in ("--set", s)]]  # fmt: skip
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if p.returncode != 0:
            raise RuntimeError(f"swarm failed: {p.stderr[-2000:]}")
        return json.loads((out / "summary.json").read_text())


def run_swarm_suite(json_path: str | None = None, quick: bool = False) -> int:
    info = machine_info()
    print(f"machine: {info['cpu']} ({info['cores']} cores), Python {info['python']}, load {info['loadavg_1min']:.2f}"
          + ("   [--quick: not for reporting]" if quick else ""))  # fmt: skip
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
    targets = {
        "lockstep_100Hz_ge_10x": bool(lock[0]["realtime_factor"] >= 10.0),
        "lockstep_250Hz_ge_4x": bool(lock[1]["realtime_factor"] >= 4.0),
        "realtime_250Hz_jitter_p99_le_2ms": bool(rt[0]["jitter_p99_ms"] <= 2.0),
    }
    print("\ntargets: " + ", ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in targets.items()))
    if json_path:
        Path(json_path).write_text(json.dumps({"suite": "swarm", "quick": quick, "machine": info, "lockstep": lock,
                                               "realtime": rt, "targets": targets}, indent=2) + "\n")  # fmt: skip
        print(f"wrote {json_path}")
    return 0
