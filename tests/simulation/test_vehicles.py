"""The realistic vehicles (configs/x500.toml, configs/small_quad.toml; docs/vehicles.md, D75-D77):
the demand peaks and their a-priori bounds (pure), the [limits] checks at load, the fields in the
in-process summary, and each config flown in lockstep over MAVLink (SITL + one bridge process per
vehicle on 127.0.0.1) against the in-process prediction."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from rdv_mav.bridge.guard import GuardStats
from rdv_mav.config import ConfigError
from rdv_mav.control.demand import DemandLimits, DemandPeaks, demand_bounds, demanded_tilt_rad, merge_reports
from rdv_mav.geometry import quat_to_rot
from rdv_mav.measurement import AbsoluteMeasurement
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator
from rdv_mav.simulation.fixed_step import vehicle_drag
from rdv_mav.simulation.swarm import SwarmController
from tests.sitl_harness import ROOT, free_port_block

X500 = ROOT / "configs" / "x500.toml"
SMALL = ROOT / "configs" / "small_quad.toml"
PAPER = ROOT / "configs" / "paper_table1.toml"
UP = (0.0, 0.0, -1.0)  # body "up" of a level vehicle (FRD)
LIM = DemandLimits((3.0, 3.0, 2.0), 0.1, 0.9, 30.0)


# --- pure: peaks, bounds, merge --------------------------------------------------------------------
def test_demanded_tilt_is_the_angle_between_T_d_and_up():
    assert demanded_tilt_rad((0.0, 0.0, -5.0), UP) == 0.0
    a = math.radians(30.0)
    assert math.isclose(demanded_tilt_rad((3.0 * math.sin(a), 0.0, -3.0 * math.cos(a)), UP), a, rel_tol=1e-12)
    assert math.isclose(demanded_tilt_rad((0.0, 0.0, 2.0), UP), math.pi)  # thrust pointing down
    assert demanded_tilt_rad((0.0, 0.0, 0.0), UP) == 0.0  # no direction: not a tilt


def test_peaks_track_the_largest_magnitude_per_axis_and_the_thrust_range():
    p = DemandPeaks()
    p.update((0.5, -2.5, 0.1), 0.6, (0.0, 0.0, -10.0), UP)
    p.update((-1.0, 1.0, -0.3), 0.4, (1.0, 0.0, -1.0), UP)  # 45 deg
    p.update((float("nan"), 0.0, 0.0), 5.0, (9.0, 0.0, 0.0), UP)  # non-finite: counted, not a peak
    r = p.report(LIM)
    assert r["samples"] == 2 and r["nonfinite"] == 1
    assert r["body_rate_radps"]["peak"] == [1.0, 2.5, 0.3]
    assert r["thrust_normalised"]["peak_min"] == 0.4 and r["thrust_normalised"]["peak_max"] == 0.6
    assert math.isclose(r["tilt_deg"]["peak"], 45.0)
    assert r["body_rate_radps"]["within"] is True and r["thrust_normalised"]["within"] is True
    assert r["tilt_deg"]["within"] is False and r["within_limits"] is False  # 45 > 30


def test_each_limit_can_be_violated_on_its_own():
    for rates, thrust, T_d, bad in [((0.0, 0.0, 2.5), 0.5, (0.0, 0.0, -1.0), "body_rate_radps"),
                                    ((0.0, 0.0, 0.0), 0.95, (0.0, 0.0, -1.0), "thrust_normalised"),
                                    ((0.0, 0.0, 0.0), 0.05, (0.0, 0.0, -1.0), "thrust_normalised")]:  # fmt: skip
        p = DemandPeaks()
        p.update(rates, thrust, T_d, UP)
        r = p.report(LIM)
        assert r[bad]["within"] is False and r["within_limits"] is False, bad
    p = DemandPeaks()
    p.update(None, 0.5, (0.0, 0.0, -1.0), UP)  # torque mode: no rate demand, nothing to hold it against
    r = p.report(LIM)
    assert r["body_rate_radps"]["peak"] is None and r["body_rate_radps"]["within"] is None and r["within_limits"] is True
    assert DemandPeaks().report(LIM)["within_limits"] is None  # no samples: no verdict


def test_a_priori_bounds_hold_for_any_state():
    """r = S (1 + 1/b) + a_0/b bounds |T_d - alpha w|: sample eq. 7 with random relative states."""
    S_each, b, alpha, T_max, a0 = 1.5, 1.1, 20.244, 33.74, 1.0
    bd = demand_bounds(3 * S_each, b, alpha, T_max, a0)
    r = 3 * S_each * (1 + 1 / b) + a0 / b
    assert math.isclose(bd.thrust_max, (alpha + r) / T_max) and math.isclose(bd.thrust_min, (alpha - r) / T_max)
    assert math.isclose(bd.tilt_max_deg, math.degrees(math.asin(r / alpha)))
    rng = np.random.default_rng(1)
    worst_tilt = worst_hi = 0.0
    for _ in range(2000):
        T = np.array([0.0, 0.0, -alpha])
        for _j in range(3):
            x, v = rng.normal(0, 20, 3), rng.normal(0, 10, 3)
            T += S_each * (x * math.tanh(np.linalg.norm(x)) / np.linalg.norm(x) + v * math.tanh(np.linalg.norm(v)) / np.linalg.norm(v) / b)
        z = rng.normal(0, 10, 3)
        T -= a0 * z * math.tanh(np.linalg.norm(z)) / np.linalg.norm(z) / b
        worst_tilt = max(worst_tilt, math.degrees(demanded_tilt_rad(tuple(T), UP)))
        worst_hi = max(worst_hi, np.linalg.norm(T) / T_max)
    assert worst_tilt <= bd.tilt_max_deg and worst_hi <= bd.thrust_max
    assert worst_tilt > 0.8 * bd.tilt_max_deg  # the bound is not vacuous for saturated errors


def test_merge_takes_the_group_worst():
    a, b = DemandPeaks(), DemandPeaks()
    a.update((1.0, 0.2, 0.0), 0.5, (0.0, 0.0, -1.0), UP)
    b.update((0.1, 2.0, 0.0), 0.7, (0.1, 0.0, -1.0), UP)
    b.update((0.1, 0.0, 0.0), 0.3, (0.0, 0.0, -1.0), UP)
    bd = demand_bounds(2.0, 1.1, 9.8, 19.6)
    m = merge_reports([a.report(LIM, bd), None, b.report(LIM, bd)])
    assert m["vehicles"] == 2 and m["samples"] == 3
    assert m["body_rate_radps"]["peak"] == [1.0, 2.0, 0.0]
    assert m["thrust_normalised"]["peak_min"] == 0.3 and m["thrust_normalised"]["peak_max"] == 0.7
    assert math.isclose(m["tilt_deg"]["peak"], math.degrees(math.atan(0.1)))
    assert m["tilt_deg"]["limit"] == 30.0 and m["within_limits"] is True
    assert merge_reports([None, {}]) is None


# --- config: [limits] and the drag ------------------------------------------------------------------
def test_limits_refuse_gains_that_can_demand_too_much():
    load_scenario(X500)
    load_scenario(SMALL)
    with pytest.raises(ConfigError, match=r"limits.max_tilt_deg = 25: vehicle 1's gains can demand a tilt of 28"):
        load_scenario(X500, ["limits.max_tilt_deg=25"])
    with pytest.raises(ConfigError, match=r"limits.thrust_max = 1.*vehicle 1's gains can demand thrust 0.0638..1.14"):
        load_scenario(X500, ["graph.weights=[3.0, 3.0, 3.0, 3.0, 3.0, 3.0]"])
    with pytest.raises(ConfigError, match=r"limits.thrust_max = 0.8.*vehicle 1's gains can demand thrust 0.3.*0.88"):
        load_scenario(X500, ["limits.thrust_max=0.8"])
    with pytest.raises(ConfigError, match=r"limits.max_tilt_dg \(from --set\): unknown key \(did you mean 'limits.max_tilt_deg'\?\)"):
        load_scenario(X500, ["limits.max_tilt_dg=30"])
    with pytest.raises(ConfigError, match=r"limits.max_rate_radps = \[1.0, 0.0, 1.0\].*must be > 0"):
        load_scenario(X500, ["limits.max_rate_radps=[1, 0, 1]"])
    x500 = load_scenario(X500)
    lim, bounds = x500.limits, x500.demand_bounds
    assert lim.max_rate_radps == (3.8397, 3.8397, 3.4907) and lim.max_tilt_deg == 45.0 and len(bounds) == 4
    assert load_scenario(PAPER).limits is None


def test_in_process_drag_is_the_sitl_drag():
    assert vehicle_drag(load_scenario(X500)) == (2.064, 2.064, 2.064)
    assert vehicle_drag(load_scenario(SMALL, ["sitl.thrust.drag_N_per_mps=[1, 2, 3]"])) == (1.0, 2.0, 3.0)
    assert vehicle_drag(load_scenario(PAPER)) is None
    with pytest.raises(ConfigError, match="sitl.thrust.drag_N_per_mps = -1"):
        vehicle_drag(load_scenario(SMALL, ["sitl.thrust.drag_N_per_mps=-1"]))


def test_guard_stats_record_demand_only_with_limits():
    assert GuardStats.for_scenario(load_scenario(PAPER), 1).demand is None
    st = GuardStats.for_scenario(load_scenario(SMALL), 2)
    assert st.demand is not None and st.demand_limits.max_tilt_deg == 45.0
    st.demand.update((0.1, 0.2, 0.0), 0.5, (0.0, 0.0, -9.8), UP)
    assert st.demand_report()["samples"] == 1 and st.demand_report()["tilt_deg"]["bound"] == pytest.approx(28.819, abs=1e-3)


# --- in-process: the fields on a short run, checked against the recorded states --------------------
def test_simulate_summary_demand_matches_the_trajectory():
    sc = load_scenario(X500)
    res = FixedStepSimulator(sc).run(duration_s=3.0)
    dm = res.summary["demand"]
    assert dm["vehicles"] == 4 and len(dm["per_vehicle"]) == 4 and dm["samples"] == 4 * 301
    # recompute tilt and thrust from the recorded states (every other tick, the same pre-step states)
    sw = SwarmController(sc)
    tilt = thr_hi = 0.0
    thr_lo = math.inf
    for k in range(len(res.t)):
        meas = [AbsoluteMeasurement(tuple(res.x[k, i]), tuple(res.v[k, i]), quat_to_rot(tuple(res.q[k, i])),
                                    tuple(res.omega[k, i]), 0.0, 0.0) for i in range(sc.n)]  # fmt: skip
        for i, o in enumerate(sw.evaluate(meas)):
            R = meas[i].R
            tilt = max(tilt, math.degrees(demanded_tilt_rad(o.T_d, (-R[6], -R[7], -R[8]))))
            thr_hi = max(thr_hi, o.u / sc.vehicle.max_thrust_N)
            thr_lo = min(thr_lo, o.u / sc.vehicle.max_thrust_N)
    assert tilt <= dm["tilt_deg"]["peak"] <= tilt * 1.01
    assert thr_hi <= dm["thrust_normalised"]["peak_max"] <= thr_hi * 1.001
    assert thr_lo * 0.999 <= dm["thrust_normalised"]["peak_min"] <= thr_lo
    assert dm["tilt_deg"]["peak"] <= dm["tilt_deg"]["bound"] and dm["within_limits"] is True
    assert max(dm["body_rate_radps"]["peak"]) > 0.1  # level start at rest: the law asks for a turn at once
    assert "demand" not in FixedStepSimulator(load_scenario(PAPER)).run(duration_s=0.1).summary  # opt-in


# --- end to end: each config in lockstep over MAVLink, against the in-process prediction -----------
def _swarm(cfg, out, duration: float, *sets: str) -> dict:
    n = load_scenario(cfg).n
    b, o, g = free_port_block(2 * n)
    ports = (f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
             f"bridge.neighbour_port_base={o + n}")  # fmt: skip
    args = [sys.executable, "-m", "rdv_mav", "swarm", str(cfg), "--clock", "lockstep", "--duration", str(duration),
            "--out", str(out), "--quiet", "--no-plots", *[a for s in (*ports, *sets) for a in ("--set", s)]]  # fmt: skip
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, f"rc {p.returncode}\n{p.stdout}\n{p.stderr[-4000:]}"
    return json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("cfg", [X500, SMALL], ids=["x500", "small_quad"])
def test_config_flies_within_limits_and_meets_when_simulate_says(cfg, tmp_path):
    duration = 30.0  # meets at 25.1 s (x500) / 22.3 s (small_quad) in-process
    sim = FixedStepSimulator(load_scenario(cfg)).run(duration_s=duration).summary
    t_sim = sim["time_to_rendezvous_s"]
    assert t_sim is not None and t_sim < duration - 3.0
    s = _swarm(cfg, tmp_path / "run", duration)
    assert s["deterministic"] is True and s["nan_detected"] is False
    assert s["time_to_rendezvous_s"] is not None, s.get("final_max_pairwise_distance_m")
    assert abs(s["time_to_rendezvous_s"] - t_sim) <= 0.05 * t_sim, (s["time_to_rendezvous_s"], t_sim)
    dm = s["demand"]  # the bridges' own records, merged: what was asked of each autopilot
    assert dm["vehicles"] == load_scenario(cfg).n and dm["within_limits"] is True
    lim = dm["body_rate_radps"]["limit"]
    assert all(p <= m for p, m in zip(dm["body_rate_radps"]["peak"], lim))
    assert 0.0 <= dm["thrust_normalised"]["peak_min"] and dm["thrust_normalised"]["peak_max"] <= 1.0
    assert dm["tilt_deg"]["peak"] <= dm["tilt_deg"]["bound"] <= dm["tilt_deg"]["limit"]
    assert all(b["guard"]["clipped"] == 0 and b["guard"]["nonfinite_replaced_by_hover"] == 0 for b in s["bridges"].values())
    # the prediction holds for the demand too: the same peaks to within 10 %
    sd = sim["demand"]
    assert dm["tilt_deg"]["peak"] == pytest.approx(sd["tilt_deg"]["peak"], rel=0.1)
    assert max(dm["body_rate_radps"]["peak"]) == pytest.approx(max(sd["body_rate_radps"]["peak"]), rel=0.1)


def test_the_batched_engine_refuses_a_vehicle_with_drag(tmp_path):
    """It has no drag term: a prediction without it would be wrong by a factor 2 (D76)."""
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "simulate", str(SMALL), "--engine", "batched", "--quiet",
                        "--out", str(tmp_path / "b")], cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 2 and "the batched engine models no drag; use --engine per-vehicle" in p.stderr
    study = tmp_path / "mc.toml"
    study.write_text(f'[montecarlo]\nscenario = "{SMALL}"\n')
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "montecarlo", str(study), "--trials", "1", "--quiet",
                        "--out", str(tmp_path / "mc")], cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 2 and "the batched engine models no drag" in p.stderr
