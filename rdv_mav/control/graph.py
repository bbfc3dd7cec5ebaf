"""Sensing-graph checks for class CC (eq. 7 and Proposition 1)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from rdv_mav.control.errors import ClassConditionError


def check_weights(weights: Sequence[Sequence[float]]) -> None:
    """Check that ``a_ij`` is a square, finite, non-negative, symmetric matrix with zero diagonal
    describing a connected undirected graph. Vehicles are named by their 1-based id.

    Raises:
        ClassConditionError: naming the condition and the vehicle(s).
    """
    n = len(weights)
    if n < 2:
        raise ClassConditionError(f"graph: rendezvous needs at least 2 vehicles, got {n}")
    for i, row in enumerate(weights):
        if len(row) != n:
            raise ClassConditionError(f"graph: weights row of vehicle {i + 1} has {len(row)} entries, expected {n}")
        for j, a in enumerate(row):
            if not math.isfinite(a):
                raise ClassConditionError(f"graph: a_{i + 1},{j + 1} = {a}: weights must be finite")
            if a < 0.0:
                raise ClassConditionError(f"graph: a_{i + 1},{j + 1} = {a}: weights must be >= 0 (class CC)")
        if row[i] != 0.0:
            raise ClassConditionError(f"graph: a_{i + 1},{i + 1} = {row[i]}: a vehicle is not its own neighbour")
    for i in range(n):
        for j in range(i + 1, n):
            if weights[i][j] != weights[j][i]:
                raise ClassConditionError(
                    f"graph: a_{i + 1},{j + 1} = {weights[i][j]} but a_{j + 1},{i + 1} = {weights[j][i]}: "
                    "class CC needs symmetric weights (an undirected graph)"
                )
    seen = {0}
    stack = [0]
    while stack:
        i = stack.pop()
        for j in range(n):
            if weights[i][j] > 0.0 and j not in seen:
                seen.add(j)
                stack.append(j)
    if len(seen) != n:
        missing = sorted(k + 1 for k in range(n) if k not in seen)
        raise ClassConditionError(
            f"graph: not connected: vehicle(s) {missing} cannot be reached from vehicle 1 "
            "(class CC needs a connected undirected graph)"
        )


def check_gain_condition(vehicle_id: int, weight_sum: float, alpha_N: float, drift_gain_N: float = 0.0) -> None:
    """``2 Σ_j a_ij (+ a_0) < ‖α w‖``: keeps ``‖T_d‖ > 0`` so ``q_ref`` is always defined."""
    lhs = 2.0 * weight_sum + drift_gain_N
    if not lhs < alpha_N:
        extra = f" + drift gain {drift_gain_N:g}" if drift_gain_N else ""
        raise ClassConditionError(
            f"vehicle {vehicle_id}: gain condition violated: 2·Σ_j a_{vehicle_id}j{extra} = {lhs:g} "
            f"must be < ‖α w‖ = {alpha_N:g} N (lower the weights or raise alpha_w_N)"
        )
