"""``rdv-mav bench --suite sensing``: what relative sensing costs (issue 20, docs/sensing.md).

* Per control tick, one vehicle with two neighbours (the paper scenario's vehicle 3), on a recorded
  trajectory of the paper scenario: the shared frame's input (absolute states differenced,
  :func:`rdv_mav.measurement.absolute.build_local_input`) plus the controller, against the relative
  mode's (gyro and thrusts into the estimator, one observation per neighbour per tick, the estimates
  carried to the control instant, :func:`rdv_mav.measurement.relative.build_relative_input`) plus the
  same controller, alternating in the same run; per-tick wall time, median and p99. Pose-only ``ideal``
  observations with noise and 48 ms latency at 250 Hz (a track updated every tick) and at 30 Hz (a
  camera's rate: between frames the prediction continues, D225), and the exact every-tick case.
* The lockstep MAVLink swarm (``rdv-mav swarm --clock lockstep --no-disturbances``) in relative mode
  beside the shared frame, alternating, whole run: simulated seconds per wall second and their ratio.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rdv_mav.bench.core import PAPER, machine_info, machine_line, write_json
from rdv_mav.bench.swarm import _ports
from rdv_mav.config.controller import build_controller
from rdv_mav.geometry import quat_to_rot
from rdv_mav.measurement import AbsoluteMeasurement
from rdv_mav.measurement.absolute import build_local_input
from rdv_mav.measurement.relative import build_relative_input, up_from_attitude
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.sensing import IdealSensorArray, IdealSensorParams, RelativeEstimator, TruthState
from rdv_mav.simulation import FixedStepSimulator

REALISTIC = IdealSensorParams(rate_hz=250.0, latency_s=0.048, position_std_m=0.05, attitude_std_rad=0.01)
CAMERA_RATE = IdealSensorParams(rate_hz=30.0, latency_s=0.048, position_std_m=0.05, attitude_std_rad=0.01)
EXACT = IdealSensorParams(twist=True)


def _trajectory(seconds: float):
    sc = load_scenario(PAPER, ["simulation.trajectory_rate_hz=250"])
    res = FixedStepSimulator(sc, disturbances=False).run(seconds)
    return sc, res


def tick_times(seconds: float, sensor: IdealSensorParams) -> dict:
    """Per-tick wall time (µs) of vehicle 3's input + controller, shared frame and relative, alternating."""
    sc, res = _trajectory(seconds)
    i, nb = 2, [1, 3]  # vehicle 3 and its neighbours 2, 4 (0-based)
    ctrl_s, ctrl_r = build_controller(sc, i), build_controller(sc, i)
    sensors = IdealSensorArray(sensor, [[] if k != i else nb for k in range(sc.n)], sc.controller.period_s, seed=1)
    est = RelativeEstimator([j + 1 for j in nb], sc.sensing.estimator)
    shared_us, rel_us = [], []
    u_prev = [0.0] * sc.n
    ns = time.perf_counter_ns
    for k, t in enumerate(res.t):
        t = float(t)
        truth = [TruthState(tuple(res.x[k, j]), tuple(res.v[k, j]), quat_to_rot(tuple(res.q[k, j])),
                            tuple(res.omega[k, j])) for j in range(sc.n)]  # fmt: skip
        meas = [AbsoluteMeasurement(s.position_m, s.velocity_mps, s.R, s.omega_body, u_prev[j], 0.0)
                for j, s in enumerate(truth)]  # fmt: skip
        sensors.sample(t, truth)  # the sensor is the SITL's, not the bridge's: outside the timed part
        obs = sensors.delivered(i, t)
        t0 = ns()
        ctrl_s.compute(build_local_input(i, meas, nb))
        t1 = ns()
        m = meas[i]
        est.gyro(t, m.omega_body)
        if k:
            est.own_thrust(float(res.t[k - 1]), u_prev[i])
            for j in nb:
                est.neighbour_thrust(j + 1, float(res.t[k - 1]), u_prev[j])
        for o in obs:
            est.observe(o)
        inp, _ = build_relative_input(up_from_attitude(m.R), m.omega_body, [j + 1 for j in nb], est.estimates(t),
                                      [(u_prev[j], 0.0) for j in nb], 0.1, 0.5)  # fmt: skip
        ctrl_r.compute(inp)
        t2 = ns()
        shared_us.append((t1 - t0) / 1e3)
        rel_us.append((t2 - t1) / 1e3)
        u_prev = [float(x) for x in res.u[k]]  # the recorded flight's thrusts (both inputs see the same)
    return {"ticks": len(res.t), "shared_frame_us": _stats(shared_us), "relative_us": _stats(rel_us)}


def _stats(xs: list[float]) -> dict:
    s = sorted(xs)
    return {"median": statistics.median(s), "p99": s[min(len(s) - 1, int(0.99 * len(s)))]}


def swarm_speed(duration_s: float, relative: bool) -> dict:
    """One lockstep swarm run, whole run timed; relative mode with exact ideal sensors (twist) if asked."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        sets = [*_ports(5), *(["sensing.mode=relative", "sensing.ideal.twist=true"] if relative else [])]
        cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(PAPER), "--clock", "lockstep", "--no-disturbances",
               "--quiet", "--duration", str(duration_s), "--out", str(out), *[a for s in sets for a in ("--set", s)]]  # fmt: skip
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=7200)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise RuntimeError(f"swarm failed: {p.stderr[-2000:]}")
        s = json.loads((out / "summary.json").read_text())
    return {"relative": relative, "whole_run_wall_s": wall, "whole_run_speedup": duration_s / wall,
            "lockstep_speedup": s["realtime_factor"], "loadavg_1min_before": load}  # fmt: skip


def run_sensing_suite(json_path: str | None = None, quick: bool = False) -> int:
    info = machine_info()
    print(machine_line(info, quick))
    ticks = {}
    print("\nper tick, vehicle 3 (2 neighbours), input + controller, µs (median / p99)")
    for name, sensor in (("250 Hz, 48 ms", REALISTIC), ("30 Hz, 48 ms", CAMERA_RATE), ("exact", EXACT)):
        r = ticks[name] = tick_times(2.0 if quick else 20.0, sensor)
        sh, re = r["shared_frame_us"], r["relative_us"]
        print(f"  {name:>13}: shared frame {sh['median']:7.1f} / {sh['p99']:7.1f}   relative {re['median']:7.1f} / "
              f"{re['p99']:7.1f}   ({r['ticks']} ticks)")  # fmt: skip
    dur = 10.0 if quick else 60.0
    rounds = 1 if quick else 2
    runs = []
    print(f"\nlockstep swarm, paper scenario without disturbances, {dur:g} s, whole run, alternating")
    for _ in range(rounds):
        for relative in (False, True):
            r = swarm_speed(dur, relative)
            runs.append(r)
            print(f"  {'relative' if relative else 'shared frame':>12}: whole run {r['whole_run_speedup']:.2f}x, "
                  f"lockstep {r['lockstep_speedup']:.2f}x (load {r['loadavg_1min_before']:.2f})")  # fmt: skip
    sh = statistics.median(r["lockstep_speedup"] for r in runs if not r["relative"])
    re = statistics.median(r["lockstep_speedup"] for r in runs if r["relative"])
    wsh = statistics.median(r["whole_run_speedup"] for r in runs if not r["relative"])
    wre = statistics.median(r["whole_run_speedup"] for r in runs if r["relative"])
    print(f"  relative / shared frame: lockstep {re / sh:.2f}, whole run {wre / wsh:.2f} (target >= 0.8)")
    write_json(json_path, {"suite": "sensing", "quick": quick, "machine": info, "per_tick": ticks, "swarm": runs,
                           "lockstep_ratio": re / sh, "whole_run_ratio": wre / wsh})  # fmt: skip
    return 0
