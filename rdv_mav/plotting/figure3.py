"""The paper's Figure 3: x, y, z position and speed against time, one line per vehicle."""

from __future__ import annotations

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


def plot_figure3(
    path: str | Path,
    t: np.ndarray,
    x: np.ndarray,
    v: np.ndarray,
    names: list[str],
    title: str = "",
    tolerance_m: float | None = None,
    time_to_rendezvous_s: float | None = None,
) -> Path:
    """Write the Figure-3-style plot to ``path`` (PNG).

    Args:
        t: (K,) s; x, v: (K, N, 3) NED position (m) and velocity (m/s).
    """
    plt = require_matplotlib()
    # Diverged runs: keep what can be drawn, leave gaps where values are unusable.
    x = np.where(np.abs(x) < 1e12, x, np.nan)
    v = np.where(np.abs(v) < 1e12, v, np.nan)
    fig, axes = plt.subplots(4, 1, figsize=(8.5, 10), sharex=True)
    labels = ["x (north) [m]", "y (east) [m]", "z (down) [m]", "speed [m/s]"]
    speed = np.linalg.norm(v, axis=2)
    for k, ax in enumerate(axes):
        data = x[:, :, k] if k < 3 else speed
        for i, nm in enumerate(names):
            ax.plot(t, data[:, i], lw=1.1, label=nm)
        ax.set_ylabel(labels[k])
        ax.grid(True, alpha=0.3)
        if time_to_rendezvous_s is not None:
            ax.axvline(time_to_rendezvous_s, color="k", ls=":", lw=0.8)
    axes[0].legend(loc="upper right", ncol=min(len(names), 5), fontsize=8)
    axes[-1].set_xlabel("time [s]")
    if time_to_rendezvous_s is not None and tolerance_m is not None:
        axes[-1].annotate(
            f"rendezvous (< {tolerance_m:g} m) from t = {time_to_rendezvous_s:.1f} s",
            xy=(time_to_rendezvous_s, 0), xycoords=("data", "axes fraction"), xytext=(4, 4),
            textcoords="offset points", fontsize=8,
        )  # fmt: skip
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
