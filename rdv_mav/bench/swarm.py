"""``rdv-mav bench --suite swarm``: the whole swarm over MAVLink (the SITL and its bridges).

* Lockstep, whole run (``rdv-mav swarm`` start to exit, paper scenario without disturbances), 100 and
  250 Hz control, 5 and 20 vehicles, each bridge in its own process and ``--host-bridges``, alternating,
  medians, the load average of each run; beside the in-process simulator (issue 21). Short runs by
  default; ``--full``: 300 s (5 vehicles) and 60 s (20 vehicles), one run each.
* Realtime at 250 Hz and 500 Hz: loop-period jitter (|period - nominal|, p99 over bridges) and the
  age of the attitude telemetry when the controller used it (telemetry-to-setpoint latency).
"""

from __future__ import annotations

import json
import os
import random
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rdv_mav.bench.core import PAPER, machine_info, machine_line, swarm_cmd, write_json
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator


def _ports(n: int = 5) -> list[str]:
    w = max(20, n + 2)
    base = random.Random().randrange(30000, 60000 - 4 * w)
    return [f"sitl.bind_port_base={base}", f"sitl.offboard_port_base={base + w}", f"sitl.gcs_port={base + 2 * w}",
            f"bridge.neighbour_port_base={base + 3 * w}"]  # fmt: skip


def n_vehicle_config(n: int, path: Path) -> Path:
    """The paper's config with ``n`` vehicles: level, at rest, 10 m apart on a line, path graph."""
    text = PAPER.read_text()
    head = text[: text.index("[[vehicles]]")]
    tail = text[text.index("[controller]") :]
    veh = "".join(f'[[vehicles]]\nname = "uav{i + 1}"\nposition_m = [{10.0 * i}, 0.0, 0.0]\nvelocity_mps = [0.0, 0.0, 0.0]\n'
                  f"quaternion_wxyz = [1.0, 0.0, 0.0, 0.0]\nomega_radps = [0.0, 0.0, 0.0]\n\n" for i in range(n))  # fmt: skip
    graph = f"[graph]\nedges = {[[i + 1, i + 2] for i in range(n - 1)]}\nweights = {[1.0] * (n - 1)}\n\n"
    tail = "\n".join(ln for ln in tail.splitlines() if not ln.strip().startswith("peer_hosts")) + "\n"
    path.write_text(head + veh + graph + tail)
    return path


def whole_run(rate_hz: float, duration_s: float, *, python: str = sys.executable, config: Path = PAPER, n: int = 5,
              cwd: Path | None = None, extra: tuple[str, ...] = ()) -> dict:  # fmt: skip
    """One ``rdv-mav swarm --clock lockstep --no-disturbances`` run (``extra``: more of its options, e.g.
    ``--host-bridges``), timed from start to exit."""
    for attempt in range(3):  # a shared machine: another process may hold one of the random ports
        try:
            return _whole_run_once(rate_hz, duration_s, python, config, n, cwd, extra)
        except RuntimeError:
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


def _whole_run_once(rate_hz: float, duration_s: float, python: str, config: Path, n: int, cwd: Path | None,
                    extra: tuple[str, ...]) -> dict:  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        sets = [*_ports(n), f"controller.control_rate_hz={rate_hz}"]
        cmd = [python, "-m", "rdv_mav", "swarm", str(config), "--clock", "lockstep", "--no-disturbances", "--quiet",
               "--duration", str(duration_s), "--out", str(out), *[a for s in sets for a in ("--set", s)], *extra]  # fmt: skip
        load = os.getloadavg()[0]
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=7200, cwd=cwd)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)  # every process of the run, start to exit
        if p.returncode != 0:
            raise RuntimeError(f"swarm failed: {p.stderr[-2000:]}")
        s = json.loads((out / "summary.json").read_text())
        sitl = json.loads((out / "sitl" / "summary.json").read_text())
    return {"control_rate_hz": rate_hz, "vehicles": n, "simulated_s": duration_s, "whole_run_wall_s": wall,
            "whole_run_speedup": duration_s / wall, "lockstep_speedup": s["realtime_factor"],
            "sitl_wall_s": sitl["wall_time_s"], "deterministic": s["deterministic"], "loadavg_1min_before": load,
            "loadavg_1min_after": os.getloadavg()[0], "options": list(extra), "cpu_s": cpu,
            "cpu_s_per_simulated_s": cpu / duration_s}  # fmt: skip


def in_process_speedup(rate_hz: float, duration_s: float, config: Path = PAPER) -> float:
    sc = load_scenario(config, [f"controller.control_rate_hz={rate_hz}"])
    return FixedStepSimulator(sc, disturbances=False).run(duration_s).summary["realtime_factor"]


def _swarm(clock: str, rate: float, duration: float, config: Path = PAPER, n: int = 5) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        sets = [*_ports(n), f"controller.control_rate_hz={rate}"]
        if 1000.0 % rate:
            raise ValueError(rate)
        cmd = swarm_cmd(config, clock, duration, out, sets)
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if p.returncode != 0:
            raise RuntimeError(f"swarm failed: {p.stderr[-2000:]}")
        return json.loads((out / "summary.json").read_text())


MODES = {"processes": (), "hosted": ("--host-bridges",)}  # one process per bridge; one host per core (D190)


def whole_run_matrix(quick: bool, full: bool) -> tuple[list[dict], list[dict]]:
    """Whole-run speed-up (``rdv-mav swarm`` start to exit, lockstep, no disturbances) at 100 and 250 Hz for
    5 and 20 vehicles, each bridge in its own process and hosted, alternating (the order swapped every
    round), beside the in-process simulator: the runs and the cells' medians."""
    repeats = 1 if quick or full else 3
    durs = {5: 300.0, 20: 60.0} if full else {5: 10.0, 20: 4.0} if quick else {5: 30.0, 20: 10.0}
    runs, cells = [], []
    print(f"\nlockstep swarm, paper scenario without disturbances, whole run (rdv-mav swarm start to exit), "
          f"median of {repeats}; processes: one per bridge; hosted: --host-bridges (one host per core)")  # fmt: skip
    print(f"  {'vehicles':>8} {'control':>8} {'simulated':>9} {'mode':>9} {'wall s':>7} {'whole run':>9} "
          f"{'lockstep':>9} {'in-process':>11} {'CPU s/sim s':>11} {'load 1 min':>11}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for n, dur in durs.items():
            config = PAPER if n == 5 else n_vehicle_config(n, Path(tmp) / f"n{n}.toml")
            for rate in (100.0, 250.0):
                ref = in_process_speedup(rate, min(dur, 60.0), config)
                got: dict[str, list[dict]] = {m: [] for m in MODES}
                for r in range(repeats):
                    for mode in (list(MODES) if r % 2 == 0 else list(MODES)[::-1]):
                        row = whole_run(rate, dur, config=config, n=n, extra=MODES[mode])
                        row.update(mode=mode, in_process_speedup=ref)
                        runs.append(row)
                        got[mode].append(row)
                for mode, rows in got.items():
                    cell = {"vehicles": n, "control_rate_hz": rate, "simulated_s": dur, "mode": mode, "runs": len(rows),
                            "whole_run_speedup": statistics.median(x["whole_run_speedup"] for x in rows),
                            "whole_run_speedup_range": [min(x["whole_run_speedup"] for x in rows),
                                                        max(x["whole_run_speedup"] for x in rows)],
                            "whole_run_wall_s": statistics.median(x["whole_run_wall_s"] for x in rows),
                            "lockstep_speedup": statistics.median(x["lockstep_speedup"] for x in rows),
                            "in_process_speedup": ref, "deterministic": all(x["deterministic"] for x in rows),
                            "loadavg_1min": statistics.median(x["loadavg_1min_before"] for x in rows),
                            "cpu_s_per_simulated_s": statistics.median(x["cpu_s_per_simulated_s"] for x in rows)}  # fmt: skip
                    cells.append(cell)
                    print(f"  {n:>8} {rate:>6.0f}Hz {dur:>8.0f}s {mode:>9} {cell['whole_run_wall_s']:>7.1f} "
                          f"{cell['whole_run_speedup']:>8.2f}x {cell['lockstep_speedup']:>8.2f}x {ref:>10.1f}x "
                          f"{cell['cpu_s_per_simulated_s']:>11.3f} {cell['loadavg_1min']:>11.2f}", flush=True)  # fmt: skip
    return runs, cells


def run_swarm_suite(json_path: str | None = None, quick: bool = False, full: bool = False) -> int:
    info = machine_info()
    print(machine_line(info, quick))
    print(f"load average at the start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    runs, cells = whole_run_matrix(quick, full)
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
    print(f"\nrealtime capacity at 250 Hz, {rdur:g} s per size: worst bridge's jitter p99 (limit 2 ms)")
    cap = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (5, 6, 7, 8, 10, 12, 15) if not quick else (5, 8):
            s = _swarm("realtime", 250.0, rdur, n_vehicle_config(n, Path(tmp) / f"n{n}.toml"), n)
            jit = [b["loop_jitter_ms"]["p99"] for b in s["bridges"].values() if b.get("loop_jitter_ms")]
            row = {"vehicles": n, "jitter_p99_ms": max(jit) if len(jit) == n else None,
                   "bridges_reporting": len(jit)}  # fmt: skip
            cap.append(row)
            print(f"  {n:>3} vehicles: jitter p99 {row['jitter_p99_ms'] if row['jitter_p99_ms'] is None else round(row['jitter_p99_ms'], 3)} ms"
                  f" ({len(jit)}/{n} bridges)", flush=True)  # fmt: skip
            if row["jitter_p99_ms"] is None or row["jitter_p99_ms"] > 2.0:
                break
    held = [r["vehicles"] for r in cap if r["jitter_p99_ms"] is not None and r["jitter_p99_ms"] <= 2.0]
    print(f"  holds {max(held) if held else 'fewer than 5'} vehicles at 250 Hz with jitter p99 <= 2 ms")
    best = {rate: max(c["whole_run_speedup"] for c in cells if c["vehicles"] == 5 and c["control_rate_hz"] == rate)
            for rate in (100.0, 250.0)}  # fmt: skip
    targets = {  # issue 21: the 5-vehicle paper swarm, whole run, in the faster mode
        "lockstep_250Hz_whole_run_ge_10x": bool(best[250.0] >= 10.0),
        "lockstep_100Hz_whole_run_ge_25x": bool(best[100.0] >= 25.0),
        "realtime_250Hz_jitter_p99_le_2ms": bool(rt[0]["jitter_p99_ms"] <= 2.0),
    }
    print(f"\nload average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("targets: " + ", ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in targets.items()))
    write_json(json_path, {"suite": "swarm", "quick": quick, "full": full, "machine": info, "whole_run": cells,
                           "whole_run_runs": runs, "realtime": rt, "capacity_250Hz": cap, "targets": targets})  # fmt: skip
    return 0
