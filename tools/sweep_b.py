#!/usr/bin/env python3
"""Time to rendezvous against the consensus parameter b (docs/decisions.md, D4).

    python tools/sweep_b.py [CONFIG] [--values 1.01 1.1 1.5 2 3] [--duration 400]

Runs the in-process simulator without disturbances for each b and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import sys

from rdv_mav.config import ConfigError
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/paper_table1.toml")
    ap.add_argument("--values", type=float, nargs="+", default=[1.01, 1.1, 1.5, 2.0, 3.0])
    ap.add_argument("--duration", type=float, default=400.0)
    args = ap.parse_args()
    print("| b | time to rendezvous (s) | final spread (m) | group speed (m/s) | peak spread (m) |")
    print("|---|---|---|---|---|")
    for b in args.values:
        try:
            sc = load_scenario(args.config, [f"controller.b={b}"])
        except ConfigError as e:
            print(f"sweep_b: {e}", file=sys.stderr)
            return 2
        s = FixedStepSimulator(sc, disturbances=False).run(args.duration).summary
        ttr = s["time_to_rendezvous_s"]
        print(f"| {b:g} | {ttr if ttr is None else f'{ttr:.1f}'} | {s['max_pairwise_distance_m']:.2e} | "
              f"{s['group_speed_mps']:.2f} | {s['peak_spread_m']:.1f} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
