"""``rdv-mav bench --suite lockstep``: how fast a study's MAVLink swarm runs, whole run (issue 21).

* The lockstep paper swarm (``--no-disturbances``) at 100 Hz and 250 Hz control, 5 vehicles (and
  the 20-vehicle variant of the swarm suite), timed from the start of ``rdv-mav swarm`` to its exit
  (start-up, the wall-paced warm-up, the lockstep run, scoring and figures): simulated seconds per
  wall second, beside the in-process simulator on the same scenario in the same run, and the
  lockstep part alone (the SITL's ``realtime_factor_since_release``).
* Start-up: ``rdv-mav --help`` and ``rdv-mav swarm --help``, median wall time of 11 runs each.

Alternating with another checkout (a before/after comparison) is :func:`whole_run` with that
checkout's interpreter and config path: nothing here depends on this checkout's code but the
command line.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rdv_mav.bench.core import PAPER, machine_info, machine_line, write_json
from rdv_mav.bench.swarm import in_process_speedup, n_vehicle_config, whole_run


def startup_s(argv: list[str], repeats: int = 11, python: str = sys.executable) -> float:
    """Median wall time of ``python -m rdv_mav ARGV`` (e.g. ``--help``)."""
    xs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([python, "-m", "rdv_mav", *argv], capture_output=True, timeout=120, check=True)
        xs.append(time.perf_counter() - t0)
    return statistics.median(xs)


def run_lockstep_suite(json_path: str | None = None, quick: bool = False) -> int:
    info = machine_info()
    print(machine_line(info, quick))
    start = {"rdv-mav --help": startup_s(["--help"], 3 if quick else 11),
             "rdv-mav swarm --help": startup_s(["swarm", "--help"], 3 if quick else 11)}
    print("\nstart-up, median wall time: " + ", ".join(f"{k} {v:.3f} s" for k, v in start.items()))
    rows = []
    print("\nlockstep swarm, paper scenario without disturbances, whole run (rdv-mav swarm start to exit)")
    print(f"  {'vehicles':>8} {'control':>8} {'simulated':>9} {'wall s':>7} {'whole run':>9} {'lockstep':>9} {'in-process':>11}")
    with tempfile.TemporaryDirectory() as tmp:
        for n, dur in ((5, 20.0 if quick else 300.0), (20, 10.0 if quick else 60.0)):
            config = PAPER if n == 5 else n_vehicle_config(n, Path(tmp) / f"n{n}.toml")
            for rate in (100.0, 250.0):
                row = whole_run(rate, dur, config=config, n=n)
                row["in_process_speedup"] = in_process_speedup(rate, min(dur, 60.0), config)
                rows.append(row)
                print(f"  {n:>8} {rate:>6.0f}Hz {dur:>8.0f}s {row['whole_run_wall_s']:>7.1f} {row['whole_run_speedup']:>8.2f}x "
                      f"{row['lockstep_speedup']:>8.2f}x {row['in_process_speedup']:>10.1f}x", flush=True)  # fmt: skip
    five = {r["control_rate_hz"]: r["whole_run_speedup"] for r in rows if r["vehicles"] == 5}
    targets = {"lockstep_250Hz_whole_run_ge_10x": bool(five[250.0] >= 10.0),
               "lockstep_100Hz_whole_run_ge_25x": bool(five[100.0] >= 25.0),
               "help_under_0.5s": bool(max(start.values()) < 0.5)}  # fmt: skip
    print("\ntargets (issue 21): " + ", ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in targets.items()))
    write_json(json_path, {"suite": "lockstep", "quick": quick, "machine": info, "startup_s": start, "whole_run": rows,
                           "targets": targets})  # fmt: skip
    return 0
