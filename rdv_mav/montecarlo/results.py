"""Trial records, the results folder (written incrementally, resumable) and the study summary.

Definitions (docs/montecarlo.md):

- **converged**: no NaN/inf, and the max pairwise distance is below
  ``metrics.rendezvous_tolerance_m`` from ``time_to_rendezvous_s`` to the end of the run, with
  ``t_final_s - time_to_rendezvous_s ≥ montecarlo.min_hold_s`` (a spread that only dips below
  the tolerance in the last samples does not count).
- **min thrust margin**: ``min(min_thrust_N, vehicle.max_thrust_N - max_thrust_N)``, the
  closest the thrust came to either end of its range ``[0, u_max]`` over all vehicles and
  ticks, N. ``≤ 0`` means the thrust saturated.
- **convergence rate**: converged / trials run (rejected trials, whose graph could not be
  drawn, are excluded and counted), with a Wilson score interval.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rdv_mav.config.outdir import write_json_atomic
from rdv_mav.config.scenario import Scenario
from rdv_mav.scenarios.generate import Generated
from rdv_mav.scenarios.initial_conditions import tilt_rad

CSV_COLUMNS = (
    "trial", "seed", "status", "graph", "n_vehicles", "n_edges", "max_degree", "min_weight_N", "max_weight_N",
    "graph_draws", "n_inverted", "n_upside_down_draws", "max_tilt_deg", "mean_tilt_deg", "initial_spread_m",
    "max_initial_speed_mps", "converged", "time_to_rendezvous_s", "final_spread_m", "peak_spread_m",
    "common_speed_mps", "final_speed_spread_mps", "min_thrust_N", "max_thrust_N", "min_thrust_margin_N",
    "nan_time_s", "diagnosis", "engine",
)  # fmt: skip
SPREAD_EVERY_S = 5.0  # resolution of the spread curve kept in results.jsonl
STATUSES = ("ok", "rejected", "error")


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for ``k`` successes in ``n`` trials (95 % for the default ``z``)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _f(x: Any) -> float | None:
    return None if x is None else float(x)


def initial_summary(sc: Scenario) -> dict[str, Any]:
    """Initial-condition columns: tilt of the thrust axis from world down (0° level, 180° upside
    down), vehicles tilted beyond 90° ("inverted"), initial spread and fastest vehicle."""
    q = np.array([v.quaternion_wxyz for v in sc.vehicles], dtype=float)
    x = np.array([v.position_m for v in sc.vehicles], dtype=float)
    v = np.array([v.velocity_mps for v in sc.vehicles], dtype=float)
    tilt = np.degrees(tilt_rad(q))
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=-1))
    return {
        "n_inverted": int((tilt > 90.0).sum()),
        "max_tilt_deg": float(tilt.max()),
        "mean_tilt_deg": float(tilt.mean()),
        "initial_spread_m": float(d.max()),
        "max_initial_speed_mps": float(np.linalg.norm(v, axis=1).max()),
        "quaternions_wxyz": [[float(c) for c in qq] for qq in q],
    }


def graph_summary(gen: Generated, sc: Scenario) -> dict[str, Any]:
    w = [a for i in range(sc.n) for a in sc.weights[i][i + 1 :] if a > 0]
    deg = [len(sc.neighbours(i)) for i in range(sc.n)]
    return {
        "graph": gen.graph.kind if gen.graph is not None else "given",
        "n_vehicles": sc.n,
        "n_edges": len(w),
        "max_degree": max(deg),
        "min_weight_N": min(w),
        "max_weight_N": max(w),
        "graph_draws": gen.draws,
        "n_upside_down_draws": sum(k == "upside_down" for k in gen.attitude_kinds),
    }


def diagnose(rec: dict[str, Any], spread_t: np.ndarray, spread: np.ndarray, tolerance_m: float, u_max: float) -> str:
    """Why a trial did not converge, from its spread curve and thrust range (heuristic; the
    explanations in docs/montecarlo.md come from looking at the trajectories)."""
    if rec.get("nan_time_s") is not None or rec.get("status") != "ok":
        return f"nan: NaN/inf at t = {rec.get('nan_time_s')} s"
    margin = rec.get("min_thrust_margin_N")
    sat = margin is not None and margin <= 1e-9
    ttr = rec.get("time_to_rendezvous_s")
    t_end = float(spread_t[-1])
    if ttr is not None:
        return f"duration: below {tolerance_m:g} m only for the last {t_end - ttr:.1f} s" + ("; thrust saturated" if sat else "")
    if sat:
        return f"saturation: thrust reached a limit (margin {margin:.3g} N, u_max {u_max:g} N)"
    # The spread of a converging trial oscillates (underdamped consensus modes), so compare its
    # envelope: the maximum over the third quarter of the run against the maximum over the last.
    k2, k3 = (int(np.searchsorted(spread_t, f * t_end)) for f in (0.5, 0.75))
    a, b = float(spread[k2 : k3 + 1].max()), float(spread[k3:].max())
    if b < 0.7 * a:
        return f"duration: spread still decreasing (max {a:.3g} m in the third quarter, {b:.3g} m in the last)"
    return f"stalled: spread not decreasing (max {a:.3g} m in the third quarter, {b:.3g} m in the last)"


def make_record(
    index: int,
    seed: int,
    gen: Generated,
    sc: Scenario,
    outcome: Any,
    *,
    min_hold_s: float,
    engine: str,
) -> dict[str, Any]:
    """One row (all CSV columns plus the attitudes and a coarse spread curve for results.jsonl)."""
    s = outcome.summary
    nan = bool(s.get("nan_detected"))
    ttr = _f(s.get("time_to_rendezvous_s"))
    t_final = _f(s.get("t_final_s"))
    converged = (not nan) and ttr is not None and t_final is not None and t_final - ttr >= min_hold_s
    u_max = sc.vehicle.max_thrust_N
    lo, hi = _f(s.get("min_thrust_N")), _f(s.get("max_thrust_N"))
    margin = None if lo is None or hi is None else min(lo, u_max - hi)
    spread_t = np.asarray(outcome.spread_t, dtype=float)
    spread = np.asarray(outcome.spread, dtype=float)
    rec: dict[str, Any] = {
        "trial": int(index),
        "seed": int(seed),
        "status": "ok",
        **graph_summary(gen, sc),
        **initial_summary(sc),
        "converged": bool(converged),
        "time_to_rendezvous_s": ttr,
        "final_spread_m": _f(s.get("max_pairwise_distance_m")),
        "peak_spread_m": _f(s.get("peak_spread_m")),
        "common_speed_mps": _f(s.get("group_speed_mps")),
        "final_speed_spread_mps": _f(s.get("max_pairwise_speed_mps")),
        "min_thrust_N": lo,
        "max_thrust_N": hi,
        "min_thrust_margin_N": margin,
        "nan_time_s": _f(s.get("nan_time_s")),
        "t_final_s": t_final,
        "diagnosis": "",
        "engine": str(s.get("engine", engine)),
    }
    if spread_t.size:
        grid = np.arange(0.0, spread_t[-1] + 1e-9, SPREAD_EVERY_S)
        idx = np.minimum(np.searchsorted(spread_t, grid), len(spread_t) - 1)
        rec["spread_curve"] = {"every_s": SPREAD_EVERY_S, "m": [float(c) for c in spread[idx]]}
    if not converged:
        rec["diagnosis"] = diagnose(rec, spread_t, spread, sc.rendezvous_tolerance_m, u_max) if spread_t.size else "nan"
    return rec


def failed_record(index: int, seed: int, status: str, reason: str, engine: str) -> dict[str, Any]:
    """A trial that could not be built (``"rejected"``: its graph or weights were refused) or
    whose engine call raised (``"error"``: re-run on resume)."""
    rec = {c: None for c in CSV_COLUMNS}
    rec.update(trial=int(index), seed=int(seed), status=status, converged=False, diagnosis=reason, engine=engine)
    return rec


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def csv_lines(records: Iterable[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for r in records:
        w.writerow([_cell(r.get(c)) for c in CSV_COLUMNS])
    return buf.getvalue()


class ResultsStore:
    """``DIR/results.jsonl`` (source of truth, one JSON object per finished trial), ``DIR/results.csv``
    (the table) and ``DIR/manifest.json`` (what the results depend on).

    Every chunk is appended and fsync'ed as it arrives, so a run stopped at any point (SIGINT,
    SIGKILL, power loss) loses at most the chunks in flight; a torn last line is cut on reopen.
    """

    def __init__(self, out: str | Path, identity: dict[str, Any], name: str) -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.jsonl = self.out / "results.jsonl"
        self.csv = self.out / "results.csv"
        man = self.out / "manifest.json"
        if man.exists():
            try:
                old = json.loads(man.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise StoreMismatch(f"{man}: unreadable ({e}); delete the folder or choose another --out") from None
            for k, v in identity.items():
                if old.get("identity", {}).get(k) != v:
                    raise StoreMismatch(
                        f"{self.out}: holds results of another study ({k} = {old.get('identity', {}).get(k)!r} there, "
                        f"{v!r} now); resume with the same config, seed, duration, disturbances and engine, or choose another --out"
                    )
        else:
            write_json_atomic(man, {"name": name, "identity": identity})
        self.records: dict[int, dict[str, Any]] = {}
        self._load()
        self._rewrite_csv()
        self._fj = open(self.jsonl, "a", encoding="utf-8")
        self._fc = open(self.csv, "a", encoding="utf-8", newline="")

    def _load(self) -> None:
        if not self.jsonl.exists():
            return
        data = self.jsonl.read_bytes()
        lines = data.splitlines(keepends=True)
        rows = []
        for line in lines:
            if not line.endswith(b"\n"):
                break  # a write cut short
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                break
            if isinstance(r, dict) and isinstance(r.get("trial"), int):
                rows.append(r)
        # A chunk is kept only whole and without "error" rows (the batched engine's last bits depend
        # on which trials were integrated together): otherwise all its trials run again.
        count: dict[tuple[int, int], int] = {}
        failed: set[tuple[int, int]] = set()
        for r in rows:
            c = r.get("chunk")
            if isinstance(c, list) and len(c) == 2:
                count[(c[0], c[1])] = count.get((c[0], c[1]), 0) + 1
                if r.get("status") == "error":
                    failed.add((c[0], c[1]))
        kept = []
        for r in rows:
            c = r.get("chunk")
            key = (c[0], c[1]) if isinstance(c, list) and len(c) == 2 else None
            whole = key is None or (count[key] == key[1] and key not in failed)
            if whole and r.get("status") in ("ok", "rejected") and r["trial"] not in self.records:
                self.records[r["trial"]] = r
                kept.append(r)
        if len(kept) != len(lines):
            self._rewrite_jsonl(kept)  # in file order: what was kept is a prefix-preserving subset

    def _rewrite_jsonl(self, recs: Sequence[dict[str, Any]]) -> None:
        tmp = self.jsonl.with_suffix(".jsonl.tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in recs), encoding="utf-8")
        os.replace(tmp, self.jsonl)

    def _rewrite_csv(self) -> None:
        tmp = self.csv.with_suffix(".csv.tmp")
        tmp.write_text(",".join(CSV_COLUMNS) + "\n" + csv_lines(self.records[k] for k in sorted(self.records)), encoding="utf-8")
        os.replace(tmp, self.csv)

    @property
    def done(self) -> set[int]:
        return set(self.records)

    def append(self, recs: Sequence[dict[str, Any]]) -> None:
        """Store finished trials (``"error"`` rows go to results.jsonl only, and are retried on resume)."""
        new = [r for r in recs if r["trial"] not in self.records]
        self._fj.write("".join(json.dumps(r) + "\n" for r in new))
        self._fj.flush()
        os.fsync(self._fj.fileno())
        keep = [r for r in new if r["status"] in ("ok", "rejected")]
        self._fc.write(csv_lines(keep))
        self._fc.flush()
        os.fsync(self._fc.fileno())
        for r in keep:
            self.records[r["trial"]] = r

    def close(self, sort: bool = True) -> None:
        self._fj.close()
        self._fc.close()
        if sort:
            self._rewrite_csv()


class StoreMismatch(ValueError):
    """The output folder holds another study's results."""


def _stats(xs: Sequence[float]) -> dict[str, float] | None:
    if not xs:
        return None
    a = np.asarray(xs, dtype=float)
    return {
        "min": float(a.min()),
        "p05": float(np.percentile(a, 5)),
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def _rate(recs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    n = len(recs)
    k = sum(bool(r["converged"]) for r in recs)
    lo, hi = wilson_interval(k, n)
    return {"trials": n, "converged": k, "rate": (k / n) if n else None, "wilson95": [lo, hi]}


def group_key(recs: Sequence[dict[str, Any]]) -> str:
    """What to break the convergence rate down by: the graph kind when several were drawn, else
    the vehicle count when it varies, else the number of initially inverted vehicles."""
    if len({r["graph"] for r in recs}) > 1:
        return "graph"
    if len({r["n_vehicles"] for r in recs}) > 1:
        return "n_vehicles_bin"
    return "n_inverted"


def group_value(r: dict[str, Any], key: str) -> Any:
    if key == "n_vehicles_bin":
        lo = 10 * (int(r["n_vehicles"]) // 10)
        return f"{lo}-{lo + 9}"
    return r[key]


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The study summary (summary.json): rates with Wilson 95 % intervals, overall and by group,
    distributions of the outcome columns, and the non-converged trials with their diagnosis."""
    ok = [r for r in records if r["status"] == "ok"]
    rejected = [r for r in records if r["status"] == "rejected"]
    out: dict[str, Any] = {
        "trials_recorded": len(records),
        "trials_run": len(ok),
        "trials_rejected": len(rejected),
        "rejections": [{"trial": r["trial"], "seed": r["seed"], "reason": r["diagnosis"]} for r in rejected[:20]],
        "overall": _rate(ok),
    }
    if not ok:
        return out
    key = group_key(ok)
    groups: dict[Any, list[dict[str, Any]]] = {}
    for r in ok:
        groups.setdefault(group_value(r, key), []).append(r)
    out["by"] = key
    out["groups"] = {str(g): _rate(groups[g]) for g in sorted(groups, key=lambda v: (str(type(v)), v))}
    conv = [r for r in ok if r["converged"]]
    out["time_to_rendezvous_s"] = _stats([r["time_to_rendezvous_s"] for r in conv])
    out["peak_spread_m"] = _stats([r["peak_spread_m"] for r in ok])
    out["final_spread_m"] = _stats([r["final_spread_m"] for r in ok])
    out["common_speed_mps"] = _stats([r["common_speed_mps"] for r in ok])
    out["min_thrust_margin_N"] = _stats([r["min_thrust_margin_N"] for r in ok if r["min_thrust_margin_N"] is not None])
    out["n_vehicles"] = _stats([r["n_vehicles"] for r in ok])
    out["n_inverted"] = _stats([r["n_inverted"] for r in ok])
    out["not_converged"] = [
        {k: r[k] for k in ("trial", "seed", "graph", "n_vehicles", "n_inverted", "final_spread_m", "diagnosis")}
        for r in ok
        if not r["converged"]
    ]
    return out


def worst(records: Sequence[dict[str, Any]], k: int) -> list[dict[str, Any]]:
    """The ``k`` worst run trials: non-converged first (largest final spread first), then the
    slowest to converge."""
    ok = [r for r in records if r["status"] == "ok"]

    def badness(r: dict[str, Any]) -> tuple[int, float]:
        if not r["converged"]:
            return (1, r["final_spread_m"] if r["final_spread_m"] is not None else math.inf)
        return (0, r["time_to_rendezvous_s"])

    return sorted(ok, key=badness, reverse=True)[:k]
