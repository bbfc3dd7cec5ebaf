"""The soak's mission loop and its report (docs/soak.md).

Missions are flown back to back in realtime with ``rdv-mav swarm``'s launcher, each in its own
folder ``OUT/missionNNN/`` with its own seed and fault schedule (:mod:`rdv_mav.soak.schedule`,
given to the launcher as the scenario's ``[[faults]]``), until the time is up. After each mission
the invariants are checked (:mod:`rdv_mav.soak.invariants`, plus the processes' RSS and descriptors
from :mod:`rdv_mav.soak.resources`) and ``OUT/soak_report.json`` and ``OUT/soak_report.md`` are
rewritten, so a soak stopped at any point keeps its report.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from rdv_mav.soak import invariants, resources, schedule

if TYPE_CHECKING:
    from sim.config import SitlConfig

WARMUP_S = 20.0  # a process's first seconds (imports, first allocations) are not judged for growth
LANDED_DWELL_S = 2.0  # sitl.end_when_landed_s: the bridges record their landed phase meanwhile
CAP_S = 120.0  # beyond the scenario's duration: longer than any phase timeout (agreement 60 s) plus a landing
OWN_WARMUP_MISSIONS = 2  # the soak process itself is judged from the end of its second mission on


@dataclass
class SoakPlan:
    config: str
    out: Path
    seconds: float  # wall seconds; no new mission starts after them
    seed: int
    autopilots: Sequence[str]  # flown in turn
    kinds: Sequence[str]
    faults: bool = True
    sets: Sequence[str] = ()
    max_missions: int | None = None


def mission_seed(seed: int, k: int) -> int:
    return seed * 100_003 + k


def run_soak(plan: SoakPlan, log: Callable[[str], None]) -> dict:
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.scenarios.load import load_scenario
    from rdv_mav.swarm.launcher import run_swarm, score
    from sim.config import parse_sitl

    plan.out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    rows: list[dict] = []
    own: list[tuple[int, int]] = []
    k = 0
    while time.monotonic() - t0 < plan.seconds and (plan.max_missions is None or k < plan.max_missions):
        k += 1
        ap = plan.autopilots[(k - 1) % len(plan.autopilots)]
        seed = mission_seed(plan.seed, k)
        base = [*plan.sets, f'sitl.autopilot="{ap}"']
        sc0 = load_scenario(plan.config, base)
        parse_bridge(sc0)
        nominal_s = sc0.simulation.duration_s
        # faults anywhere from the take-off to the landing (scenario time: from boot for a mission from the ground)
        faults = schedule.mission_faults(seed, sc0.n, (2.0, max(3.0, nominal_s - 10.0)), plan.kinds) if plan.faults else []
        # the mission ends when every vehicle has landed (2 s after the last disarm), at the latest CAP_S after
        # its nominal duration: a fault may cost an agreement timeout or a slow landing, never an open end
        base = [*base, f"sitl.end_when_landed_s={LANDED_DWELL_S}"]
        sets = [*base, schedule.as_set(faults)] if faults else base
        sc = load_scenario(plan.config, sets)
        sitl_cfg = parse_sitl(sc)
        parse_bridge(sc)
        out = plan.out / f"mission{k:03d}"
        kinds = ", ".join(f"{f['kind']}@{f['time_s']}s v{f['vehicle']}" for f in faults) or "no faults"
        log(f"[soak] mission {k} ({ap}, seed {seed}): {kinds}")
        sampler = resources.Sampler().start()
        launch = run_swarm(sc, plan.config, clock="realtime", duration_s=nominal_s + CAP_S, seed=seed,
                           no_disturbances=False, sets=sets, out=out, log=lambda m: None,
                           faults=sitl_cfg.fault_entries, release_s=sitl_cfg.lockstep_release_s)  # fmt: skip
        series = sampler.stop()
        if str(launch.get("stopped_by") or "").startswith("signal"):  # Ctrl-C / SIGTERM: the soak ends here
            log(f"[soak] stopped by {launch['stopped_by']} during mission {k}: that mission is not judged")
            break
        summ = score(sc, out, launch)
        bridges = _bridge_summaries(out)
        sitl = _read(out / "sitl" / "summary.json")
        sep = sc.raw.get("separation", {}) if isinstance(sc.raw.get("separation"), dict) else {}
        checks = invariants.check_mission(out, launch, sitl, bridges, bias_m=_bias(sitl_cfg),
                                          min_distance_m=float(sep["min_distance_m"]) if sep.get("enabled") else None)  # fmt: skip
        checks.append(_resources_check(series))
        own.append(resources.own_usage())
        row = {"mission": k, "autopilot": ap, "seed": seed, "faults": faults, "wall_s": launch.get("wall_time_s"),
               "checks": [c.as_dict() for c in checks], "violations": [c.name for c in checks if not c.ok],
               "launch_faults": launch.get("faults", []), "timing_degraded": summ.get("timing_degraded")}  # fmt: skip
        rows.append(row)
        bad = ", ".join(f"{c.name}: {c.detail}" for c in checks if not c.ok)
        log(f"[soak] mission {k} done in {row['wall_s']:.0f} s: " + (f"VIOLATIONS {bad}" if bad else "all invariants hold"))
        report = build_report(plan, rows, own, time.monotonic() - t0)
        write_report(plan.out, report)
    report = build_report(plan, rows, own, time.monotonic() - t0)
    write_report(plan.out, report)
    return report


def rejudge(out: Path, log: Callable[[str], None]) -> dict:
    """Check every mission of an existing soak folder again with today's invariants (after a change
    to a check): the checks that read the mission's files are re-run; ``exits`` and ``resources``,
    which were taken while it flew, are kept from the report. Rewrites the report."""
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl

    report = json.loads((out / "soak_report.json").read_text())
    kept = ("exits", "resources")
    for row in report["rows"]:
        d = out / f"mission{row['mission']:03d}"
        sets = [f'sitl.autopilot="{row["autopilot"]}"', *([schedule.as_set(row["faults"])] if row["faults"] else [])]
        sc = load_scenario(report["config"], sets)
        sep = sc.raw.get("separation", {}) if isinstance(sc.raw.get("separation"), dict) else {}
        fresh = invariants.check_mission(d, {"children": {}, "faults": row["launch_faults"]}, _read(d / "sitl" / "summary.json"),
                                         _bridge_summaries(d), bias_m=_bias(parse_sitl(sc)),
                                         min_distance_m=float(sep["min_distance_m"]) if sep.get("enabled") else None)  # fmt: skip
        old = {c["name"]: c for c in row["checks"]}
        row["checks"] = [old[c.name] if c.name in kept and c.name in old else c.as_dict() for c in fresh]
        row["checks"] += [old[k] for k in kept if k in old and k not in {c["name"] for c in row["checks"]}]
        was, row["violations"] = row["violations"], [c["name"] for c in row["checks"] if not c["ok"]]
        if was != row["violations"]:
            log(f"[soak] mission {row['mission']}: violations {was} -> {row['violations']}")
    report["violations"] = dict(Counter(v for r in report["rows"] for v in r["violations"]))
    report["missions_clean"] = sum(1 for r in report["rows"] if not r["violations"])
    report["rejudged"] = True
    (out / "soak_report.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    (out / "soak_report.md").write_text(markdown(report))
    return report


def _bias(sitl_cfg: SitlConfig) -> float:
    """The largest GNSS position bias of any vehicle (m)."""
    return max((sum(c * c for c in v) ** 0.5 for v in sitl_cfg.gnss_bias_ned_m), default=0.0)


def _read(p: Path) -> dict | None:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def _bridge_summaries(out: Path) -> dict[str, dict]:
    found = {}
    for d in sorted(out.glob("bridge*")):
        s = _read(d / "summary.json") if d.is_dir() else None
        if s is not None:
            found[d.name] = s
    return found


def _resources_check(series: dict[int, resources.Series]) -> invariants.Check:
    judged, bad = [], []
    for s in series.values():
        g = resources.growth(s, WARMUP_S)
        if g is None:
            continue
        judged.append(g)
        if not resources.flat(g):
            bad.append(f"{g['name']}: RSS {g['rss_kB'][0]:.0f} -> {g['rss_kB'][1]:.0f} kB, fds {g['fds'][0]:.0f} -> {g['fds'][1]:.0f}")
    worst = max((g["rss_growth"] for g in judged), default=0.0)
    return invariants.Check("resources", not bad, "; ".join(bad) or f"{len(judged)} processes flat (worst RSS growth "
                            f"{100 * worst:+.1f} %)", {"processes": judged})  # fmt: skip


def build_report(plan: SoakPlan, rows: list[dict], own: list[tuple[int, int]], wall_s: float) -> dict:
    injected = Counter(f["kind"] for r in rows for f in r["faults"])
    violations = Counter(v for r in rows for v in r["violations"])
    own_growth = None
    if len(own) > OWN_WARMUP_MISSIONS:
        (r0, f0), (r1, f1) = own[OWN_WARMUP_MISSIONS - 1], own[-1]
        own_growth = {"rss_kB": [r0, r1], "fds": [f0, f1], "rss_growth": r1 / r0 - 1.0 if r0 else 0.0}
    return {"component": "soak", "config": plan.config, "seed": plan.seed, "autopilots": list(plan.autopilots),
            "kinds": list(plan.kinds) if plan.faults else [], "wall_s": wall_s, "missions": len(rows),
            "missions_clean": sum(1 for r in rows if not r["violations"]), "faults_injected": dict(injected),
            "violations": dict(violations), "soak_process": own_growth, "rows": rows}  # fmt: skip


def write_report(out: Path, report: dict) -> None:
    from rdv_mav.config.outdir import write_json_atomic

    write_json_atomic(out / "soak_report.json", report, default=str)
    (out / "soak_report.md").write_text(markdown(report))


def markdown(r: dict) -> str:
    lines = [f"# Soak: {r['config']}, seed {r['seed']}, {r['wall_s'] / 60:.1f} min wall", "",
             f"Missions: {r['missions']} flown, {r['missions_clean']} with every invariant holding "
             f"(autopilots in turn: {', '.join(r['autopilots'])}).", "",
             "| faults injected | count |", "|---|---|"]  # fmt: skip
    lines += [f"| {k} | {v} |" for k, v in sorted(r["faults_injected"].items())] or ["| (none) | 0 |"]
    lines += ["", "| invariant violated | missions |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in sorted(r["violations"].items())] or ["| (none) | 0 |"]
    if r.get("soak_process"):
        g = r["soak_process"]
        lines += ["", f"The soak process itself: RSS {g['rss_kB'][0]} -> {g['rss_kB'][1]} kB ({100 * g['rss_growth']:+.1f} %), "
                  f"descriptors {g['fds'][0]} -> {g['fds'][1]} (from mission {OWN_WARMUP_MISSIONS} to the last)."]  # fmt: skip
    lines += ["", "| mission | autopilot | faults | wall s | closest m | violations |", "|---|---|---|---|---|---|"]
    for row in r["rows"]:
        sep: dict = next((c for c in row["checks"] if c["name"] == "separation"), {})
        closest = sep.get("closest_m")
        faults = "; ".join(f"{f['kind']} v{f['vehicle']} @{f['time_s']} s" for f in row["faults"]) or "-"
        lines.append(f"| {row['mission']} | {row['autopilot']} | {faults} | {row['wall_s']:.0f} | "
                     f"{'-' if closest is None else f'{closest:.2f}'} | {', '.join(row['violations']) or '-'} |")  # fmt: skip
    return "\n".join(lines) + "\n"
