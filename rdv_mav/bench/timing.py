"""``rdv-mav bench --suite timing``: the realtime swarm's wall-clock timing, as medians of repeats.

These are the wall-clock targets that used to be pass/fail tests (tests/bridge/test_dropouts.py,
tests/bridge/test_bridge_e2e.py). They depend on how much CPU the machine gives the six processes of a
swarm, so they are measured here and reported with the machine and its load; the test suite checks
what holds under any load (counts, orders, stamps, the tick scheduler's grid: tests/timing_checks.py).

Each repeat is one realtime swarm (SITL + 5 bridge processes, paper scenario, disturbances off,
250 Hz control). Per repeat, the worst bridge's figure is taken; the suite prints the median over
the repeats and their range:

* setpoint rate: setpoints per wall second in the bridge's log (its own send stamps), steady state
  (the last three quarters of the run); target 250 Hz ± 2 %;
* telemetry and neighbour rates: ATTITUDE_QUATERNION, LOCAL_POSITION_NED and the neighbours'
  RDV_NEIGHBOUR_STATE per wall second as they arrived at the bridge; target ± 2 %;
* loop period p50 (target 4 ms ± 2 %) and loop jitter |period − 4 ms| p99 (target ≤ 2 ms), from
  the bridge's summary; the overruns it counted (ticks more than a period late);
* data ages at use: telemetry age p99 (target < 20 ms) and neighbour age max (target < 100 ms,
  ``bridge.fade_start_s``).
"""

from __future__ import annotations

import json
import statistics
import subprocess
import tempfile
from pathlib import Path

from rdv_mav.bench.core import PAPER, machine_info, machine_line, swarm_cmd, write_json
from rdv_mav.bench.swarm import _ports

RATE_HZ = 250.0
SETPOINT_IDS = (139, 82)
KINDS = {"attitude": 31, "position": 32}


def _arrival_rates(tlog: Path, own_sysid: int, from_fraction: float = 0.25) -> dict[str, float]:
    """Per-second rates, by the log's own (wall-clock) record stamps, from ``from_fraction`` of the
    control span on (the span from the first tick record to the end of the log)."""
    from rdv_mav.replay.reader import TlogReader

    recs = [(r.t_us, r.msgid, r.sysid, r.compid) for r in TlogReader(tlog) if r.known]
    ticks = [t for t, msgid, sysid, _ in recs if msgid == 44101 and sysid == own_sysid]
    if len(ticks) < 2:
        return {}
    t0, t1 = ticks[0], ticks[-1]
    start = t0 + from_fraction * (t1 - t0)
    ts: dict[str, list[int]] = {}
    for t, msgid, sysid, compid in recs:
        if t < start or t > t1:
            continue
        if msgid in SETPOINT_IDS and sysid == own_sysid and compid == 191:
            ts.setdefault("setpoint", []).append(t)
        elif sysid == own_sysid and compid == 1:
            for k, m in KINDS.items():
                if msgid == m:
                    ts.setdefault(k, []).append(t)
        elif msgid == 44100 and sysid != own_sysid:
            ts.setdefault(f"neighbour {sysid}", []).append(t)
    return {k: (len(v) - 1) / ((v[-1] - v[0]) * 1e-6) for k, v in ts.items() if len(v) > 1 and v[-1] > v[0]}


def run_once(duration_s: float, rate_hz: float = RATE_HZ) -> dict:
    """One realtime swarm; the worst bridge's figures."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        sets = [*_ports(5), "disturbances.enabled=false", f"controller.control_rate_hz={rate_hz}"]
        cmd = swarm_cmd(PAPER, "realtime", duration_s, out, sets)
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if p.returncode != 0:
            raise RuntimeError(f"swarm failed (rc {p.returncode}): {p.stderr[-2000:]}")
        per_bridge = []
        for i in range(1, 6):
            b = json.loads((out / f"bridge{i}" / "summary.json").read_text())
            rates = _arrival_rates(out / f"bridge{i}" / "bridge.tlog", b["system_id"])
            nb_age = [nb["age_ms"]["max"] for nb in b["neighbours"].values() if nb.get("age_ms")]
            per_bridge.append({
                "vehicle": i, "rates_hz": rates,
                "period_p50_ms": b["loop_period_ms"]["p50"], "jitter_p99_ms": b["loop_jitter_ms"]["p99"],
                "telemetry_age_p99_ms": b["telemetry_age_ms"]["p99"], "neighbour_age_max_ms": max(nb_age) if nb_age else None,
                "overruns": b["counters"]["overruns"], "ticks": b["counters"]["ticks"],
            })  # fmt: skip
    nominal = 1000.0 / rate_hz

    def worst_rate(kind: str) -> float:
        vals = [r for b in per_bridge for k, r in b["rates_hz"].items() if k == kind or (kind == "neighbour" and k.startswith("neighbour"))]
        return max(vals, key=lambda r: abs(r - rate_hz)) if vals else float("nan")

    return {
        "setpoint_rate_hz": worst_rate("setpoint"),
        "attitude_rate_hz": worst_rate("attitude"),
        "position_rate_hz": worst_rate("position"),
        "neighbour_rate_hz": worst_rate("neighbour"),
        "period_p50_ms": max((b["period_p50_ms"] for b in per_bridge), key=lambda x: abs(x - nominal)),
        "jitter_p99_ms": max(b["jitter_p99_ms"] for b in per_bridge),
        "telemetry_age_p99_ms": max(b["telemetry_age_p99_ms"] for b in per_bridge),
        "neighbour_age_max_ms": max(b["neighbour_age_max_ms"] or 0.0 for b in per_bridge),
        "overruns_max": max(b["overruns"] for b in per_bridge),
        "bridges": per_bridge,
    }


FIGURES = (
    ("setpoint_rate_hz", "setpoint rate", "Hz"),
    ("attitude_rate_hz", "ATTITUDE_QUATERNION arrival rate", "Hz"),
    ("position_rate_hz", "LOCAL_POSITION_NED arrival rate", "Hz"),
    ("neighbour_rate_hz", "neighbour message arrival rate", "Hz"),
    ("period_p50_ms", "loop period p50", "ms"),
    ("jitter_p99_ms", "loop jitter |period - 4 ms| p99", "ms"),
    ("telemetry_age_p99_ms", "telemetry age at use p99", "ms"),
    ("neighbour_age_max_ms", "neighbour age at use max", "ms"),
    ("overruns_max", "overruns (ticks > 1 period late)", ""),
)


def run_timing_suite(json_path: str | None = None, quick: bool = False, repeats: int | None = None) -> int:
    info = machine_info()
    n = repeats or (1 if quick else 3)
    dur = 3.0 if quick else 8.0
    print(machine_line(info, quick))
    print(f"\nrealtime swarm (SITL + 5 bridge processes), {RATE_HZ:g} Hz control, {dur:g} s, {n} repeat(s); "
          "per repeat the worst bridge")  # fmt: skip
    runs = []
    for k in range(n):
        r = run_once(dur)
        runs.append(r)
        print(f"  repeat {k + 1}: setpoints {r['setpoint_rate_hz']:.1f} Hz, period p50 {r['period_p50_ms']:.3f} ms, "
              f"jitter p99 {r['jitter_p99_ms']:.2f} ms, overruns {r['overruns_max']}", flush=True)  # fmt: skip
    med = {}
    print(f"\n  {'':<38} {'median':>10} {'range':>21}")
    for key, label, unit in FIGURES:
        vals = [r[key] for r in runs]
        med[key] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
        print(f"  {label:<38} {med[key]['median']:>8.3f} {unit:<2} {med[key]['min']:>9.3f} – {med[key]['max']:<8.3f}")
    m = {k: v["median"] for k, v in med.items()}
    within = lambda x, nominal: abs(x - nominal) / nominal <= 0.02  # noqa: E731
    targets = {
        "setpoint_rate_within_2pct": bool(within(m["setpoint_rate_hz"], RATE_HZ)),
        "telemetry_rates_within_2pct": bool(within(m["attitude_rate_hz"], RATE_HZ) and within(m["position_rate_hz"], RATE_HZ)),
        "neighbour_rate_within_2pct": bool(within(m["neighbour_rate_hz"], RATE_HZ)),
        "period_p50_within_2pct": bool(within(m["period_p50_ms"], 1000.0 / RATE_HZ)),
        "jitter_p99_le_2ms": bool(m["jitter_p99_ms"] <= 2.0),
        "telemetry_age_p99_lt_20ms": bool(m["telemetry_age_p99_ms"] < 20.0),
        "neighbour_age_max_lt_100ms": bool(m["neighbour_age_max_ms"] < 100.0),
    }
    print("\ntargets (medians): " + ", ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in targets.items()))
    write_json(json_path, {"suite": "timing", "quick": quick, "machine": info, "control_rate_hz": RATE_HZ,
                           "duration_s": dur, "repeats": runs, "medians": med, "targets": targets})  # fmt: skip
    return 0
