"""The bounded envelope measured in flight (issue 11, item 1; docs/envelope.md).

The autopilot advertises hover 0.5 (MPC_THR_HOVER) and every vehicle's true hover is
0.5 (1 ± 0.07), with drag (the bundled SITL's ``[sitl.thrust]``, D44). With the envelope on
(the ABSOLUTE anchor, drift removal, the bridge's hover estimate seeded from MPC_THR_HOVER), rate
mode over MAVLink in lockstep, scored on the SITL's ground truth (``sitl/ground_truth.csv``):

* the centroid's altitude stays within ``±1 m`` of the target after the settling time,
* every vehicle's altitude within ``±2 m``,
* the common speed ``‖mean_i v_i‖`` averaged over the last 10 s is below 0.1 m/s,

for 3 and 5 vehicles, and in-process (``rdv-mav simulate``'s simulator with the same thrust error
as a per-vehicle thrust scale 0.5 / h_true; no hover estimate there: the anchor alone holds it).
Writes a JSON results file and a Markdown summary beside it:

    nice -n 10 .venv/bin/python tools/envelope_study.py --out docs/results/envelope.json

``--quick`` runs one short case of each kind (a smoke run, not the evidence).
"""

from __future__ import annotations

import argparse
import copy
import csv
import datetime as _dt
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdv_mav.config.scenario import parse_scenario, read_toml_file  # noqa: E402
from rdv_mav.scenarios.toml_out import dumps as toml_dumps  # noqa: E402

CONFIG = ROOT / "configs" / "envelope_three.toml"
ADVERTISED = 0.5
ERR = 0.07
SETTLE_S = 30.0  # the stated settling time: the bounds hold from here on
CENTROID_BOUND_M = 1.0
VEHICLE_BOUND_M = 2.0
SPEED_BOUND_MPS = 0.1
LAST_S = 10.0
HI, LO = ADVERTISED * (1 + ERR), ADVERTISED * (1 - ERR)
# true hover per vehicle: mixed signs, and every vehicle on the same side (the centroid's worst case)
CASES = {3: {"mixed": [HI, LO, HI], "all_high": [HI] * 3, "all_low": [LO] * 3},
         5: {"mixed": [HI, LO, HI, LO, HI], "all_high": [HI] * 5, "all_low": [LO] * 5}}  # fmt: skip
FIVE_EXTRA = [{"name": "uav4", "position_m": [3.0, 8.0, -22.0]}, {"name": "uav5", "position_m": [3.0, -8.0, -18.0]}]


def scenario_raw(n: int, hover_true: list[float], duration_s: float, envelope: bool = True) -> dict:
    """envelope_three.toml for ``n`` (3 or 5) vehicles with these true hovers; ``envelope`` False:
    the pure law (no anchor, no drift removal, no hover estimate, no geofence)."""
    raw = read_toml_file(CONFIG)
    raw = copy.deepcopy(raw)
    if n == 5:
        for extra in FIVE_EXTRA:
            v = copy.deepcopy(raw["vehicles"][0])
            v.update(extra)
            raw["vehicles"].append(v)
        raw["graph"] = {"edges": [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1]]}  # a ring: the gain margin stays
        raw["bridge"]["peer_hosts"] = ["127.0.0.1"] * 5
    elif n != 3:
        raise ValueError("3 or 5 vehicles")
    raw["sitl"]["thrust"]["hover_true"] = list(hover_true)
    raw["simulation"]["duration_s"] = duration_s
    if not envelope:
        raw["controller"]["anchor"]["enabled"] = False
        raw["controller"]["drift_removal"]["enabled"] = False
        raw["bridge"]["hover_estimate"] = False
        raw["bridge"]["hover_from_autopilot"] = False
        raw["bridge"]["geofence"]["enabled"] = False
    return raw


def target_altitude(raw: dict) -> float:
    return -float(raw["controller"]["anchor"]["target_ned_m"][2])


def score(t: np.ndarray, z: np.ndarray, v: np.ndarray, target_alt_m: float, settle_s: float = SETTLE_S) -> dict:
    """``t`` (K,), ``z`` (K, N) NED down, ``v`` (K, N, 3): the envelope figures (module docstring)."""
    alt = -z
    c_err = np.abs(alt.mean(axis=1) - target_alt_m)
    v_err = np.abs(alt - target_alt_m).max(axis=1)
    speed = np.linalg.norm(v.mean(axis=1), axis=1)
    after = t >= t[0] + settle_s
    last = t >= t[-1] - LAST_S
    ok = (c_err <= CENTROID_BOUND_M) & (v_err <= VEHICLE_BOUND_M)
    # measured settling: from the first sample after which both bounds hold to the end
    bad = np.flatnonzero(~ok)
    settled_at = float(t[0]) if bad.size == 0 else (float(t[bad[-1] + 1]) if bad[-1] + 1 < len(t) else None)
    out = {
        "t_final_s": float(t[-1] - t[0]),
        "target_altitude_m": target_alt_m,
        "settle_s": settle_s,
        "centroid_alt_err_max_after_settle_m": float(c_err[after].max()) if after.any() else None,
        "vehicle_alt_err_max_after_settle_m": float(v_err[after].max()) if after.any() else None,
        "common_speed_mean_last10s_mps": float(speed[last].mean()),
        "centroid_alt_final_m": float(alt[-1].mean()),
        "measured_settling_time_s": None if settled_at is None else settled_at - float(t[0]),
    }
    out["pass"] = bool(after.any() and out["centroid_alt_err_max_after_settle_m"] <= CENTROID_BOUND_M
                       and out["vehicle_alt_err_max_after_settle_m"] <= VEHICLE_BOUND_M
                       and out["common_speed_mean_last10s_mps"] < SPEED_BOUND_MPS)  # fmt: skip
    return out


def ground_truth(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, z, v)`` from the SITL's ground_truth.csv, released rows only, t from the release."""
    rows: dict[float, dict[int, tuple[float, float, float, float]]] = {}
    with path.open() as f:
        for r in csv.DictReader(f):
            if r["released"] != "1":
                continue
            rows.setdefault(float(r["t_s"]), {})[int(r["vehicle"])] = (
                float(r["z_m"]), float(r["vx_mps"]), float(r["vy_mps"]), float(r["vz_mps"]))  # fmt: skip
    n = max(len(d) for d in rows.values())
    ts = sorted(t for t, d in rows.items() if len(d) == n)
    z = np.array([[rows[t][i][0] for i in sorted(rows[t])] for t in ts])
    v = np.array([[rows[t][i][1:] for i in sorted(rows[t])] for t in ts])
    t = np.asarray(ts)
    return t - t[0], z, v


def run_swarm(raw: dict, out: Path, duration_s: float, ports: tuple[int, int, int] | None = None,
              extra: tuple[str, ...] = ()) -> dict:
    """The scenario over MAVLink in lockstep (``rdv-mav swarm``); returns its summary."""
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / "scenario.toml"
    cfg.write_text(toml_dumps(raw))
    n = len(raw["vehicles"])
    if ports is None:
        from tests.sitl_harness import free_port_block  # the suite's free-port finder

        ports = free_port_block(2 * n)  # the neighbour ports sit above the offboard ones
    b, o, g = ports
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + n}"]  # fmt: skip
    args = [sys.executable, "-m", "rdv_mav", "swarm", str(cfg), "--clock", "lockstep", "--duration", str(duration_s),
            "--out", str(out / "run"), "--force", "--quiet", *[a for s in sets for a in ("--set", s)], *extra]  # fmt: skip
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=3600)
    if p.returncode != 0:
        raise RuntimeError(f"swarm rc {p.returncode}: {p.stderr[-3000:]}")
    return json.loads((out / "run" / "summary.json").read_text())


def mavlink_case(n: int, name: str, hover_true: list[float], duration_s: float, work: Path, envelope: bool = True) -> dict:
    raw = scenario_raw(n, hover_true, duration_s, envelope)
    t0 = time.perf_counter()
    summ = run_swarm(raw, work / f"n{n}-{name}", duration_s)
    wall = time.perf_counter() - t0
    t, z, v = ground_truth(work / f"n{n}-{name}" / "run" / "sitl" / "ground_truth.csv")
    rec = {"where": "mavlink-lockstep", "n": n, "case": name, "hover_true": hover_true, "wall_s": wall,
           "time_to_rendezvous_s": summ.get("time_to_rendezvous_s"), **score(t, z, v, target_altitude(raw))}  # fmt: skip
    bridges = []
    for k in range(1, n + 1):
        b = json.loads((work / f"n{n}-{name}" / "run" / f"bridge{k}" / "summary.json").read_text())
        bridges.append({"hover_estimate": (b.get("hover_estimate") or {}).get("hover"),
                        "hover_param": (b.get("hover_param") or {}).get("value"),
                        "geofence_breach": (b.get("geofence") or {}).get("breach"),
                        "params_not_confirmed": b["autopilot_params"]["not_confirmed"]})  # fmt: skip
    rec["bridges"] = bridges
    return rec


def inprocess_case(n: int, name: str, hover_true: list[float], duration_s: float) -> dict:
    from rdv_mav.simulation import FixedStepSimulator

    raw = scenario_raw(n, hover_true, duration_s)
    sc = parse_scenario(raw, str(CONFIG), mavlink=False)
    t0 = time.perf_counter()
    res = FixedStepSimulator(sc, thrust_scale=[ADVERTISED / h for h in hover_true]).run()
    wall = time.perf_counter() - t0
    return {"where": "in-process", "n": n, "case": name, "hover_true": hover_true, "wall_s": wall,
            "time_to_rendezvous_s": res.summary.get("time_to_rendezvous_s"),
            **score(res.t, res.x[:, :, 2], res.v, target_altitude(raw))}  # fmt: skip


def markdown(doc: dict) -> str:
    lines = [
        "# The bounded envelope measured in flight (issue 11, item 1)", "",
        f"Generated by `{doc['command']}`, started {doc['date']} ({doc['machine']}, shared with other work; load "
        f"average at start {doc['load_at_start']}, at the end {doc.get('load_at_end', '?')}; wall time per run in the "
        "JSON).", "",
        f"Advertised hover {ADVERTISED} (MPC_THR_HOVER), true hover 0.5 (1 ± {ERR}) per vehicle, drag 3.6 N/(m/s), "
        "configs/envelope_three.toml (5 vehicles: two more, ring graph). Over MAVLink: rate mode, lockstep, bundled "
        "SITL (PX4 personality), scored on `sitl/ground_truth.csv`. In-process: the same thrust error as a thrust "
        "scale, no hover estimate (the anchor alone). Bounds after the stated settling time "
        f"{SETTLE_S:g} s: centroid altitude ±{CENTROID_BOUND_M:g} m, each vehicle ±{VEHICLE_BOUND_M:g} m, common "
        f"speed over the last {LAST_S:g} s < {SPEED_BOUND_MPS} m/s.", "",
        "| where | n | true hover | centroid err max (m) | vehicle err max (m) | common speed last 10 s (m/s) | "
        "measured settling (s) | pass |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["results"]:
        ms = r["measured_settling_time_s"]
        lines.append(f"| {r['where']} | {r['n']} | {r['case']} {', '.join(f'{h:.3f}' for h in r['hover_true'])} | "
                     f"{r['centroid_alt_err_max_after_settle_m']:.3f} | {r['vehicle_alt_err_max_after_settle_m']:.3f} | "
                     f"{r['common_speed_mean_last10s_mps']:.1e} | {'-' if ms is None else f'{ms:.1f}'} | "
                     f"{'yes' if r['pass'] else 'NO'} |")  # fmt: skip
    est = [abs(b["hover_estimate"] / h - 1.0) for r in doc["results"] if r["where"] != "in-process"
           for b, h in zip(r["bridges"], r["hover_true"]) if b["hover_estimate"] is not None]  # fmt: skip
    if est:
        lines += ["", f"Over MAVLink every bridge read MPC_THR_HOVER = 0.5 as its seed; its final hover estimate was "
                  f"within {100 * max(est):.1e} % of the vehicle's true hover (worst of {len(est)} bridges)."]  # fmt: skip
    slow = [r for r in doc["results"] if r["where"] == "in-process" and not r["pass"]]
    if slow:
        ms = [r["measured_settling_time_s"] for r in slow if r["measured_settling_time_s"] is not None]
        over = [r for r in doc["results"] if r["where"] != "in-process"]
        lines += ["", "In-process there is no hover estimate: the anchor alone removes the thrust error, and "
                  "the drag that `simulate` applies (D76) slows the approach, so "
                  f"{len(slow)} of the in-process cases settle after the stated time"
                  + (f" ({min(ms):.1f}-{max(ms):.1f} s)" if ms else "")
                  + "; tests/control/test_envelope.py checks the in-process bounds from 80 s of a 110 s run."
                  + (" Over MAVLink, with the hover estimate, every case passes." if over and all(r["pass"] for r in over)
                     else "")]  # fmt: skip
    for r in doc.get("pure_law", []):
        lines += ["", f"Pure law (envelope off), {r['n']} vehicles, true hover "
                  f"{', '.join(f'{h:.3f}' for h in r['hover_true'])}: centroid at "
                  f"{r['centroid_alt_final_m']:.2f} m after {r['t_final_s']:.0f} s (target {r['target_altitude_m']:g} m), "
                  f"common speed {r['common_speed_mean_last10s_mps']:.3f} m/s."]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "envelope.json")
    ap.add_argument("--duration", type=float, default=90.0, help="simulated seconds per run")
    ap.add_argument("--quick", action="store_true", help="one short case of each kind (smoke, not evidence)")
    ap.add_argument("--work", type=Path, default=None, help="keep the run folders here (default: a temp folder)")
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="envelope-study-"))
    started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load0 = " ".join(f"{x:.1f}" for x in os.getloadavg())
    dur = 45.0 if args.quick else args.duration
    results, pure = [], []
    sizes = (3,) if args.quick else (3, 5)
    for n in sizes:
        for name, hov in CASES[n].items():
            if args.quick and name != "mixed":
                continue
            results.append(inprocess_case(n, name, hov, dur))
            print(json.dumps(results[-1]), flush=True)
            results.append(mavlink_case(n, name, hov, dur, work))
            print(json.dumps(results[-1]), flush=True)
    pure.append(mavlink_case(3, "all_low-pure-law", CASES[3]["all_low"], 30.0 if args.quick else 60.0, work,
                             envelope=False))  # fmt: skip
    print(json.dumps(pure[-1]), flush=True)
    doc = {"command": "nice -n 10 .venv/bin/python tools/envelope_study.py" + (" --quick" if args.quick else ""),
           "date": started, "machine": f"{os.cpu_count()} cores", "load_at_start": load0,
           "load_at_end": " ".join(f"{x:.1f}" for x in os.getloadavg()),
           "duration_s": dur, "settle_s": SETTLE_S, "results": results, "pure_law": pure}  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(markdown(doc))
    print(f"wrote {args.out} and {args.out.with_suffix('.md')}; all pass: {all(r['pass'] for r in results)}")
    return 0 if all(r["pass"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
