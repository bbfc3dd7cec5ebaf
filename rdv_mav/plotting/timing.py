"""The timing plot: the control loop and its data against time.

From bridge logs (:func:`plot_bridge_timing`, one colour per vehicle): loop period (in lockstep,
where the simulated period is constant, the wall-clock time each lockstep tick took), compute time,
the age of the telemetry and of the neighbour data at each tick, and cumulative losses
(neighbour messages lost, neighbour-ticks with a stale or missing sample, autopilot-link
sequence gaps, OFFBOARD ticks without a setpoint). From any other log
(:func:`plot_source_timing`, one colour per source): inter-arrival time of each source's most
frequent message, its message rate, and cumulative sequence losses.
Time axis: seconds since the first control tick (bridge logs; simulated time since the release in
lockstep) or since the first record (other logs), on the log's record stamps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rdv_mav.plotting.figure3 import require_matplotlib, save_figure
from rdv_mav.replay.reader import PayloadDecoder, TlogReader, message_table

LOCAL_POSITION_NED_ID = 32


@dataclass
class SourceSeries:
    """One source (system, component) of a log, for the timing plot."""

    system: int
    component: int
    t_s: np.ndarray  # every frame's stamp, s since the first record of the log
    main_type: str  # its most frequent message type
    main_t_s: np.ndarray  # stamps of those frames
    lost_t_s: np.ndarray  # where a sequence gap was seen
    lost_n: np.ndarray  # frames it skipped


def source_series(path: str | Path, min_frames: int = 10) -> list[SourceSeries]:
    """Per-source series of any tlog (sources with fewer than ``min_frames`` frames left out)."""
    table = message_table()
    t0 = None
    per: dict[tuple[int, int], dict] = {}
    for r in TlogReader(path, table):
        if t0 is None:
            t0 = r.t_us
        d = per.get((r.sysid, r.compid))
        if d is None:
            d = per[(r.sysid, r.compid)] = {"t": [], "ids": [], "seq": None, "lt": [], "ln": []}
        d["t"].append(r.t_us)
        d["ids"].append(r.msgid if r.known else -1)
        if d["seq"] is not None:
            jump = (r.seq - d["seq"] - 1) & 0xFF
            if 0 < jump < 128:
                d["lt"].append((r.t_us - t0) * 1e-6)
                d["ln"].append(jump)
        d["seq"] = r.seq
    out = []
    for (s, c), d in sorted(per.items()):
        if len(d["t"]) < min_frames:
            continue
        t = (np.array(d["t"], dtype=np.int64) - t0) * 1e-6
        ids = np.array(d["ids"])
        known = ids[ids >= 0]
        main = int(np.bincount(known).argmax()) if len(known) else -1
        out.append(SourceSeries(s, c, t, table.name(main) or "unknown", t[ids == main], np.array(d["lt"], dtype=float),
                                np.array(d["ln"], dtype=np.int64)))  # fmt: skip
    return out


def local_position_tracks(path: str | Path) -> dict[int, np.ndarray]:
    """LOCAL_POSITION_NED per system id: (M, 7) arrays of t_s (since the first record), x, y, z
    (m, each vehicle's local NED frame), vx, vy, vz (m/s)."""
    table = message_table()
    dec = PayloadDecoder(table.message_class(LOCAL_POSITION_NED_ID))
    ix = [dec.index[k] for k in ("x", "y", "z", "vx", "vy", "vz")]
    t0 = None
    tracks: dict[int, list] = {}
    for r in TlogReader(path, table):
        if t0 is None:
            t0 = r.t_us
        if r.msgid == LOCAL_POSITION_NED_ID and r.known:
            f = dec(r.frame)
            tracks.setdefault(r.sysid, []).append(((r.t_us - t0) * 1e-6, *(f[k] for k in ix)))
    return {s: np.array(v, dtype=float) for s, v in sorted(tracks.items())}


def resample_tracks(tracks: dict, names: dict | None = None, max_points: int = 20000):
    """Per-vehicle ``(M_i, 7)`` tracks → ``t (K,), x (K, N, 3), v (K, N, 3), names`` on one grid (the
    median sample interval, over the union of their spans), NaN where a vehicle has no data:
    the input :func:`rdv_mav.plotting.plot_figure3` takes."""
    keys = sorted(k for k, a in tracks.items() if len(a) >= 2)
    if not keys:
        raise ValueError("no vehicle has two or more position samples")
    lo = min(tracks[k][0, 0] for k in keys)
    hi = max(tracks[k][-1, 0] for k in keys)
    dt = float(np.median(np.concatenate([np.diff(tracks[k][:, 0]) for k in keys])))
    dt = max(dt, (hi - lo) / max_points, 1e-6)
    t = np.arange(lo, hi + 0.5 * dt, dt)
    x = np.full((len(t), len(keys), 3), np.nan)
    v = np.full((len(t), len(keys), 3), np.nan)
    for i, k in enumerate(keys):
        a = tracks[k]
        order = np.argsort(a[:, 0], kind="stable")
        a = a[order]
        for c in range(3):
            x[:, i, c] = np.interp(t, a[:, 0], a[:, 1 + c], left=np.nan, right=np.nan)
            v[:, i, c] = np.interp(t, a[:, 0], a[:, 4 + c], left=np.nan, right=np.nan)
    return t, x, v, [(names or {}).get(k, f"vehicle {k}") for k in keys]


def _cum(t: np.ndarray, n: np.ndarray, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """Step-plot coordinates of a cumulative count (0 at t=0, flat to ``t_end``)."""
    t = np.concatenate([[0.0], t, [t_end]])
    c = np.concatenate([[0], np.cumsum(n), [int(np.sum(n))]])
    return t, c


def plot_bridge_timing(path: str | Path, series: list, names: list[str] | None = None, title: str = "") -> Path:
    """Write the timing plot of one or more bridges (:class:`rdv_mav.replay.summary.BridgeSeries`)."""
    plt = require_matplotlib()
    fig, axes = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    single = len(series) == 1
    lockstep_wall = None  # the simulated period, when panel 0 shows wall-clock time per lockstep tick
    for i, b in enumerate(series):
        col = colours[i % len(colours)]
        nm = (names[i] if names else None) or f"vehicle {b.vehicle_id or b.system_id}"
        t = b.t_s
        t_end = float(t[-1]) if len(t) else 0.0
        if len(t) >= 2:
            wall = b.wall_interval_ms if b.clock == "lockstep" else None
            if wall is not None and np.isfinite(wall).any():
                # lockstep: the simulated period is constant by construction; what varies is the wall
                # time each lockstep round took (SITL step + every bridge's answer)
                axes[0].plot(t[1:], wall, lw=0.6, color=col, label=nm)
                lockstep_wall = float(np.nanmedian(b.loop_period_ms))
            else:
                axes[0].plot(t[1:], b.loop_period_ms, lw=0.8, color=col, label=nm)
        axes[1].plot(t, b.compute_us / 1000.0, lw=0.6, color=col, label=nm)
        axes[2].plot(t, b.telemetry_age_ms, lw=0.9, color=col, label=f"{nm}: telemetry")
        if b.neighbours:
            if single:
                for k, (j, nb) in enumerate(sorted(b.neighbours.items())):
                    axes[2].plot(t, nb.age_ms, lw=0.8, ls="--", color=colours[(k + 1) % len(colours)], label=f"neighbour {j}")
            else:
                worst = np.full(len(t), np.nan)
                for nb in b.neighbours.values():
                    worst = np.fmax(worst, nb.age_ms)  # fmax ignores NaN (no sample held)
                axes[2].plot(t, worst, lw=0.8, ls="--", color=col, label=f"{nm}: oldest neighbour")
        lost_t = np.concatenate([nb.lost_t_s for nb in b.neighbours.values()]) if b.neighbours else np.zeros(0)
        lost_n = np.concatenate([nb.lost_n for nb in b.neighbours.values()]) if b.neighbours else np.zeros(0, dtype=np.int64)
        order = np.argsort(lost_t, kind="stable")
        axes[3].step(*_cum(lost_t[order], lost_n[order], t_end), where="post", color=col, lw=1.2,
                     label=f"{nm}: neighbour messages lost")  # fmt: skip
        stale = np.zeros(len(t), dtype=np.int64)
        for nb in b.neighbours.values():
            stale += (nb.fade < 1.0).astype(np.int64)
        axes[3].plot(t, np.cumsum(stale), color=col, ls="--", lw=1.0, label=f"{nm}: neighbour-ticks stale or missing")
        axes[3].step(*_cum(b.telemetry_lost_t_s, b.telemetry_lost_n, t_end), where="post", color=col, ls=":", lw=1.2,
                     label=f"{nm}: autopilot link lost")  # fmt: skip
        axes[3].plot(t, np.cumsum(b.setpoint_missing), color=col, ls="-.", lw=1.0, label=f"{nm}: OFFBOARD ticks without setpoint")
    if lockstep_wall is not None:
        axes[0].axhline(lockstep_wall, color="k", ls="--", lw=0.8, label=f"simulated period {lockstep_wall:g} ms (below: faster than real time)")
        axes[0].set_ylabel("wall-clock per\nlockstep tick [ms]")
        axes[0].set_yscale("log")
    else:
        axes[0].set_ylabel("loop period [ms]")
    axes[1].set_ylabel("compute per tick [ms]")
    axes[2].set_ylabel("data age at use [ms]")
    axes[3].set_ylabel("cumulative count")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", ncol=min(len(series), 5), fontsize=7, title="colour = vehicle, in every panel",
                   title_fontsize=7)  # fmt: skip
    axes[2].legend(loc="upper right", ncol=2, fontsize=6)
    if single:
        axes[3].legend(loc="upper left", fontsize=7)
    else:
        from matplotlib.lines import Line2D

        styles = [("-", "neighbour messages lost"), ("--", "neighbour-ticks stale or missing"), (":", "autopilot link lost"),
                  ("-.", "OFFBOARD ticks without setpoint")]  # fmt: skip
        vehicles = [(colours[i % len(colours)], (names[i] if names else None) or f"vehicle {b.vehicle_id or b.system_id}")
                    for i, b in enumerate(series)]  # fmt: skip
        axes[3].legend([Line2D([], [], color="k", ls=ls) for ls, _ in styles] + [Line2D([], [], color=c) for c, _ in vehicles],
                       [f"style: {s}" for _, s in styles] + [f"colour: {nm}" for _, nm in vehicles], loc="upper left",
                       fontsize=6, ncol=2)  # fmt: skip
    clock = series[0].clock if series else ""
    axes[-1].set_xlabel("time since the first control tick [s]" + (" (simulated)" if clock == "lockstep" else ""))
    return save_figure(fig, path, title)


def plot_source_timing(path: str | Path, sources: list[SourceSeries], title: str = "", max_sources: int = 12) -> Path:
    """Write the timing plot of a log without bridge tick records (any recorder)."""
    plt = require_matplotlib()
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    shown = sorted(sources, key=lambda s: -len(s.t_s))[:max_sources]
    t_end = max((float(s.t_s[-1]) for s in shown), default=0.0)
    for i, s in enumerate(sorted(shown, key=lambda s: (s.system, s.component))):
        col = colours[i % len(colours)]
        nm = f"{s.system}:{s.component}"
        if len(s.main_t_s) >= 2:
            axes[0].plot(s.main_t_s[1:], np.diff(s.main_t_s) * 1e3, lw=0.7, color=col, label=f"{nm} {s.main_type}")
        edges = np.arange(0.0, max(t_end, 1.0) + 1.0, 1.0)
        counts, _ = np.histogram(s.t_s, bins=edges)
        axes[1].step(edges[:-1], counts, where="post", color=col, lw=1.0, label=nm)
        axes[2].step(*_cum(s.lost_t_s, s.lost_n, t_end), where="post", color=col, lw=1.2, label=nm)
    axes[0].set_ylabel("inter-arrival [ms]\n(most frequent message)")
    axes[1].set_ylabel("frames per second")
    axes[2].set_ylabel("lost (sequence gaps),\ncumulative")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    axes[2].legend(loc="upper left", ncol=3, fontsize=7)
    axes[-1].set_xlabel("time since the first record [s]")
    return save_figure(fig, path, title)
