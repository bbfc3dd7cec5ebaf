"""The degradation table of relative sensing (docs/sensing.md "Degradation", issue 20): the disturbed
paper scenario (configs/paper_table1.toml, seed 1) in relative mode on the ``camera`` model, one
setting changed at a time from a baseline (all-round view, 200 m range, constant noise 0.05 m and
0.01 rad, the model's default 30 Hz, 30-80 ms, detection 0.95, occlusion 0.5 m), beside the shared frame. Each row says whether
the swarm converges, and if not, why: the sensing graph losing connectivity (the graph of neighbours
in use, an edge when either end weighs the other > 0), the estimator rejecting, or divergence.

    nice -n 10 .venv/bin/python tools/sensing_degradation.py --duration 100 --jobs 2 --out /tmp/degradation.json
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import time
from pathlib import Path

from sensing_study import run, scenario, spreads

log = logging.getLogger("sensing_degradation")
ALL_ROUND = "sensing.camera.cameras=[{hfov_deg=360, vfov_deg=180}]"
CONSTANT_NOISE = ["sensing.camera.position_std_m=0.05", "sensing.camera.position_std_per_m2=0",
                  "sensing.camera.attitude_std_rad=0.01", "sensing.camera.attitude_std_per_m=0"]  # fmt: skip
BASE = ["sensing.mode='relative'", "sensing.model='camera'", ALL_ROUND, "sensing.camera.max_range_m=200", *CONSTANT_NOISE]
FORWARD_HEMISPHERE = "sensing.camera.cameras=[{hfov_deg=180, vfov_deg=180}]"
FORWARD_90 = "sensing.camera.cameras=[{hfov_deg=90, vfov_deg=90}]"
CUBE = ("sensing.camera.cameras=[{hfov_deg=90, vfov_deg=90}, {rpy_deg=[0, 0, 90], hfov_deg=90, vfov_deg=90}, "
        "{rpy_deg=[0, 0, 180], hfov_deg=90, vfov_deg=90}, {rpy_deg=[0, 0, -90], hfov_deg=90, vfov_deg=90}, "
        "{rpy_deg=[0, 90, 0], hfov_deg=90, vfov_deg=90}, {rpy_deg=[0, -90, 0], hfov_deg=90, vfov_deg=90}]")  # fmt: skip

# (group, label, overrides on top of BASE)
ROWS: list[tuple[str, str, list[str]]] = [
    ("baseline", "360 x 180, 200 m, 0.05 m / 0.01 rad, else the camera defaults", []),
    ("rate", "10 Hz", ["sensing.camera.rate_hz=10"]),
    ("rate", "3 Hz", ["sensing.camera.rate_hz=3"]),
    ("rate", "1 Hz", ["sensing.camera.rate_hz=1"]),
    ("latency", "150-250 ms", ["sensing.camera.latency_min_s=0.15", "sensing.camera.latency_max_s=0.25"]),
    ("noise", "x20 (1 m, 0.2 rad)", ["sensing.camera.position_std_m=1.0", "sensing.camera.attitude_std_rad=0.2"]),
    ("noise", "the camera's range law (0.01 + 0.001 d² m, 0.005 + 0.002 d rad)",
     ["sensing.camera.position_std_m=0.01", "sensing.camera.position_std_per_m2=0.001",
      "sensing.camera.attitude_std_rad=0.005", "sensing.camera.attitude_std_per_m=0.002"]),
    ("field of view", "180 x 180 (forward hemisphere)", [FORWARD_HEMISPHERE]),
    ("field of view", "90 x 90 (one forward camera)", [FORWARD_90]),
    ("field of view", "six 90 x 90 cameras (cube)", [CUBE]),
    ("detection", "p = 0.1", ["sensing.camera.detection_probability=0.1"]),
    ("range", "20 m (the default)", ["sensing.camera.max_range_m=20"]),
]


def one(job: tuple[str, str, list[str], float, int]) -> dict:
    group, label, sets, duration, seed = job
    t0 = time.perf_counter()
    if group == "shared frame":
        res, _ = run(scenario(*sets), duration, seed=seed)
        summ = res.summary
        row = {"group": group, "label": label, "final_spread_m": summ.get("max_pairwise_distance_m"),
               "nan": summ["nan_detected"]}  # fmt: skip
    else:
        res, _ = run(scenario(*BASE, *sets, f"sensing.seed={seed}"), duration, seed=seed)
        summ = res.summary
        sens = summ["sensing"]
        nb = [r for v in sens["per_vehicle"] for r in v["neighbours"]]
        cam = sens.get("camera") or {"per_vehicle": []}
        outcomes: dict[str, int] = {}
        for c in cam["per_vehicle"]:
            for k, v in c.items():
                outcomes[k] = outcomes.get(k, 0) + v
        row = {"group": group, "label": label, "sets": sets, "final_spread_m": summ.get("max_pairwise_distance_m"),
               "nan": summ["nan_detected"], "graph": sens["graph"], "outcomes": outcomes,
               "accepted": sum(r["accepted"] for r in nb), "rejected": sum(r["rejected"] for r in nb),
               "reinits": sum(r["reinits"] for r in nb),
               "ticks_out_fraction": sum(r["ticks_out"] for r in nb) / max(1, sum(r["ticks_in_use"] + r["ticks_fading"]
                                                                                   + r["ticks_out"] for r in nb))}  # fmt: skip
    row["spread_m_at"] = spreads(res)
    row["wall_s"] = time.perf_counter() - t0
    log.info("%s / %s: spread %s", group, label, row["final_spread_m"])
    log.info("ROW %s", json.dumps(row))
    return row


def verdict(row: dict, shared_spread: float, duration: float) -> str:
    """Converges (within 2x the shared frame's final spread), or why not."""
    g = row.get("graph")
    spread = row["final_spread_m"]
    if row["nan"] or spread is None:
        return "breaks: diverged (non-finite state)"
    out = "" if g is None else f"; the sensing graph disconnected {100 * g['disconnected_ticks'] / g['ticks']:.0f} % of the time"
    if spread <= 2.0 * shared_spread:
        return "converges" + out
    if g is not None and g["last_connected_s"] is None:
        return "breaks: the sensing graph is never connected"
    if g is not None and g["last_connected_s"] < duration - 5.0:
        return f"breaks: the sensing graph loses connectivity for good after {g['last_connected_s']:.1f} s"
    if g is not None and g["disconnected_ticks"] > 0.2 * g["ticks"]:
        return f"does not converge in {duration:g} s" + out
    return f"does not converge in {duration:g} s (spread {spread / shared_spread:.1f}x the shared frame's)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--only", nargs="*", default=None, help="row labels to run (default: all)")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="an override for every run (both modes)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    rows = [r for r in ROWS if a.only is None or r[1] in a.only]
    jobs = [("shared frame", "absolute states differenced", list(a.sets), a.duration, a.seed)]
    jobs += [(g, label, [*sets, *a.sets], a.duration, a.seed) for g, label, sets in rows]
    if a.jobs > 1:
        with multiprocessing.Pool(a.jobs) as pool:
            out = list(pool.imap(one, jobs, chunksize=1))
    else:
        out = [one(j) for j in jobs]
    shared = out[0]["final_spread_m"]
    for r in out[1:]:
        r["verdict"] = verdict(r, shared, a.duration)
    a.out.write_text(json.dumps({"duration_s": a.duration, "seed": a.seed, "base": BASE, "sets": a.sets, "rows": out},
                                indent=1))  # fmt: skip
    for r in out:
        log.info("| %s | %s | %s | %s |", r["group"], r["label"], r["final_spread_m"], r.get("verdict", ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
