"""Rendezvous metrics for stacked swarms, computed online at the trajectory rate.

The spread ``max_{i<j} ‖x_i - x_j‖`` (the diameter of the point set) is exact and cheap at any
size: small swarms of equal size are done together with the O(n²) formula of
:func:`rdv_mav.simulation.metrics.pairwise_max`; a large swarm uses a pruned exact search: a lower
bound ``L`` from two farthest-point sweeps, then only points with ``‖p - c‖ > L - r_max`` (``c``
the centroid, ``r_max`` the largest ``‖p - c‖``) can belong to a pair longer than ``L``, because
``‖p - q‖ <= ‖p - c‖ + ‖q - c‖``; those candidates are compared pairwise. For a swarm that is a
blob (any rendezvous state) the candidates are a thin shell: about O(n) work.

:func:`summary_from_spread` produces the keys of :func:`rdv_mav.simulation.metrics.rendezvous_metrics`
from the recorded spreads and the last sample.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rdv_mav.simulation.metrics import metrics_from_spread

_SMALL = 64  # swarms up to this size: the dense formula, batched over swarms of equal size
_BLOCK = 512  # candidate block for the pairwise search (512² distances at a time)


def diameter(P: np.ndarray) -> float:
    """``max_{i<j} ‖P[:, i] - P[:, j]‖`` of a ``(3, n)`` point set, exactly (nan if any is nan)."""
    n = P.shape[1]
    if n < 2:
        return 0.0
    if not np.isfinite(P).all():
        return float("nan")
    if n <= _SMALL:
        d = P[:, :, None] - P[:, None, :]
        return float(np.sqrt((d * d).sum(axis=0)).max())
    c = P.mean(axis=1, keepdims=True)
    dc = np.sqrt(((P - c) ** 2).sum(axis=0))
    r_max = float(dc.max())
    L = 0.0
    a = int(np.argmax(dc))
    for _ in range(2):
        da = np.sqrt(((P - P[:, a : a + 1]) ** 2).sum(axis=0))
        b = int(np.argmax(da))
        L = max(L, float(da[b]))
        a = b
    cand = np.flatnonzero(dc > L - r_max)
    Q = P[:, cand]
    best = L
    for s in range(0, len(cand), _BLOCK):
        A = Q[:, s : s + _BLOCK]
        for s2 in range(s, len(cand), _BLOCK):
            d = A[:, :, None] - Q[:, None, s2 : s2 + _BLOCK]
            best = max(best, float(np.sqrt((d * d).sum(axis=0)).max()))
    return best


class SpreadCalculator:
    """Diameters of every swarm of a stacked batch at once (``offsets``: column offsets)."""

    def __init__(self, offsets: np.ndarray) -> None:
        off = np.asarray(offsets, dtype=np.intp)
        sizes = np.diff(off)
        self.n_swarms = len(sizes)
        self._groups: list[tuple[np.ndarray, np.ndarray]] = []  # (swarm indices, (G, n) columns)
        self._large: list[tuple[int, slice]] = []
        for n in np.unique(sizes):
            idx = np.flatnonzero(sizes == n)
            if n <= _SMALL:
                # chunks of at most ~4M pair distances
                per = max(1, (1 << 22) // int(n * n))
                for s in range(0, len(idx), per):
                    ch = idx[s : s + per]
                    self._groups.append((ch, off[ch][:, None] + np.arange(n)[None, :]))
            else:
                self._large.extend((int(t), slice(int(off[t]), int(off[t + 1]))) for t in idx)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``(T,)`` max pairwise distances of the ``(3, M)`` field ``X`` (m)."""
        out = np.empty(self.n_swarms)
        for swarms, cols in self._groups:
            P = X[:, cols]  # (3, G, n)
            d = P[:, :, :, None] - P[:, :, None, :]
            out[swarms] = np.sqrt((d * d).sum(axis=0)).max(axis=(1, 2))
        for t, sl in self._large:
            out[t] = diameter(X[:, sl])
        return out


def summary_from_spread(
    t: np.ndarray, spread: np.ndarray, v_last: np.ndarray, tolerance_m: float
) -> dict:
    """The :func:`~rdv_mav.simulation.metrics.rendezvous_metrics` keys from the spreads at the
    sample times ``t`` and the last sample's velocities ``v_last (3, n)`` (m/s, NED)."""
    return metrics_from_spread(t, spread, diameter(v_last), v_last.mean(axis=1), tolerance_m)


def nan_summary(t: Sequence[float], spread: Sequence[float], nan_time_s: float, tolerance_m: float) -> dict:
    """The same keys for a swarm whose run stopped at a NaN/inf: ``t_final_s`` is the time it was
    detected, the end-of-run metrics are None, ``peak_spread_m`` is over the finite samples before."""
    s = np.asarray(spread, dtype=np.float64)
    s = s[np.isfinite(s)]
    return {
        "t_final_s": float(nan_time_s),
        "max_pairwise_distance_m": None,
        "max_pairwise_speed_mps": None,
        "group_speed_mps": None,
        "group_velocity_mps": None,
        "rendezvous_tolerance_m": float(tolerance_m),
        "time_to_rendezvous_s": None,
        "peak_spread_m": float(s.max()) if s.size else None,
    }
