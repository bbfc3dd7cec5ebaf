"""The measured figures of a mission run (configs/x500_mission.toml, configs/small_quad_mission.toml;
docs/vehicles.md "Missions"), from a `rdv-mav swarm` folder: the SITL's ground truth, its summary and
the bridges' summaries and tlogs. Used by tests/swarm/test_missions.py and to write the docs' numbers:

    .venv/bin/python tools/mission_report.py RUN_FOLDER CONFIG

Lockstep runs only (``--clock lockstep``). Times: ``*_boot_s`` on the SITL's clock since boot (the bridges' shared clock before the release, as
in the phase timeline); ``*_s`` after that on ground truth's clock (0 = the release = the hand-over).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from rdv_mav.mavlink.tlog import setpoints_and_armed
from rdv_mav.scenarios.load import load_scenario

FORMATION_TOLERANCE_M = 0.5  # "reached": every vehicle this close to its slot (relative GNSS bias up to 2 x 0.2 m)


def _ground_truth(path: Path) -> tuple[list[float], dict[int, list[dict]]]:
    rows = path.read_text().splitlines()
    head = rows[0].split(",")
    by_t: dict[float, dict[int, dict]] = {}
    for r in rows[1:]:
        f = dict(zip(head, r.split(",")))
        t = float(f["t_s"])
        by_t.setdefault(t, {})[int(f["vehicle"])] = {
            "p": (float(f["x_m"]), float(f["y_m"]), float(f["z_m"])),
            "v": (float(f["vx_mps"]), float(f["vy_mps"]), float(f["vz_mps"])),
            "armed": f["armed"] == "1",
            "mode": f["mode"],
        }
    times = sorted(by_t)
    n = max(len(v) for v in by_t.values())
    times = [t for t in times if len(by_t[t]) == n]
    return times, {t: by_t[t] for t in times}  # type: ignore[return-value]


def _phase_time(fp: dict, phase: str) -> float | None:
    return next((p["t_s"] for p in fp["timeline"] if p["phase"] == phase), None)


def report(out: Path, config: Path) -> dict:
    sc = load_scenario(config)
    n = sc.n
    ph = sc.raw["bridge"]["phases"]
    run_s = float(ph["run_s"])
    takeoff_alt = float(ph["takeoff_alt_m"])
    target = sc.controller.anchor_target_ned_m
    offs = [v.formation_offset_m for v in sc.vehicles]
    dmean = [sum(d[k] for d in offs) / n for k in range(3)]
    slot = [[d[k] - dmean[k] for k in range(3)] for d in offs]
    sitl = json.loads((out / "sitl" / "summary.json").read_text())
    swarm = json.loads((out / "summary.json").read_text())
    if swarm.get("clock") != "lockstep":  # realtime: ground truth from boot, the phases on Unix time
        raise SystemExit(f"{out}: a lockstep run is needed (clock {swarm.get('clock')!r}): the windows are "
                         "counted from the release, ground truth's t = 0")
    bridges = [json.loads((out / f"bridge{i}" / "summary.json").read_text()) for i in range(1, n + 1)]
    times, gt = _ground_truth(out / "sitl" / "ground_truth.csv")

    def centroid(t: float, key: str) -> list[float]:
        return [sum(gt[t][i][key][k] for i in range(1, n + 1)) / n for k in range(3)]

    def formation_errors(t: float) -> list[float]:
        c = centroid(t, "p")
        return [math.dist([gt[t][i]["p"][k] - c[k] for k in range(3)], slot[i - 1]) for i in range(1, n + 1)]

    run = [t for t in times if t < run_s]  # the controller's time (land is commanded at run_s)
    last10 = [t for t in run if t >= run_s - 10.0]
    end = run[-1]
    errs = {t: formation_errors(t) for t in run}
    reached = None
    for t in reversed(run):
        if max(errs[t]) >= FORMATION_TOLERANCE_M:
            break
        reached = t
    airborne = [t for t in times if all(gt[t][i]["p"][2] < -0.5 for i in range(1, n + 1))]
    closest = {}
    for a in range(1, n + 1):
        for b in range(a + 1, n + 1):
            closest[f"{a}-{b}"] = min(math.dist(gt[t][a]["p"], gt[t][b]["p"]) for t in airborne)
    speeds = [math.hypot(*centroid(t, "v")) for t in last10]
    alt_err = [centroid(t, "p")[2] - target[2] for t in last10]
    final = gt[times[-1]]

    first_ticks, disarmed_setpoints, fp = set(), 0, []
    for i, s in enumerate(bridges):
        sent = setpoints_and_armed(out / f"bridge{i + 1}" / "bridge.tlog", sitl["vehicles"][i]["system_id"])
        disarmed_setpoints += sum(not armed for _, armed in sent)
        control = sorted({t for t, _ in sent if t > 0})
        first_ticks.add(control[0] if control else None)
        fp.append(s["flight_phases"])
    v1 = sitl["vehicles"][0]
    return {
        "autopilot": bridges[0]["autopilot"],
        "phases": [[p["phase"] for p in f["timeline"]] for f in fp],
        "failures": [f["failure"] for f in fp],
        "timeline_boot_s": {  # vehicle 1's
            "healthy": _phase_time(fp[0], "mode") or _phase_time(fp[0], "arm"),
            "armed": next((e["t_s"] for e in v1["arming_events"] if e["armed"]), None),
            "takeoff_done": _phase_time(fp[0], "wait_start"),
            "agreed_start": fp[0]["start_s"],
            "handover": fp[0]["handover_s"],
            "release": sitl["release_time_s"],
            "formation_reached": None if reached is None else round(sitl["release_time_s"] + reached, 3),
            "land_commanded": _phase_time(fp[0], "land"),
            "disarmed": next((e["t_s"] for e in v1["arming_events"] if not e["armed"]), None),
        },
        "landed_boot_s": [_phase_time(f, "landed") for f in fp],
        "start_s": sorted({f["start_s"] for f in fp}),
        "handover_s": [f["handover_s"] for f in fp],
        "confirmed_masks": [f["confirmed_mask"] for f in fp],
        "first_control_ticks": sorted(first_ticks, key=lambda x: (x is None, x)),
        "takeoff_alt_at_release_m": [round(-gt[times[0]][i]["p"][2], 3) for i in range(1, n + 1)],
        "takeoff_alt_m": takeoff_alt,
        "formation_reached_s": reached,
        "formation_error_end_m": [round(e, 3) for e in errs[end]],
        "formation_side_end_m": round(math.dist(gt[end][1]["p"], gt[end][2]["p"]), 3),
        "closest_approach_m": {k: round(v, 3) for k, v in closest.items()},
        "min_distance_m": sc.separation.min_distance_m if sc.separation else None,
        "separation_active_ticks": [s["counters"].get("separation_active_ticks") for s in bridges],
        "separation_infeasible_ticks": [s["counters"].get("separation_infeasible_ticks") for s in bridges],
        "centroid_alt_error_last10_m": [round(min(alt_err), 3), round(max(alt_err), 3)],
        "centroid_xy_end_m": [round(c, 3) for c in centroid(end, "p")[:2]],
        "common_speed_last10_mps": round(sum(speeds) / len(speeds), 4),
        "common_speed_end_mps": round(speeds[-1], 4),
        "final_armed": [final[i]["armed"] for i in range(1, n + 1)],
        "final_alt_m": [round(-final[i]["p"][2], 3) for i in range(1, n + 1)],
        "sitl_armed": [v["armed"] for v in sitl["vehicles"]],
        "crashed": [v["crashed"] for v in sitl["vehicles"]],
        "touchdown_speed_mps": [round(v["touchdowns"][-1]["speed_mps"], 3) if v["touchdowns"] else None
                                for v in sitl["vehicles"]],  # fmt: skip
        "setpoints_to_disarmed": disarmed_setpoints,
        "geofence_breaches": [s["geofence"]["breach"] for s in bridges],
        "sitl_fence_events": sum(len(v.get("fence_events", [])) for v in sitl["vehicles"]),
        "autopilot_params_not_confirmed": [s["autopilot_params"]["not_confirmed"] for s in bridges],
        "hover_estimate": [round(s["hover_estimate"]["hover"], 4) for s in bridges],
        "hover_param": [s["hover_param"]["value"] for s in bridges],
        "time_in_offboard_s": [s["time_in_offboard_s"] for s in bridges],
        "demand": swarm["demand"],
        "wall_time_s": swarm["wall_time_s"],
    }


if __name__ == "__main__":
    print(json.dumps(report(Path(sys.argv[1]), Path(sys.argv[2])), indent=1))
