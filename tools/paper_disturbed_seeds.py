"""The disturbed paper run over many seeds: what `rdv-mav simulate configs/paper_table1.toml` gives
(Table I, the paper's disturbances on, 400 s) for disturbance seeds ``--seeds``, in-process, one
seed after another in this one process (no pool: the machine is shared).

Writes a JSON results file (one record per seed, the distribution, the command, the machine and
the date) and a short Markdown summary beside it:

    .venv/bin/python tools/paper_disturbed_seeds.py --seeds 1-25 \
        --out docs/results/paper_disturbed_seeds.json

Each seed is exactly ``rdv-mav simulate configs/paper_table1.toml --seed S`` (same scenario, same
simulator, same summary fields); ``tests/simulation/test_paper_disturbed_seeds.py`` re-runs one seed and
checks it against this file, and checks the README's figures against the file.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdv_mav.bench.core import machine_info  # noqa: E402
from rdv_mav.scenarios.load import load_scenario  # noqa: E402
from rdv_mav.simulation import FixedStepSimulator, pairwise_max  # noqa: E402

CONFIG = ROOT / "configs" / "paper_table1.toml"
LATE_FROM_S = 200.0  # "late" window for the band the spread and the group speed stay in


def parse_seeds(text: str) -> list[int]:
    """``"1-25"``, ``"1,7,9"`` or a mix (``"1-5,9"``)."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


def run_seed(seed: int, duration_s: float | None = None, config: Path = CONFIG) -> dict:
    """One disturbed run; the record stored per seed in the results file."""
    sc = load_scenario(config)
    res = FixedStepSimulator(sc, seed=seed, disturbances=True).run(duration_s)
    s = res.summary
    spread = pairwise_max(res.x)
    group_speed = np.linalg.norm(res.v.mean(axis=1), axis=1)
    late = res.t >= min(LATE_FROM_S, 0.5 * res.t[-1])
    return {
        "seed": seed,
        "t_final_s": s["t_final_s"],
        "final_spread_m": s["max_pairwise_distance_m"],
        "final_group_speed_mps": s["group_speed_mps"],
        "final_max_pairwise_speed_mps": s["max_pairwise_speed_mps"],
        "late_spread_min_m": float(spread[late].min()),
        "late_spread_max_m": float(spread[late].max()),
        "late_group_speed_min_mps": float(group_speed[late].min()),
        "late_group_speed_max_mps": float(group_speed[late].max()),
        "peak_vehicle_speed_mps": float(np.linalg.norm(res.v, axis=2).max()),
        "nan_detected": s["nan_detected"],
        "wall_time_s": s["wall_time_s"],
    }


def stats(values: list[float]) -> dict:
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()),
            "p10": float(np.percentile(a, 10)), "p90": float(np.percentile(a, 90)), "n": int(a.size)}  # fmt: skip


def distribution(records: list[dict]) -> dict:
    keys = ("final_spread_m", "final_group_speed_mps", "final_max_pairwise_speed_mps", "late_spread_max_m",
            "late_group_speed_min_mps", "late_group_speed_max_mps", "peak_vehicle_speed_mps")  # fmt: skip
    return {k: stats([r[k] for r in records]) for k in keys}


def markdown(doc: dict, json_name: str) -> str:
    d = doc["distribution"]
    fs, gs = d["final_spread_m"], d["final_group_speed_mps"]
    rows = "\n".join(
        f"| {r['seed']} | {r['final_spread_m']:.2f} | {r['final_group_speed_mps']:.2f} | "
        f"{r['late_spread_min_m']:.2f}–{r['late_spread_max_m']:.2f} | "
        f"{r['late_group_speed_min_mps']:.2f}–{r['late_group_speed_max_mps']:.2f} |"
        for r in doc["seeds"]
    )
    m = doc["machine"]
    return f"""# The disturbed paper run over {fs['n']} seeds

`rdv-mav simulate configs/paper_table1.toml --seed S` (Table I, the paper's disturbances, {doc['duration_s']:g} s,
in-process) for seeds {doc['seeds_spec']}. Written by

```sh
{doc['command']}
```

into `{json_name}` (every number below is in that file). {doc['date']}, {m['cpu']} ({m['cores']} cores),
Python {m['python']}, numpy {m['numpy']}, one process, {doc['wall_time_s']:.0f} s of wall time.

| at t = {doc['duration_s']:g} s | median | range | p10–p90 |
|---|---|---|---|
| max pairwise distance (final spread) | **{fs['median']:.2f} m** | {fs['min']:.2f}–{fs['max']:.2f} m | {fs['p10']:.2f}–{fs['p90']:.2f} m |
| group speed (mean velocity) | **{gs['median']:.2f} m/s** | {gs['min']:.2f}–{gs['max']:.2f} m/s | {gs['p10']:.2f}–{gs['p90']:.2f} m/s |

From t = {doc['late_from_s']:g} s on, the spread stays below {d['late_spread_max_m']['max']:.2f} m in every seed (median of
the per-seed maxima {d['late_spread_max_m']['median']:.2f} m) and the group speed stays within
{d['late_group_speed_min_mps']['min']:.2f}–{d['late_group_speed_max_mps']['max']:.2f} m/s. The seed is the disturbance
seed alone: the initial state and the graph are Table I's in every run. The spread is set by the noise
and the constant gyro bias (docs/decisions.md D5), so one seed is not evidence: the README quotes the
median and the range.

| seed | final spread (m) | group speed (m/s) | spread, t ≥ {doc['late_from_s']:g} s (m) | group speed, t ≥ {doc['late_from_s']:g} s (m/s) |
|---|---|---|---|---|
{rows}
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1-25", help="seeds, e.g. 1-25 or 1,7,9 (default 1-25)")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the config's, 400 s)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "paper_disturbed_seeds.json"),
                    help="results JSON (a .md summary is written beside it)")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    if len(seeds) < 1:
        ap.error("no seeds")
    duration = load_scenario(CONFIG).simulation.duration_s if args.duration is None else args.duration
    info = machine_info()
    print(f"{len(seeds)} seeds x {duration:g} s, one process; {info['cpu']}, load {info['loadavg_1min']:.2f}", file=sys.stderr)
    t0 = time.perf_counter()
    records = []
    for k, seed in enumerate(seeds):
        r = run_seed(seed, duration)
        records.append(r)
        done = time.perf_counter() - t0
        eta = done / (k + 1) * (len(seeds) - k - 1)
        print(f"[seeds] {k + 1}/{len(seeds)} seed {seed}: final spread {r['final_spread_m']:.3f} m, group speed "
              f"{r['final_group_speed_mps']:.3f} m/s ({r['wall_time_s']:.0f} s; ETA {eta:.0f} s)", file=sys.stderr, flush=True)  # fmt: skip
    wall = time.perf_counter() - t0
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rel = out.resolve().relative_to(ROOT) if out.resolve().is_relative_to(ROOT) else out
    cmd = f".venv/bin/python tools/paper_disturbed_seeds.py --seeds {args.seeds} --out {rel}"
    if args.duration is not None:
        cmd += f" --duration {args.duration:g}"
    doc = {
        "what": "rdv-mav simulate configs/paper_table1.toml --seed S (disturbances on), in-process",
        "config": "configs/paper_table1.toml",
        "duration_s": duration,
        "late_from_s": min(LATE_FROM_S, 0.5 * duration),
        "seeds_spec": args.seeds,
        "command": cmd,
        "date": _dt.date.today().isoformat(),
        "machine": {**info, "numpy": np.__version__},
        "wall_time_s": wall,
        "distribution": distribution(records),
        "seeds": records,
    }
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(out)
    md = out.with_suffix(".md")
    md.write_text(markdown(doc, out.name))
    d = doc["distribution"]
    print(f"final spread median {d['final_spread_m']['median']:.2f} m (range {d['final_spread_m']['min']:.2f}–"
          f"{d['final_spread_m']['max']:.2f}), group speed median {d['final_group_speed_mps']['median']:.2f} m/s (range "
          f"{d['final_group_speed_mps']['min']:.2f}–{d['final_group_speed_mps']['max']:.2f}); wrote {out} and {md}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
