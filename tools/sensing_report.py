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
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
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


def degradation_rows(paths: list[Path], duration: float) -> list[dict]:
    """Every row, with its verdict against the shared-frame row of the same log."""
    from sensing_degradation import verdict

    out = []
    for p in paths:
        rows = [json.loads(line[4:]) for line in p.read_text().splitlines() if line.startswith("ROW ")]
        shared = next(r["final_spread_m"] for r in rows if r["group"] == "shared frame")
        for r in rows:
            if r["group"] != "shared frame":
                r["verdict"] = verdict(r, shared, duration)
            r["log"] = p.name
        out += rows
    return out


def figure(rows: dict[int, dict], nobias: dict[int, dict], path: Path) -> None:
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
    nb_seeds = [s for s in nobias if s in rows or True]
    allseeds = sorted(set(seeds) | set(nb_seeds))
    pos = {s: k for k, s in enumerate(allseeds)}
    ax[0].semilogy([pos[s] + 0.3 for s in nb_seeds], [nobias[s]["final_spread_relative_m"] for s in nb_seeds], "^",
                   label="relative, gyro bias off")
    ax[0].semilogy([pos[s] for s in nb_seeds if "final_spread_shared_m" in nobias[s]],
                   [nobias[s]["final_spread_shared_m"] for s in nb_seeds if "final_spread_shared_m" in nobias[s]], "x",
                   label="shared frame, gyro bias off")  # fmt: skip
    ax[0].set_xticks(list(range(len(allseeds))), [str(s) for s in allseeds])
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
    fig.suptitle("Disturbed paper scenario (Table I, the paper's disturbances; right: with the 0.1 rad/s gyro bias), 100 s, in-process",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=Path, nargs="*", default=[])
    ap.add_argument("--seeds-nobias", type=Path, nargs="*", default=[])
    ap.add_argument("--degradation", type=Path, nargs="*", default=[])
    ap.add_argument("--duration", type=float, default=100.0, help="the degradation runs' duration")
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--figure", type=Path)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    rows = seed_rows(a.seeds)
    nobias = seed_rows(a.seeds_nobias)
    deg = degradation_rows(a.degradation, a.duration)
    a.json.write_text(json.dumps({"seeds_paper_disturbances": list(rows.values()),
                                  "seeds_gyro_bias_off": list(nobias.values()), "degradation": deg}, indent=1) + "\n")  # fmt: skip
    if a.figure and rows:
        figure(rows, nobias, a.figure)
    for s, r in rows.items():
        log.info("| %d | %s | %s |", s, r.get("final_spread_shared_m"), r.get("final_spread_relative_m"))
    for r in deg:
        log.info("| %s | %s | %s | %s |", r["log"], r["label"], r["final_spread_m"], r.get("verdict", ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
