"""Wall time of the kit's examples in lockstep (issue 23: well under a second per simulated 10 s).

Owns nothing but the measurement: runs each lockstep scenario of examples/testing/ ``--runs``
times in this process and prints, per scenario, the median wall seconds per simulated 10 s and the
machine's load average before and after. A benchmark, not a test: nothing here asserts a speed.

    python tools/bench_kit.py --runs 5 [--profile out.prof]
    python tools/bench_kit.py --runs 5 --baseline /path/to/other/checkout   # side by side, alternating

``--baseline``: each run of each scenario in a fresh process, this checkout's and the other's
(``PYTHONPATH`` pointing at it, its examples) alternating, so both see the same load.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import logging
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(os.environ.get("BENCH_KIT_ROOT", Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(ROOT / "examples" / "testing"))

log = logging.getLogger("bench_kit")


def _px4_burst_loss(seconds: float) -> float:
    import test_my_offboard_client as ex

    from rdv_mav.testing import Sim

    with Sim(personality="px4", seed=1) as sim:
        ex.start(sim)
        sim.link(1).set(burst_loss=0.2, burst_length=4)
        t0 = time.perf_counter()
        sim.advance(seconds)
        return time.perf_counter() - t0


def _ardupilot_guided(seconds: float) -> float:
    import test_my_ardupilot_guided as ex

    from rdv_mav.testing import Sim

    with Sim(personality="ardupilot", seed=1) as sim:
        ex.start(sim)
        t0 = time.perf_counter()
        sim.advance(seconds)
        return time.perf_counter() - t0


def _idle_px4(seconds: float) -> float:
    """The kit alone: default telemetry to a client that drains it, no setpoints."""
    from rdv_mav.testing import Sim

    with Sim(personality="px4", seed=1) as sim:
        conn = sim.connect(1)
        sim.every(0.02, lambda t: [None for _ in iter(lambda: conn.recv_match(blocking=False), None)])
        t0 = time.perf_counter()
        sim.advance(seconds)
        return time.perf_counter() - t0


SCENARIOS = {"px4 offboard, 20 % burst loss": _px4_burst_loss, "ardupilot GUIDED": _ardupilot_guided,
             "px4 telemetry only": _idle_px4}  # fmt: skip


def _one(root: Path, name: str, seconds: float) -> float:
    """One run of scenario ``name`` with the code of checkout ``root``, in a fresh process."""
    env = {**os.environ, "PYTHONPATH": str(root), "BENCH_KIT_ROOT": str(root)}
    out = subprocess.run([sys.executable, __file__, "--one", name, "--seconds", str(seconds)], env=env, cwd=root,
                         check=True, capture_output=True, text=True).stdout  # fmt: skip
    return float(json.loads(out.strip().splitlines()[-1])["wall_s"])


def _report(name: str, walls: list[float], seconds: float) -> None:
    per10 = [w * 10.0 / seconds for w in walls]
    log.info("%-40s median %.3f s per simulated 10 s (min %.3f, max %.3f, %d runs)", name,
             statistics.median(per10), min(per10), max(per10), len(walls))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds timed per run")
    ap.add_argument("--profile", help="write a cProfile of one px4 run here")
    ap.add_argument("--baseline", type=Path, help="another checkout: its runs alternate with this one's")
    ap.add_argument("--one", choices=list(SCENARIOS), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("rdv_mav.testing").setLevel(logging.WARNING)
    if a.one:
        print(json.dumps({"wall_s": SCENARIOS[a.one](a.seconds)}))  # noqa: T201 - read by the parent process
        return 0
    if a.profile:
        cProfile.runctx("_px4_burst_loss(a.seconds)", globals(), {"a": a, "_px4_burst_loss": _px4_burst_loss},
                        a.profile)  # fmt: skip
        log.info("profile written to %s", a.profile)
        return 0
    load0 = os.getloadavg()
    if a.baseline:
        sides = {"baseline": a.baseline.resolve(), "this": ROOT}
        for name in SCENARIOS:
            walls: dict[str, list[float]] = {k: [] for k in sides}
            for k in range(a.runs):
                for side in (("baseline", "this") if k % 2 == 0 else ("this", "baseline")):
                    walls[side].append(_one(sides[side], name, a.seconds))
            for side in sides:
                _report(f"{name} [{side}]", walls[side], a.seconds)
    else:
        for name, fn in SCENARIOS.items():
            _report(name, [fn(a.seconds) for _ in range(a.runs)], a.seconds)
    log.info("load average before %s, after %s (%d cores)", " ".join(f"{x:.2f}" for x in load0),
             " ".join(f"{x:.2f}" for x in os.getloadavg()), os.cpu_count() or 0)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
