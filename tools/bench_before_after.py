"""The lockstep paper swarm of two checkouts, alternating (a before/after comparison for a change that
must not slow the swarm): ``rdv-mav swarm --clock lockstep --no-disturbances`` at 100 and 250 Hz, whole
run and the lockstep part (the SITL's realtime factor since release), medians. Each checkout needs its
own venv (``python3 -m venv .venv && .venv/bin/pip install -e .``).

    python tools/bench_before_after.py BEFORE_CHECKOUT AFTER_CHECKOUT [--runs 4] [--duration 30]
"""

import argparse
import json
import logging
import statistics
from pathlib import Path

from rdv_mav.bench.lockstep import whole_run

log = logging.getLogger("bench_before_after")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--duration", type=float, default=30.0)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    sides = {"before": a.before.resolve(), "after": a.after.resolve()}
    rows: dict[str, dict[int, list[dict]]] = {k: {100: [], 250: []} for k in sides}
    for k in range(a.runs):
        order = ["before", "after"] if k % 2 == 0 else ["after", "before"]
        for name in order:
            root = sides[name]
            for rate in (100, 250):
                r = whole_run(rate, a.duration, python=str(root / ".venv" / "bin" / "python"),
                              config=root / "configs" / "paper_table1.toml", cwd=root)  # fmt: skip
                rows[name][rate].append(r)
                log.info("%s %d Hz: whole %.2fx, lockstep %.2fx, load %.2f", name, rate, r["whole_run_speedup"],
                         r["lockstep_speedup"], r["loadavg_1min_before"])  # fmt: skip
    out = {}
    for name, by_rate in rows.items():
        for rate, rs in by_rate.items():
            w = [r["whole_run_speedup"] for r in rs]
            ls = [r["lockstep_speedup"] for r in rs]
            out[f"{name}_{rate}Hz"] = {"whole_median": statistics.median(w), "lockstep_median": statistics.median(ls),
                                       "lockstep_range": [min(ls), max(ls)], "runs": len(rs)}  # fmt: skip
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
