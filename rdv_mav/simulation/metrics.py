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
    return metrics_from_spread(t, pairwise_max(x), float(pairwise_max(v[-1:])[0]), v[-1].mean(axis=0), tolerance_m)


def time_to_rendezvous(t: np.ndarray, spread: np.ndarray, tolerance_m: float) -> float | None:
    """The first sample time from which the spread stays below ``tolerance_m`` to the end of the
    run (None if it is not below at the end)."""
    above = np.nonzero(spread >= tolerance_m)[0]
    if len(above) == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1])


def metrics_from_spread(t: np.ndarray, spread: np.ndarray, final_speed_spread: float, group_velocity,
                        tolerance_m: float) -> dict:  # fmt: skip
    """The summary fields from the spread series (m) at the sample times ``t``, the final
    max pairwise speed (m/s) and the final mean velocity (m/s, NED); shared by both engines."""
    return {
        "t_final_s": float(t[-1]),
        "max_pairwise_distance_m": float(spread[-1]),
        "max_pairwise_speed_mps": float(final_speed_spread),
        "group_speed_mps": float(np.linalg.norm(group_velocity)),
        "group_velocity_mps": [float(c) for c in group_velocity],
        "rendezvous_tolerance_m": float(tolerance_m),
        "time_to_rendezvous_s": time_to_rendezvous(t, spread, tolerance_m),
        "peak_spread_m": float(spread.max()),
    }


MAX_PAIR_REPORT = 64  # vehicles: above this the per-pair table is left out (N² pairs)


def closest_approach(t: np.ndarray, x: np.ndarray) -> dict:
    """The summary's closest-approach fields from positions ``x`` (K, N, 3) at times ``t`` (K,):
    per pair ``i < j`` (1-based ids) the smallest distance (m) and when (s), and the smallest of all
    (docs/outputs.md). Empty above :data:`MAX_PAIR_REPORT` vehicles."""
    n = x.shape[1]
    if n < 2 or n > MAX_PAIR_REPORT:
        return {}
    pairs = []
    for i in range(n):
        d = np.sqrt(((x[:, i + 1:, :] - x[:, i:i + 1, :]) ** 2).sum(axis=-1))  # (K, n-i-1)
        k = d.argmin(axis=0)
        for c, j in enumerate(range(i + 1, n)):
            pairs.append({"pair": [i + 1, j + 1], "distance_m": float(d[k[c], c]), "t_s": float(t[k[c]])})
    worst = min(pairs, key=lambda p: p["distance_m"])
    return {"closest_approach_m": worst["distance_m"], "closest_approach_pair": worst["pair"],
            "closest_approach_pairs": pairs}  # fmt: skip
