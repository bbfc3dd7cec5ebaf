"""Rendezvous metrics from a trajectory (shared by ``simulate`` and, later, the swarm's ground truth)."""

from __future__ import annotations

import numpy as np


def pairwise_max(a: np.ndarray) -> np.ndarray:
    """``max_{i<j} ‖a_i - a_j‖`` for each sample of ``a`` with shape (K, N, 3)."""
    d = a[:, :, None, :] - a[:, None, :, :]
    return np.sqrt((d * d).sum(axis=-1)).max(axis=(1, 2))


def rendezvous_metrics(t: np.ndarray, x: np.ndarray, v: np.ndarray, tolerance_m: float) -> dict:
    """The summary.json rendezvous fields (documented in docs/outputs.md).

    Args:
        t: (K,) sample times, s; x, v: (K, N, 3) positions (m) and velocities (m/s), world frame.
    """
    spread = pairwise_max(x)
    vspread = pairwise_max(v[-1:])[0]
    above = np.nonzero(spread >= tolerance_m)[0]
    if len(above) == 0:
        ttr: float | None = float(t[0])
    elif above[-1] == len(t) - 1:
        ttr = None
    else:
        ttr = float(t[above[-1] + 1])
    return {
        "t_final_s": float(t[-1]),
        "max_pairwise_distance_m": float(spread[-1]),
        "max_pairwise_speed_mps": float(vspread),
        "group_speed_mps": float(np.linalg.norm(v[-1].mean(axis=0))),
        "group_velocity_mps": [float(c) for c in v[-1].mean(axis=0)],
        "rendezvous_tolerance_m": float(tolerance_m),
        "time_to_rendezvous_s": ttr,
        "peak_spread_m": float(spread.max()),
    }
