"""The soak's invariants, checked on one mission's output folder after it ended (docs/soak.md).

Each check returns a :class:`Check` (name, ok, one-line detail, figures). They read only what the
mission wrote: the SITL's ground truth and summary, every bridge's summary and tlog (re-executed
with the replay code), and the processes' logs. "Under control" means armed and in the control
mode (OFFBOARD / GUIDED) on the SITL's ground truth, i.e. flown by its bridge's setpoints; a
vehicle whose companion died is under control until its autopilot's failsafe takes it out of that
mode (docs/faults.md), which is exactly when the guard must still keep it apart.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CONTROL_MODES = frozenset({"OFFBOARD", "GUIDED"})
TRACEBACK = "Traceback (most recent call last)"


@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    figures: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"name": self.name, "ok": self.ok, "detail": self.detail, **self.figures}


def read_truth(path: Path) -> dict[float, list[dict]]:
    """Ground-truth rows grouped by time: ``{t: [{vehicle, x, y, z, armed, mode}, ...]}``."""
    rows: dict[float, list[dict]] = defaultdict(list)
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows[float(r["t_s"])].append({"vehicle": int(r["vehicle"]), "x": float(r["x_m"]), "y": float(r["y_m"]),
                                          "z": float(r["z_m"]), "armed": r["armed"] == "1", "mode": r["mode"]})  # fmt: skip
    return rows


def separation(truth: dict[float, list[dict]], min_distance_m: float, bias_m: float) -> Check:
    """Closest approach between two vehicles both under control, on ground truth, against the
    guard's distance less twice the GNSS bias (what the guard can promise, docs/separation.md)."""
    bound = min_distance_m - 2.0 * bias_m
    worst, at, pair = math.inf, None, None
    for t, rows in truth.items():
        live = [r for r in rows if r["armed"] and r["mode"] in CONTROL_MODES]
        for a in range(len(live)):
            for b in range(a + 1, len(live)):
                p, q = live[a], live[b]
                d = math.dist((p["x"], p["y"], p["z"]), (q["x"], q["y"], q["z"]))
                if d < worst:
                    worst, at, pair = d, t, (p["vehicle"], q["vehicle"])
    if at is None:
        return Check("separation", True, "no two vehicles under control at once", {"closest_m": None})
    ok = worst >= bound
    return Check("separation", ok, f"closest {worst:.3f} m between {pair} at t = {at:.2f} s (bound {bound:.3f} m)",
                 {"closest_m": worst, "bound_m": bound, "at_s": at, "pair": pair})  # fmt: skip


def fence(truth: dict[float, list[dict]], bridges: dict[str, dict], bias_m: float) -> Check:
    """No bridge's geofence breached, and no vehicle under control outside the fence on ground
    truth (the fence's radius around the datum and its ceiling, each plus the GNSS bias)."""
    breaches = {name: b["geofence"]["breach"] for name, b in bridges.items() if (b.get("geofence") or {}).get("breach")}
    gf = next((b["geofence"] for b in bridges.values() if (b.get("geofence") or {}).get("enabled")), None)
    if gf is None:
        return Check("fence", not breaches, "no geofence configured", {"breaches": breaches})
    far, high = 0.0, -math.inf
    for rows in truth.values():
        for r in rows:
            if r["armed"] and r["mode"] in CONTROL_MODES:
                far = max(far, math.hypot(r["x"], r["y"]))
                high = max(high, -r["z"])
    outside = far > gf["radius_m"] + bias_m or high > gf["altitude_max_m"] + bias_m
    ok = not breaches and not outside
    detail = (f"breached: {breaches}" if breaches else
              f"farthest {far:.2f} m of {gf['radius_m']:g} m, highest {high:.2f} m of {gf['altitude_max_m']:g} m")  # fmt: skip
    return Check("fence", ok, detail, {"breaches": breaches, "farthest_m": far, "highest_m": high})


def landed_and_disarmed(sitl: dict | None) -> Check:
    """Every vehicle disarmed, not crashed, at rest at the end of the mission."""
    if not sitl:
        return Check("landed_disarmed", False, "the SITL left no summary")
    bad = []
    for v in sitl.get("vehicles", []):
        speed = math.hypot(*v["final_state"]["velocity_ned_mps"])
        if v.get("armed") or v.get("crashed") or speed > 0.05:
            bad.append(f"vehicle {v['vehicle']}: armed {v.get('armed')}, crashed {v.get('crashed')}, mode {v.get('mode')}, "
                       f"speed {speed:.2f} m/s")  # fmt: skip
    return Check("landed_disarmed", not bad, "; ".join(bad) or f"all {len(sitl.get('vehicles', []))} landed and disarmed")


def replays(out: Path) -> Check:
    """Every bridge tlog of the mission (restarted bridges' too) re-executes bit-exactly."""
    from rdv_mav.replay.reexec import reexecute

    results, bad = {}, []
    for d in sorted(p for p in out.iterdir() if p.is_dir() and p.name.startswith("bridge")):
        tlog = d / "bridge.tlog"
        if not tlog.exists() or not (d / "run_config.json").exists():
            bad.append(f"{d.name}: no tlog or run_config.json")
            continue
        ticks = _ticks(d)
        if ticks == 0 or (ticks is None and not _has_ticks(tlog)):
            # never ran a tick (a restarted bridge that found the autopilot landing the vehicle; one killed
            # during its take-off, which leaves no summary): nothing to re-execute
            results[d.name] = {"ticks": 0, "mismatches": 0}
            continue
        try:
            rep = reexecute(tlog)
        except Exception as e:  # a tlog that cannot be re-executed is a violation, not a soak crash
            bad.append(f"{d.name}: {type(e).__name__}: {e}")
            continue
        results[d.name] = {"ticks": rep.ticks_compared, "mismatches": rep.mismatches}
        if rep.mismatches:
            bad.append(f"{d.name}: {rep.mismatches} mismatches, first {rep.first_mismatch}")
    return Check("replay", not bad, "; ".join(bad) or f"{len(results)} tlogs re-executed bit-exactly", {"tlogs": results})


def _ticks(d: Path) -> int | None:
    """The control ticks the bridge in ``d`` ran, from its summary (None: no readable summary)."""
    import json

    try:
        return int(json.loads((d / "summary.json").read_text())["counters"]["ticks"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _has_ticks(tlog: Path) -> bool:
    """Whether the tlog holds an RDV_BRIDGE_TICK record (the bridge ran at least one control tick)."""
    from rdv_mav.mavlink import dialect
    from rdv_mav.mavlink.fastcodec import msgid_v2
    from rdv_mav.mavlink.tlog import iter_tlog

    tick = dialect.MAVLink_rdv_bridge_tick_message.id
    return any(p[:1] == b"\xfd" and msgid_v2(p) == tick for _t, p in iter_tlog(tlog))


def no_tracebacks(out: Path) -> Check:
    """No process printed a Python traceback (an unhandled exception) into its log."""
    hits = [p.name for p in sorted(out.glob("*.log")) if TRACEBACK in p.read_text(errors="replace")]
    return Check("no_exception", not hits, f"tracebacks in {hits}" if hits else "no traceback in any log")


def exits(launch: dict) -> Check:
    """The run ended by itself and every child exited 0, but for the bridges killed on purpose."""
    killed = {f["killed"] for f in launch.get("faults", []) if "killed" in f}
    bad = [f"{name} exit {rc}" for name, rc in (launch.get("children") or {}).items() if rc != 0 and name not in killed]
    if launch.get("stopped_by"):
        bad.insert(0, f"stopped early: {launch['stopped_by']}")
    return Check("exits", not bad, "; ".join(bad) or "every process ended cleanly")


def check_mission(out: Path, launch: dict, sitl: dict | None, bridges: dict[str, dict], *, min_distance_m: float | None,
                  bias_m: float) -> list[Check]:  # fmt: skip
    """All checks on one mission folder (``bridges``: every bridge summary found, by folder name)."""
    gt = out / "sitl" / "ground_truth.csv"
    truth = read_truth(gt) if gt.exists() else {}
    checks = [exits(launch), no_tracebacks(out), landed_and_disarmed(sitl)]
    if not truth:
        checks.append(Check("ground_truth", False, "no ground truth written"))
    elif min_distance_m is not None:
        checks.append(separation(truth, min_distance_m, bias_m))
    checks.append(fence(truth, bridges, bias_m))
    checks.append(replays(out))
    return checks
