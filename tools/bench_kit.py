"""Wall time of the kit's examples in lockstep (issue 23: well under a second per simulated 10 s).

Owns nothing but the measurement: runs each lockstep scenario of examples/testing/ ``--runs``
times in this process and prints, per scenario, the median wall seconds per simulated 10 s and the
machine's load average before and after. A benchmark, not a test: nothing here asserts a speed.

    python tools/bench_kit.py --runs 5 [--profile out.prof]
"""

from __future__ import annotations

import argparse
import cProfile
import logging
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(__file__).resolve().parents[1]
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds timed per run")
    ap.add_argument("--profile", help="write a cProfile of one px4 run here")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("rdv_mav.testing").setLevel(logging.WARNING)
    if a.profile:
        cProfile.runctx("_px4_burst_loss(a.seconds)", globals(), {"a": a, "_px4_burst_loss": _px4_burst_loss},
                        a.profile)  # fmt: skip
        log.info("profile written to %s", a.profile)
        return 0
    load0 = os.getloadavg()
    for name, fn in SCENARIOS.items():
        walls = [fn(a.seconds) for _ in range(a.runs)]
        per10 = [w * 10.0 / a.seconds for w in walls]
        log.info("%-32s median %.3f s per simulated 10 s (min %.3f, max %.3f, %d runs)", name,
                 statistics.median(per10), min(per10), max(per10), a.runs)  # fmt: skip
    log.info("load average before %s, after %s (%d cores)", " ".join(f"{x:.2f}" for x in load0),
             " ".join(f"{x:.2f}" for x in os.getloadavg()), os.cpu_count() or 0)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
