"""The paper's Figure 3: x, y, z position and speed against time, one line per vehicle."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np


class PlotsUnavailable(RuntimeError):
    pass


def require_matplotlib():
    """Import matplotlib with a headless backend, or fail naming the extra to install."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotsUnavailable(
            "figure.png needs matplotlib: pip install 'rdv-mav[plots]' (or: pip install matplotlib)"
        ) from None
    return plt


def _centroid(a: np.ndarray) -> np.ndarray:
    """``mean_i a_i`` per sample, (K, 1, 3), ignoring NaN (a vehicle not yet heard from); NaN where none is known."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN sample: NaN, which is right
        return np.nanmean(a, axis=1, keepdims=True)


def spread_series(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(max_pairwise (K,), to_centroid (K, N))``, m: the largest distance between two vehicles
    and each vehicle's distance to the group centroid ``mean_i x_i``, at each sample of ``x`` (K, N, 3)."""
    from rdv_mav.simulation.metrics import pairwise_max

    return pairwise_max(x), np.linalg.norm(x - _centroid(x), axis=2)


def _spread_panel(ax, t, x, names, tolerance_m) -> None:
    """Max pairwise distance (black) and each vehicle's distance to the centroid (its colour), log y."""
    pmax, dc = spread_series(x)
    dc = np.where(dc > 0, dc, np.nan)  # exactly at the centroid: no point on a log axis
    for i, nm in enumerate(names):
        ax.plot(t, dc[:, i], lw=0.9, color=f"C{i % 10}", label=f"{nm} to centroid")
    ax.plot(t, np.where(pmax > 0, pmax, np.nan), lw=1.8, color="k", label="max pairwise distance")
    if tolerance_m is not None:
        ax.axhline(tolerance_m, color="0.4", ls="--", lw=0.8, label=f"tolerance {tolerance_m:g} m")
    ax.set_yscale("log")
    finite = dc[np.isfinite(dc)]
    if finite.size and np.isfinite(pmax).any():
        lo = float(np.percentile(finite, 0.5))
        if tolerance_m is not None:
            lo = min(lo, tolerance_m / 3)
        hi = float(np.nanmax(pmax))
        ax.set_ylim(lo / 2, hi * 100)  # the decades above the data hold the legend
    ax.set_ylabel("spread [m] (log)")
    ax.legend(loc="upper right", ncol=3 if len(names) > 4 else 2, fontsize=7, framealpha=0.9)


def draw_run_figures(out_dir: str | Path, t: np.ndarray, x: np.ndarray, v: np.ndarray, names: list[str],
                     **kw) -> None:  # fmt: skip
    """A run folder's figure.png and figure_centroid.png (``simulate``, ``swarm``): :func:`plot_figure3`
    in the world frame and about the centroid, ``kw`` passed to both. The commands hand this to
    :func:`rdv_mav.simulation.output.write_run` and :func:`rdv_mav.swarm.launcher.score`, which
    never import the plotting layer themselves (D82)."""
    out = Path(out_dir)
    plot_figure3(out / "figure.png", t, x, v, names, **kw)
    plot_figure3(out / "figure_centroid.png", t, x, v, names, **kw, centroid_frame=True)


def plot_figure3(
    path: str | Path,
    t: np.ndarray,
    x: np.ndarray,
    v: np.ndarray,
    names: list[str],
    title: str = "",
    tolerance_m: float | None = None,
    time_to_rendezvous_s: float | None = None,
    *,
    centroid_frame: bool = False,
) -> Path:
    """Write the Figure-3-style plot to ``path`` (PNG): x, y, z (NED) and speed per vehicle, and a
    fifth panel with the spread (max pairwise distance and distance to the centroid, log scale), so
    that metres of spread stay visible beside kilometres of common drift.

    With ``centroid_frame``, positions and velocities are drawn relative to the group's centroid
    (``x_i - mean_j x_j``, ``v_i - mean_j v_j``): the group's moving frame, where the common drift
    is removed and only the rendezvous shows.

    Args:
        t: (K,) s; x, v: (K, N, 3) NED position (m) and velocity (m/s).
    """
    plt = require_matplotlib()
    # Diverged runs: keep what can be drawn, leave gaps where values are unusable.
    x = np.where(np.abs(x) < 1e12, x, np.nan)
    v = np.where(np.abs(v) < 1e12, v, np.nan)
    spread_x = x
    if centroid_frame:
        x = x - _centroid(x)
        v = v - _centroid(v)
    fig, axes = plt.subplots(5, 1, figsize=(8.5, 12), sharex=True)
    rel = " rel. centroid" if centroid_frame else ""
    labels = [f"x (north){rel} [m]", f"y (east){rel} [m]", f"z (down){rel} [m]", f"speed{rel} [m/s]"]
    speed = np.linalg.norm(v, axis=2)
    for k, ax in enumerate(axes[:4]):
        data = x[:, :, k] if k < 3 else speed
        for i, nm in enumerate(names):
            ax.plot(t, data[:, i], lw=1.1, color=f"C{i % 10}", label=nm)
        ax.set_ylabel(labels[k])
    _spread_panel(axes[4], t, spread_x, names, tolerance_m)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if time_to_rendezvous_s is not None:
            ax.axvline(time_to_rendezvous_s, color="k", ls=":", lw=0.8)
    axes[0].legend(loc="upper right", ncol=min(len(names), 5), fontsize=8, title="vehicle (colour)", title_fontsize=7)
    axes[-1].set_xlabel("time [s]")
    if time_to_rendezvous_s is not None and tolerance_m is not None:
        axes[-1].annotate(
            f"rendezvous (< {tolerance_m:g} m) from t = {time_to_rendezvous_s:.1f} s",
            xy=(time_to_rendezvous_s, 0), xycoords=("data", "axes fraction"), xytext=(4, 4),
            textcoords="offset points", fontsize=8,
        )  # fmt: skip
    if centroid_frame:
        title = (title + "\n" if title else "") + "in the group's moving frame (relative to the centroid)"
    return save_figure(fig, path, title)


def save_figure(fig, path: str | Path, title: str = "") -> Path:
    """Title, lay out, write (110 dpi) and close ``fig``; returns the path written."""
    plt = require_matplotlib()

    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
