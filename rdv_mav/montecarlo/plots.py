"""Study figures (PNG, matplotlib Agg): convergence rate with Wilson 95 % intervals, the
distribution of time to rendezvous, and the worst trials' initial attitudes."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rdv_mav.montecarlo.results import group_key, group_value, summarize, wilson_interval, worst
from rdv_mav.plotting.figure3 import require_matplotlib
from rdv_mav.scenarios.initial_conditions import thrust_axis_ned

_LABELS = {"graph": "graph", "n_vehicles_bin": "vehicles", "n_inverted": "vehicles initially inverted (tilt > 90°)"}


def plot_convergence(records: Sequence[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """Convergence rate, overall and by group, with Wilson 95 % intervals as error bars."""
    plt = require_matplotlib()
    ok = [r for r in records if r["status"] == "ok"]
    key = group_key(ok) if ok else "n_inverted"
    groups: dict[Any, list[dict[str, Any]]] = {}
    for r in ok:
        groups.setdefault(group_value(r, key), []).append(r)
    names = ["all"] + [str(g) for g in sorted(groups, key=lambda v: (str(type(v)), v))]
    sets = [ok] + [groups[g] for g in sorted(groups, key=lambda v: (str(type(v)), v))]
    rates, lo, hi, ns = [], [], [], []
    for s in sets:
        k, n = sum(bool(r["converged"]) for r in s), len(s)
        a, b = wilson_interval(k, n)
        p = k / n if n else 0.0
        rates.append(p)
        lo.append(max(0.0, p - a))  # rounding can put the bound a hair past p at k = 0 or k = n
        hi.append(max(0.0, b - p))
        ns.append(n)
    fig, ax = plt.subplots(figsize=(max(5.0, 0.8 * len(names) + 2), 3.8))
    xs = np.arange(len(names))
    ax.bar(xs, rates, color=["0.35"] + ["C0"] * (len(names) - 1))
    ax.errorbar(xs, rates, yerr=[lo, hi], fmt="none", ecolor="k", capsize=4)
    ax.set_xticks(xs, [f"{nm}\nn={n}" for nm, n in zip(names, ns)], rotation=30 if len(names) > 6 else 0, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("converged fraction")
    ax.set_xlabel(_LABELS.get(key, key))
    lo_all, hi_all = wilson_interval(sum(bool(r["converged"]) for r in ok), len(ok))
    ax.set_title((title + ": " if title else "") + f"convergence {rates[0]:.4f} (95 % Wilson [{lo_all:.4f}, {hi_all:.4f}])",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_time_to_rendezvous(records: Sequence[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """Histogram of time to rendezvous of the converged trials; the non-converged are counted in the title."""
    plt = require_matplotlib()
    ok = [r for r in records if r["status"] == "ok"]
    t = np.array([r["time_to_rendezvous_s"] for r in ok if r["converged"]], dtype=float)
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    if t.size:
        ax.hist(t, bins=min(60, max(10, int(math.sqrt(t.size)))), color="C0")
        for q, ls in ((50, "-"), (95, "--")):
            v = float(np.percentile(t, q))
            ax.axvline(v, color="k", ls=ls, lw=1, label=f"p{q} = {v:.1f} s")
        ax.legend(fontsize=8)
    ax.set_xlabel("time to rendezvous (s)")
    ax.set_ylabel("trials")
    ax.set_title((title + ": " if title else "") + f"{t.size} converged, {len(ok) - t.size} not", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_worst_attitudes(records: Sequence[dict[str, Any]], path: str | Path, k: int = 6, title: str = "") -> Path:
    """The ``k`` worst trials' initial thrust axes ``R e3``: polar plots of tilt from world down
    (radius, 0° at the centre, 180° = upside down at the rim) against the azimuth of the tilt
    (NED: 0° = north), one point per vehicle labelled with its id."""
    plt = require_matplotlib()
    bad = worst(records, k)
    cols = min(3, max(1, len(bad)))
    rows = max(1, math.ceil(len(bad) / cols))
    fig = plt.figure(figsize=(max(3.6 * cols, 7.5), 3.9 * rows + 0.9), layout="constrained")
    for m, r in enumerate(bad):
        ax = fig.add_subplot(rows, cols, m + 1, projection="polar")
        a = thrust_axis_ned(np.asarray(r["quaternions_wxyz"], dtype=float))
        tilt = np.degrees(np.arccos(np.clip(a[:, 2], -1.0, 1.0)))
        az = np.arctan2(a[:, 1], a[:, 0])
        ax.set_theta_zero_location("N")
        ax.set_theta_direction(-1)  # clockwise: east at 90°, as a compass
        up = tilt <= 90
        ax.scatter(az[up], tilt[up], c="C0", s=18, zorder=3, label="tilt <= 90° (upright side)")
        ax.scatter(az[~up], tilt[~up], c="C3", s=18, zorder=3, label="tilt > 90° (inverted)")
        ax.set_thetagrids([0, 90, 180, 270], ["N", "E", "S", "W"], fontsize=7)
        ax.set_rlabel_position(112.5)
        if len(tilt) <= 12:
            for i, (x, y) in enumerate(zip(az, tilt)):
                ax.annotate(str(i + 1), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_rmax(180)
        ax.set_rticks([45, 90, 135, 180])
        ax.tick_params(labelsize=6)
        outcome = (f"t_rdv {r['time_to_rendezvous_s']:.0f} s" if r["converged"]
                   else f"NOT converged ({(r['diagnosis'] or '').split(':')[0]})")  # fmt: skip
        ax.set_title(f"trial {r['trial']} (seed {r['seed']}), n={r['n_vehicles']}\n{outcome}", fontsize=8)
    fig.suptitle((title + ": " if title else "") + "worst trials: initial thrust axis R e3 of each vehicle (numbered), "
                 "polar: angle = azimuth of the lean, radius = tilt from down", fontsize=9)  # fmt: skip
    if bad:
        from matplotlib.lines import Line2D

        fig.legend([Line2D([], [], ls="", marker="o", color=c) for c in ("C0", "C3")],
                   ["blue: tilt <= 90° (upright side)", "red: tilt > 90° (inverted)"], loc="outside lower center", ncol=2,
                   fontsize=8, title_fontsize=7, title="angle: azimuth the thrust axis leans to (compass: N = 0°, E = 90°); "
                   "radius: its tilt from world down, ° (0 = level, 180 = upside down)")  # fmt: skip
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def write_plots(records: Sequence[dict[str, Any]], out: str | Path, title: str = "", k: int = 6) -> list[Path]:
    """The three figures into ``out``: convergence.png, time_to_rendezvous.png, worst_attitudes.png."""
    out = Path(out)
    if not summarize(records)["trials_run"]:
        return []
    return [
        plot_convergence(records, out / "convergence.png", title),
        plot_time_to_rendezvous(records, out / "time_to_rendezvous.png", title),
        plot_worst_attitudes(records, out / "worst_attitudes.png", k, title),
    ]
