"""Evidence for relative sensing in the in-process simulator (docs/sensing.md, issue 20):

1. agreement: the paper scenario (configs/paper_table1.toml, Table I) without disturbances, flown in
   the shared frame and in relative mode with ``ideal`` sensors (twist on, no noise, rate = control
   rate, zero latency): the largest position difference over the whole run;
2. realistic: the disturbed paper scenario per seed in both modes, relative with the given sensor
   rate, latency and noise (pose only by default): final spread and estimator figures.

    nice -n 10 .venv/bin/python tools/sensing_study.py --duration 400 --seeds 1 2 3 --out /tmp/sensing.json
    nice -n 10 .venv/bin/python tools/sensing_study.py --skip-agreement --duration 150 --seeds $(seq 1 20) --jobs 2 \
        --set sensing.estimator.gyro_noise_psd_rad2ps=0 --out /tmp/no_gyro_term.json

``--set`` adds overrides to the relative runs (e.g. the ``camera`` model).
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import time
import tomllib
from pathlib import Path

import numpy as np

from rdv_mav.config import apply_overrides
from rdv_mav.scenarios.load import expand_and_parse
from rdv_mav.simulation import FixedStepSimulator

ROOT = Path(__file__).resolve().parents[1]
log = logging.getLogger("sensing_study")


def scenario(*sets: str):
    raw = tomllib.loads((ROOT / "configs" / "paper_table1.toml").read_text())
    raw2, keys = apply_overrides(raw, list(sets))
    return expand_and_parse(raw2, "configs/paper_table1.toml", keys)


def run(sc, duration: float, **kw) -> tuple[object, float]:
    t0 = time.perf_counter()
    res = FixedStepSimulator(sc, **kw).run(duration)
    return res, time.perf_counter() - t0


def seed_row(job: tuple[int, float, list[str], bool, list[str]]) -> dict:
    """One seed of the disturbed scenario: shared frame (unless skipped) and relative."""
    seed, duration, sets, skip_shared, both = job
    row: dict = {"seed": seed}
    if not skip_shared:
        shared, ws = run(scenario(*both), duration, seed=seed)
        row["spread_shared_m_at"] = spreads(shared)
        row.update(final_spread_shared_m=shared.summary["max_pairwise_distance_m"],
                   group_speed_shared_mps=shared.summary["group_speed_mps"], wall_shared_s=ws)
    rel, wr = run(scenario(*sets, *both, f"sensing.seed={seed}"), duration, seed=seed)
    row["spread_relative_m_at"] = spreads(rel)
    sens = rel.summary["sensing"]
    nb = [r for v in sens["per_vehicle"] for r in v["neighbours"]]
    row.update(final_spread_relative_m=rel.summary.get("max_pairwise_distance_m"),
               group_speed_relative_mps=rel.summary.get("group_speed_mps"), nan=rel.summary["nan_detected"],
               rejected=sum(r["rejected"] for r in nb), accepted=sum(r["accepted"] for r in nb),
               reinits=sum(r["reinits"] for r in nb), late=sum(r["late"] for r in nb),
               nis_mean_per_dof=float(np.mean([r["nis_mean_per_dof"] or 0.0 for r in nb])), wall_relative_s=wr,
               graph=sens["graph"], camera=sens.get("camera"))  # fmt: skip
    log.info("seed %d: %s", seed, {k: v for k, v in row.items() if k not in ("graph", "camera")})
    log.info("ROW %s", json.dumps(row))
    return row


def spreads(res, every_s: float = 10.0) -> dict[str, float]:
    """The largest pairwise distance every ``every_s`` of simulated time (the recorded samples)."""
    out = {}
    for k, t in enumerate(res.t):
        if abs(t / every_s - round(t / every_s)) < 1e-9:
            x = res.x[k]
            out[f"{t:g}"] = float(max(np.linalg.norm(x[a] - x[b]) for a in range(len(x)) for b in range(a + 1, len(x))))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=400.0)
    ap.add_argument("--seeds", type=int, nargs="*", default=[])
    ap.add_argument("--rate-hz", type=float, default=50.0)
    ap.add_argument("--latency-s", type=float, default=0.05)
    ap.add_argument("--position-std-m", type=float, default=0.05)
    ap.add_argument("--attitude-std-rad", type=float, default=0.01)
    ap.add_argument("--set", dest="sets", action="append", default=[],
                    help="an extra scenario override for the relative runs (repeatable)")
    ap.add_argument("--set-both", action="append", default=[],
                    help="an override for both modes' runs (repeatable; e.g. the disturbances)")
    ap.add_argument("--skip-shared", action="store_true", help="relative runs only")
    ap.add_argument("--jobs", type=int, default=1, help="seeds run in this many processes")
    ap.add_argument("--skip-agreement", action="store_true")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    out: dict = {"duration_s": a.duration}
    if not a.skip_agreement:
        shared, ws = run(scenario(), a.duration, disturbances=False)
        rel, wr = run(scenario("sensing.mode='relative'", "sensing.ideal.twist=true"), a.duration, disturbances=False)
        d = float(np.abs(shared.x - rel.x).max())
        out["agreement"] = {"max_position_difference_m": d, "max_velocity_difference_mps": float(np.abs(shared.v - rel.v).max()),
                            "final_spread_shared_m": shared.summary["max_pairwise_distance_m"],
                            "final_spread_relative_m": rel.summary["max_pairwise_distance_m"],
                            "wall_shared_s": ws, "wall_relative_s": wr}  # fmt: skip
        log.info("agreement: %s", out["agreement"])
    sets = ["sensing.mode='relative'", f"sensing.ideal.rate_hz={a.rate_hz}", f"sensing.ideal.latency_s={a.latency_s}",
            f"sensing.ideal.position_std_m={a.position_std_m}", f"sensing.ideal.attitude_std_rad={a.attitude_std_rad}"]  # fmt: skip
    sets += a.sets
    jobs = [(seed, a.duration, sets, a.skip_shared, a.set_both) for seed in a.seeds]
    if a.jobs > 1:
        with multiprocessing.Pool(a.jobs) as pool:
            rows = sorted(pool.imap_unordered(seed_row, jobs), key=lambda r: r["seed"])
    else:
        rows = [seed_row(j) for j in jobs]
    out["realistic"] = {"settings": sets, "rows": rows}
    if a.out:
        a.out.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
