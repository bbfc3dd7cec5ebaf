"""The x500 mission end to end (issue 11 item 4, docs/vehicles.md "Missions"): configs/x500_mission.toml
in the bundled SITL (PX4 personality) and one bridge process per vehicle over MAVLink UDP on
127.0.0.1, lockstep, rate mode, every vehicle on the ground: take-off, agreed hand-over, formation
with the separation guard and a GNSS bias, anchor + drift removal, geofence, landing. Checked on
the SITL's ground truth, its summary, the bridges' summaries and tlogs (tools/mission_report.py),
never on wall-clock speed. ArduCopter and configs/small_quad_mission.toml: measured in
docs/vehicles.md with the same tool."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rdv_mav.scenarios.load import load_scenario
from tests.sitl_harness import ROOT, free_port_block
from tools.mission_report import report

MISSION = ROOT / "configs" / "x500_mission.toml"


def test_both_mission_configs_load_with_everything_on():
    for name in ("x500_mission", "small_quad_mission"):
        sc = load_scenario(ROOT / "configs" / f"{name}.toml")
        c, b = sc.controller, sc.raw["bridge"]
        assert c.output_mode == "rate" and c.anchor and c.drift_removal and sc.formation and sc.separation, name
        loss = b["offboard_loss"].get("action") or b.get("companion_loss", {}).get("action")  # D140
        assert b["phases"]["enabled"] and b["geofence"]["enabled"] and loss, name
        assert b["hover_estimate"] and b["hover_from_autopilot"] and sc.raw["sitl"]["start_on_ground"], name
        assert all(v.position_m[2] == 0.0 for v in sc.vehicles), name
        assert sc.raw["sitl"]["gnss_bias_m"] == 0.2 and sc.separation.min_distance_m > 2 * 0.2 + 0.2, name


@pytest.fixture(scope="module")
def x500_px4(tmp_path_factory):
    out = tmp_path_factory.mktemp("x500_mission") / "px4"
    n = 4
    b, o, g = free_port_block(2 * n + 2)
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + n}", f"bridge.phases.operator_port={o + 2 * n}"]  # fmt: skip
    # PX4 disarms ~55 s after the hand-over (run_s 30 + the landing): 60 s is enough and cheaper than 70
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(MISSION), "--clock", "lockstep", "--duration", "60",
           "--out", str(out), "--quiet", "--no-plots", *[a for s in sets for a in ("--set", s)]]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return report(out, MISSION)


def test_take_off_one_agreed_start_hand_over_together_land(x500_px4):
    r = x500_px4
    assert r["failures"] == [None] * 4
    want = ["health", "arm", "takeoff", "wait_start", "run", "land", "landed"]
    assert r["phases"] == [want] * 4, r["phases"]
    # take-off done to the configured height: at the release (the hand-over) every vehicle ~10 m up
    assert all(abs(a - r["takeoff_alt_m"]) < 0.5 for a in r["takeoff_alt_at_release_m"]), r["takeoff_alt_at_release_m"]
    assert len(r["start_s"]) == 1 and r["confirmed_masks"] == [15] * 4, (r["start_s"], r["confirmed_masks"])
    assert all(0.0 <= h - r["start_s"][0] < 0.1 for h in r["handover_s"]), r["handover_s"]
    assert len(r["first_control_ticks"]) == 1 and r["first_control_ticks"][0] is not None, r["first_control_ticks"]
    # run_s of control, no more: within two 10 ms ticks (the hand-over is seen on wall-paced telemetry)
    assert all(abs(t - 30.0) <= 0.02 for t in r["time_in_offboard_s"]), r["time_in_offboard_s"]
    assert r["setpoints_to_disarmed"] == 0
    # landed and disarmed at the end, softly
    assert r["final_armed"] == [False] * 4 and r["sitl_armed"] == [False] * 4 and r["crashed"] == [False] * 4
    assert all(abs(a) < 0.05 for a in r["final_alt_m"]), r["final_alt_m"]
    assert all(s is not None and s < 1.0 for s in r["touchdown_speed_mps"]), r["touchdown_speed_mps"]
    tl = r["timeline_boot_s"]
    assert tl["healthy"] <= tl["armed"] < tl["takeoff_done"] < tl["agreed_start"] <= tl["handover"]
    assert tl["handover"] < tl["formation_reached"] < tl["land_commanded"] < tl["disarmed"], tl


def test_formation_reached_separation_held_group_held_still(x500_px4):
    r = x500_px4
    # every vehicle within 0.3 m of its slot at the end of the run (the 0.2 m GNSS bias per vehicle:
    # the formation is formed in the reported positions), reached well before the land command
    assert all(e < 0.3 for e in r["formation_error_end_m"]), r["formation_error_end_m"]
    assert r["formation_reached_s"] is not None and r["formation_reached_s"] < 20.0, r["formation_reached_s"]
    # closest approach per pair on ground truth (while every vehicle is airborne) above the minimum distance
    assert len(r["closest_approach_m"]) == 6
    assert min(r["closest_approach_m"].values()) > r["min_distance_m"], r["closest_approach_m"]
    assert r["separation_infeasible_ticks"] == [0] * 4
    # the guard is on and filtered part of each approach (the closing vehicles), without ever being infeasible
    assert all(0 < t < 3000 for t in r["separation_active_ticks"]), r["separation_active_ticks"]
    # the anchor: the centroid at the target altitude and position, the group at rest
    lo, hi = r["centroid_alt_error_last10_m"]
    assert -0.5 < lo <= hi < 0.5, (lo, hi)
    assert all(abs(c) < 0.5 for c in r["centroid_xy_end_m"]), r["centroid_xy_end_m"]
    assert r["common_speed_last10_mps"] < 0.1, r["common_speed_last10_mps"]


def test_envelope_limits_and_fence_held(x500_px4):
    r = x500_px4
    assert r["geofence_breaches"] == [None] * 4 and r["sitl_fence_events"] == 0
    assert r["autopilot_params_not_confirmed"] == [{}] * 4  # GF_*, COM_OBL_RC_ACT, COM_OF_LOSS_T set and confirmed
    d = r["demand"]
    assert d["within_limits"] and d["nonfinite"] == 0, d
    assert d["tilt_deg"]["peak"] <= d["tilt_deg"]["bound"] <= d["tilt_deg"]["limit"], d["tilt_deg"]
    th = d["thrust_normalised"]
    assert th["limit"][0] <= th["peak_min"] <= th["peak_max"] <= th["limit"][1], th
    assert all(p <= lim for p, lim in zip(d["body_rate_radps"]["peak"], d["body_rate_radps"]["limit"])), d
    # the hover estimate found the true hover (0.592) from the advertised 0.60 it was seeded with
    assert r["hover_param"] == [pytest.approx(0.6)] * 4
    assert all(abs(h - 0.592) < 0.005 for h in r["hover_estimate"]), r["hover_estimate"]


def test_the_anchor_target_is_the_formations_centroid_and_the_limits_count_the_anchor():
    """D73, pure: with a formation each vehicle's virtual leader sits at its slot around the target,
    and the a-priori tilt/thrust bounds and the guard's turn acceleration include a_L."""
    from rdv_mav.config.controller import build_anchor

    sc = load_scenario(MISSION)
    offs = [v.formation_offset_m for v in sc.vehicles]
    mean = [sum(d[k] for d in offs) / len(offs) for k in range(3)]
    for i in range(sc.n):
        want = [sc.controller.anchor_target_ned_m[k] + offs[i][k] - mean[k] for k in range(3)]
        assert build_anchor(sc, i).target_ned_m == pytest.approx(want), i
    bounds = sc.demand_bounds
    # Σ_j a_ij = 1.5, a_L = 1.5, a_0 = 0.5, b = 1.1: r = 3 (1 + 1/1.1) + 0.5/1.1 = 6.18 N on m g = 20.24 N
    assert all(b.tilt_max_deg == pytest.approx(17.78, abs=0.01) for b in bounds), bounds
    assert sc.separation.turn_accel_mps2 == pytest.approx(3.15, abs=0.01)
