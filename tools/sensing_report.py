"""The relative-sensing results page from the study logs (docs/results/sensing.md, its figure and JSON):
the per-seed rows of tools/sensing_study.py (``seed N: {...}`` / ``ROW {...}`` lines) and the rows of
tools/sensing_degradation.py (``ROW {...}``).

    .venv/bin/python tools/sensing_report.py --seeds /tmp/seeds.log --degradation /tmp/deg.log \
        --json docs/results/sensing.json --figure docs/figures/sensing_seeds.png
"""

from __future__ import annotations

import argparse
import ast
import json
import logging
from pathlib import Path

log = logging.getLogger("sensing_report")


def seed_rows(paths: list[Path]) -> dict[int, dict]:
    """Every seed's row (the ``ROW`` JSON where there is one, else the ``seed N:`` dict)."""
    rows: dict[int, dict] = {}
    for p in paths:
        for line in p.read_text().splitlines():
            if line.startswith("ROW "):
                r = json.loads(line[4:])
                rows[r["seed"]] = r
            elif line.startswith("seed ") and ": {" in line:
                r = ast.literal_eval(line.split(": ", 1)[1])
                rows.setdefault(r["seed"], r)
    return dict(sorted(rows.items()))


def degradation_rows(paths: list[Path]) -> list[dict]:
    out = []
    for p in paths:
        out += [json.loads(line[4:]) for line in p.read_text().splitlines() if line.startswith("ROW ")]
    return out


def figure(rows: dict[int, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    seeds = list(rows)
    sh = [rows[s].get("final_spread_shared_m") for s in seeds]
    re = [rows[s].get("final_spread_relative_m") for s in seeds]
    x = range(len(seeds))
    ax[0].semilogy([k - 0.15 for k in x], sh, "o", label="shared frame")
    ax[0].semilogy([k + 0.15 for k in x], re, "s", label="relative (ideal, 50 Hz, 50 ms, 5 cm, 0.01 rad, pose only)")
    ax[0].set_xticks(list(x), [str(s) for s in seeds])
    ax[0].set_xlabel("seed")
    ax[0].set_ylabel("final spread (max pairwise distance), m")
    ax[0].legend(fontsize=7)
    for s in seeds:
        r = rows[s]
        for key, style in (("spread_shared_m_at", "-"), ("spread_relative_m_at", "--")):
            if key in r:
                ts = sorted(r[key], key=float)
                ax[1].semilogy([float(t) for t in ts], [r[key][t] for t in ts], style, lw=1,
                               label=f"seed {s} {'shared' if 'shared' in key else 'relative'}")  # fmt: skip
    ax[1].set_xlabel("t, s")
    ax[1].set_ylabel("spread, m")
    ax[1].legend(fontsize=6, ncol=2)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle("Disturbed paper scenario (Table I, the paper's disturbances incl. the 0.1 rad/s gyro bias), in-process",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=Path, nargs="*", default=[])
    ap.add_argument("--degradation", type=Path, nargs="*", default=[])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--figure", type=Path)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    rows = seed_rows(a.seeds)
    deg = degradation_rows(a.degradation)
    a.json.write_text(json.dumps({"seeds": list(rows.values()), "degradation": deg}, indent=1) + "\n")
    if a.figure and rows:
        figure(rows, a.figure)
    for s, r in rows.items():
        log.info("| %d | %s | %s |", s, r.get("final_spread_shared_m"), r.get("final_spread_relative_m"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
