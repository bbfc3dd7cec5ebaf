"""``rdv-mav bench --suite loaded``: the realtime control loop on a busy machine, default vs tuned.

Two busy-loop processes at nice 0, one pinned to each core, run for the whole suite. Each round
flies the paper's 5-vehicle swarm in realtime at 250 Hz twice, once with the bridge as a normal
process (the default) and once with ``bridge.realtime.enabled = true`` (SCHED_FIFO, mlockall, GC
kept out of the loop; docs/realtime.md), in alternating order; a quiet round (no load) comes
first for reference. Reported per variant, medians over rounds of the worst bridge: loop period
p50, jitter |period - nominal| p99, overruns, the setpoint rate in steady state (from the
bridges' own tlogs), the SITL's own attitude-stream interval p99, and the VM's steal time
(/proc/stat) during the run. The SITL stays a normal process: on a vehicle the autopilot is
separate hardware.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rdv_mav.bench.core import PAPER, machine_info, machine_line, median_of, swarm_cmd, write_json
from rdv_mav.bench.swarm import _ports
from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.mavlink.tlog import iter_tlog

SETPOINT_IDS = (82, 139)  # SET_ATTITUDE_TARGET, SET_ACTUATOR_CONTROL_TARGET


def _cpu_times() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs (/proc/stat); (0, 0) where there is no /proc."""
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except OSError:
        return 0, 0
    return (f[7] if len(f) > 7 else 0), sum(f[:8])


def start_load(n: int) -> list[subprocess.Popen]:
    """``n`` busy loops at nice 0, the k-th pinned to CPU k mod (cores)."""
    cores = sorted(os.sched_getaffinity(0))
    procs = []
    for k in range(n):
        p = subprocess.Popen([sys.executable, "-c", "while True: pass"], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)  # fmt: skip
        try:
            os.sched_setaffinity(p.pid, {cores[k % len(cores)]})
        except OSError:
            pass
        procs.append(p)
    return procs


def stop_load(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def _setpoint_rate(tlog: Path, sysid: int) -> float | None:
    ts = [t for t, p in iter_tlog(tlog) if len(p) > 10 and p[0] == 0xFD and p[5] == sysid and p[6] == 191
          and msgid_v2(p) in SETPOINT_IDS]  # fmt: skip
    ts = ts[len(ts) // 3:]  # steady state: the last two thirds
    if len(ts) < 10:
        return None
    return (len(ts) - 1) / ((ts[-1] - ts[0]) * 1e-6)


def run_once(tuned: bool, duration: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        sets = [*_ports(5), "controller.control_rate_hz=250", "disturbances.enabled=false",
                f"bridge.realtime.enabled={'true' if tuned else 'false'}"]  # fmt: skip
        cmd = swarm_cmd(PAPER, "realtime", duration, out, sets)
        st0, tot0 = _cpu_times()
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        st1, tot1 = _cpu_times()
        if p.returncode != 0:
            raise RuntimeError(f"swarm failed: {p.stderr[-2000:]}")
        bridges = [json.loads((out / f"bridge{i}" / "summary.json").read_text()) for i in range(1, 6)]
        sitl = json.loads((out / "sitl" / "summary.json").read_text())
        rates = [_setpoint_rate(out / f"bridge{i}" / "bridge.tlog", b["system_id"]) for i, b in enumerate(bridges, 1)]
        sitl_iv = [v["attitude_quaternion_wall_interval"] for v in sitl["vehicles"] if v.get("attitude_quaternion_wall_interval")]
        rt = [b.get("realtime") or {} for b in bridges]
        return {
            "tuned": tuned,
            "period_p50_ms": max(b["loop_period_ms"]["p50"] for b in bridges),
            "period_p99_ms": max(b["loop_period_ms"]["p99"] for b in bridges),
            "jitter_p99_ms": max(b["loop_jitter_ms"]["p99"] for b in bridges),
            "jitter_max_ms": max(b["loop_jitter_ms"]["max"] for b in bridges),
            "overruns_max": max(b["counters"]["overruns"] for b in bridges),
            "setpoint_rate_hz_min": min(r for r in rates if r is not None) if any(rates) else None,
            "telemetry_age_p99_ms": max(b["telemetry_age_ms"]["p99"] for b in bridges),
            "sitl_attitude_interval_p99_ms": max(v["p99_ms"] for v in sitl_iv) if sitl_iv else None,
            "steal_pct": 100.0 * (st1 - st0) / (tot1 - tot0) if tot1 > tot0 else None,
            "sched_fifo_granted": all(r.get("sched_fifo") for r in rt) if tuned else None,
            "mlockall_granted": all(r.get("mlockall") for r in rt) if tuned else None,
        }


def run_loaded_suite(json_path: str | None = None, quick: bool = False) -> int:
    info = machine_info()
    dur = 6.0 if quick else 15.0
    rounds = 1 if quick else 3
    print(machine_line(info, quick))
    print(f"realtime swarm (paper config, 5 bridges, 250 Hz, {dur:g} s) per run; worst bridge per run, medians over runs")
    cols = ("period_p50_ms", "jitter_p99_ms", "overruns_max", "setpoint_rate_hz_min", "sitl_attitude_interval_p99_ms", "steal_pct")
    head = f"  {'variant':<26}" + "".join(f"{c:>16}" for c in ("period p50 ms", "jitter p99 ms", "overruns", "setpoints Hz",
                                                              "SITL att p99 ms", "steal %"))  # fmt: skip

    def show(name: str, rows: list[dict]) -> dict:
        med = {c: median_of(rows, c) for c in cols + ("period_p99_ms", "jitter_max_ms", "telemetry_age_p99_ms")}
        cells = "".join(f"{'-' if med[c] is None else format(med[c], '.3f' if 'ms' in c else '.1f'):>16}" for c in cols)
        print(f"  {name:<26}{cells}", flush=True)
        return {"median": med, "runs": rows}

    result: dict = {"suite": "loaded", "quick": quick, "machine": info, "duration_s": dur, "rounds": rounds}
    print(head)
    result["quiet_default"] = show("quiet, default", [run_once(False, dur)])
    load = start_load(len(os.sched_getaffinity(0)))
    try:
        time.sleep(1.0)
        runs: dict[bool, list[dict]] = {False: [], True: []}
        for k in range(rounds):
            for tuned in ((False, True) if k % 2 == 0 else (True, False)):
                runs[tuned].append(run_once(tuned, dur))
        result["loaded_default"] = show("2 busy loops, default", runs[False])
        result["loaded_tuned"] = show("2 busy loops, tuned", runs[True])
    finally:
        stop_load(load)
    tuned = result["loaded_tuned"]["median"]
    granted = all(r["sched_fifo_granted"] for r in result["loaded_tuned"]["runs"])
    ok = tuned["jitter_p99_ms"] is not None and tuned["jitter_p99_ms"] <= 2.0
    result["targets"] = {"loaded_tuned_jitter_p99_le_2ms": ok, "sched_fifo_granted": granted}
    print(f"\ntarget: tuned jitter p99 <= 2 ms under load: {'met' if ok else 'NOT met'}"
          + ("" if granted else " (SCHED_FIFO was refused: run as root or with CAP_SYS_NICE)"))  # fmt: skip
    write_json(json_path, result)
    return 0
