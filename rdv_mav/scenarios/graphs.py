"""Sensing-graph generators and the weight rules that satisfy class CC's gain condition.

Vehicles are 0-based here; configs and messages name them 1-based. Edges are undirected,
stored once as ``(i, j)`` with ``i < j``, sorted. Weights ``a_ij`` are in N (force per unit of
saturated error, as ``graph.weights`` in a scenario file).

The gain condition of Proposition 1 (checked again by the config layer, rdv_mav/config/scenario.py)::

    2 Σ_j a_ij (+ a_0) < ‖α w‖   for every vehicle i

keeps ``‖T_d,i‖ ≥ ‖α w‖ - 2 Σ_j a_ij > 0`` so that the reference thrust axis is always defined
(σ is bounded by 1 and ``1/b < 1``). ``a_0`` is the opt-in drift-removal gain.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

GRAPH_KINDS = ("path", "ring", "star", "grid", "complete", "random_geometric", "erdos_renyi")
RANDOM_KINDS = ("random_geometric", "erdos_renyi")
WEIGHT_RULES = ("fixed", "fit_uniform", "fit_local")

Edge = tuple[int, int]


class GraphError(ValueError):
    """A graph cannot be generated as asked (disconnected, gain condition); the message says why
    and what to change."""


@dataclass(frozen=True)
class Graph:
    """An undirected weighted graph on ``n`` vehicles (0-based)."""

    kind: str
    n: int
    edges: tuple[Edge, ...]
    weights: tuple[float, ...]  # a_ij per edge, N

    def degrees(self) -> list[int]:
        d = [0] * self.n
        for i, j in self.edges:
            d[i] += 1
            d[j] += 1
        return d

    def weight_sums(self) -> list[float]:
        """``Σ_j a_ij`` for each vehicle, N."""
        s = [0.0] * self.n
        for (i, j), a in zip(self.edges, self.weights):
            s[i] += a
            s[j] += a
        return s

    def adjacency(self) -> list[list[float]]:
        w = [[0.0] * self.n for _ in range(self.n)]
        for (i, j), a in zip(self.edges, self.weights):
            w[i][j] = w[j][i] = a
        return w


def _canonical(edges: Sequence[Edge]) -> tuple[Edge, ...]:
    return tuple(sorted({(min(i, j), max(i, j)) for i, j in edges if i != j}))


def _need(n: int, least: int, kind: str) -> None:
    if n < least:
        raise GraphError(f"{kind} graph needs at least {least} vehicles, got {n}")


def path_edges(n: int) -> tuple[Edge, ...]:
    """``1 - 2 - ... - n`` (the paper's graph for n = 5)."""
    _need(n, 2, "a path")
    return tuple((i, i + 1) for i in range(n - 1))


def ring_edges(n: int) -> tuple[Edge, ...]:
    """The path closed into a cycle (n ≥ 3)."""
    _need(n, 3, "a ring")
    return _canonical([(i, (i + 1) % n) for i in range(n)])


def star_edges(n: int) -> tuple[Edge, ...]:
    """Vehicle 1 is the hub, connected to every other vehicle."""
    _need(n, 2, "a star")
    return tuple((0, j) for j in range(1, n))


def grid_edges(n: int, rows: int | None = None) -> tuple[Edge, ...]:
    """4-neighbour grid, vehicles placed row-major in ``rows`` rows of ``ceil(n / rows)`` columns.

    A partial last row stays connected (each vehicle of it has the one above). ``rows`` defaults
    to the near-square ``round(sqrt(n))``.
    """
    _need(n, 2, "a grid")
    r = max(1, round(math.sqrt(n))) if rows is None else int(rows)
    if not 1 <= r <= n:
        raise GraphError(f"grid rows = {r}: must be 1..{n} for {n} vehicles")
    cols = math.ceil(n / r)
    edges = []
    for k in range(n):
        row, col = divmod(k, cols)
        if col + 1 < cols and k + 1 < n:
            edges.append((k, k + 1))
        if k + cols < n:
            edges.append((k, k + cols))
    return _canonical(edges)


def complete_edges(n: int) -> tuple[Edge, ...]:
    _need(n, 2, "a complete")
    return tuple((i, j) for i in range(n) for j in range(i + 1, n))


def random_geometric_edges(positions_m: np.ndarray, radius_m: float) -> tuple[Edge, ...]:
    """Vehicles within ``radius_m`` of each other (a sensing range), from their (n, 3) positions, m."""
    x = np.asarray(positions_m, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise GraphError(f"random_geometric: positions must have shape (n, 3), got {x.shape}")
    _need(len(x), 2, "a random geometric")
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise GraphError(f"random_geometric: radius_m = {radius_m!r}: must be finite and > 0")
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=-1))
    i, j = np.nonzero(np.triu(d <= radius_m, k=1))
    return tuple((int(a), int(b)) for a, b in zip(i, j))


def erdos_renyi_edges(n: int, p: float, rng: np.random.Generator) -> tuple[Edge, ...]:
    """G(n, p): each of the n(n-1)/2 edges present independently with probability ``p``."""
    _need(n, 2, "an Erdős–Rényi")
    if not (math.isfinite(p) and 0.0 < p <= 1.0):
        raise GraphError(f"erdos_renyi: p = {p!r}: must be in (0, 1]")
    iu, ju = np.triu_indices(n, k=1)
    keep = rng.random(len(iu)) < p
    return tuple((int(a), int(b)) for a, b in zip(iu[keep], ju[keep]))


def components(n: int, edges: Sequence[Edge]) -> list[list[int]]:
    """Connected components (0-based vehicle lists), the one holding vehicle 0 first."""
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in edges:
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    groups: dict[int, list[int]] = {}
    for k in range(n):
        groups.setdefault(find(k), []).append(k)
    return sorted(groups.values(), key=lambda g: g[0])


def is_connected(n: int, edges: Sequence[Edge]) -> bool:
    return len(components(n, edges)) == 1


def gain_limit_N(alpha_N: float, drift_gain_N: float = 0.0) -> float:
    """The bound on ``Σ_j a_ij``: the gain condition reads ``Σ_j a_ij < (‖α w‖ - a_0) / 2``."""
    return 0.5 * (alpha_N - drift_gain_N)


def assign_weights(
    n: int,
    edges: Sequence[Edge],
    *,
    rule: str,
    weight_N: float,
    alpha_N: float,
    drift_gain_N: float = 0.0,
    margin: float = 0.9,
) -> tuple[float, ...]:
    """Edge weights ``a_ij`` (N) that satisfy the gain condition, or :class:`GraphError` saying why not.

    Rules (``d_i`` = degree of vehicle i, ``L = (‖α w‖ - a_0)/2`` the gain limit):

    - ``"fixed"``: every edge ``weight_N``; rejected, naming the vehicle, if ``d_i·weight_N ≥ L``.
    - ``"fit_uniform"``: every edge ``min(weight_N, margin·L/d_max)``.
    - ``"fit_local"``: ``a_ij = min(weight_N, margin·L/max(d_i, d_j))``: each pair needs only
      its two degrees, and low-degree vehicles keep larger weights than under ``fit_uniform``.

    Both fit rules give ``Σ_j a_ij ≤ margin·L < L`` for every vehicle, with ``0 < margin < 1``.
    """
    if rule not in WEIGHT_RULES:
        raise GraphError(f"weight rule {rule!r}: must be one of {', '.join(repr(r) for r in WEIGHT_RULES)}")
    if not (math.isfinite(weight_N) and weight_N > 0):
        raise GraphError(f"weight_N = {weight_N!r}: edge weights must be finite and > 0")
    if not 0.0 < margin < 1.0:
        raise GraphError(f"gain_margin = {margin!r}: must be in (0, 1)")
    limit = gain_limit_N(alpha_N, drift_gain_N)
    if not limit > 0:
        raise GraphError(
            f"‖α w‖ = {alpha_N:g} N with drift gain {drift_gain_N:g} N leaves no room for any edge weight "
            "(the gain condition needs 2 Σ_j a_ij + a_0 < ‖α w‖; raise alpha_w_N or lower the drift gain)"
        )
    deg = [0] * n
    for i, j in edges:
        deg[i] += 1
        deg[j] += 1
    if rule == "fixed":
        worst = max(range(n), key=lambda k: deg[k])
        if not deg[worst] * weight_N < limit:
            extra = " + a_0" if drift_gain_N else ""
            raise GraphError(
                f"vehicle {worst + 1} has {deg[worst]} neighbours: 2·Σ_j a_{worst + 1}j{extra} = "
                f"{2.0 * deg[worst] * weight_N + drift_gain_N:g} ≥ ‖α w‖ = {alpha_N:g} N violates the gain condition "
                f"(use graph.weight_rule = \"fit_uniform\" or \"fit_local\", or graph.weight_N < {limit / deg[worst]:.4g})"
            )
        return tuple(float(weight_N) for _ in edges)
    if rule == "fit_uniform":
        dmax = max(deg) if deg else 1
        a = min(weight_N, margin * limit / max(dmax, 1))
        return tuple(float(a) for _ in edges)
    return tuple(float(min(weight_N, margin * limit / max(deg[i], deg[j]))) for i, j in edges)


def make_graph(
    kind: str,
    n: int,
    *,
    rng: np.random.Generator | None = None,
    positions_m: np.ndarray | None = None,
    p: float | None = None,
    radius_m: float | None = None,
    rows: int | None = None,
) -> tuple[Edge, ...]:
    """Edges of a graph of ``kind`` (one of :data:`GRAPH_KINDS`), not yet checked for connectivity."""
    if kind == "path":
        return path_edges(n)
    if kind == "ring":
        return ring_edges(n)
    if kind == "star":
        return star_edges(n)
    if kind == "grid":
        return grid_edges(n, rows)
    if kind == "complete":
        return complete_edges(n)
    if kind == "random_geometric":
        if positions_m is None or radius_m is None:
            raise GraphError("random_geometric needs the vehicles' positions and radius_m")
        return random_geometric_edges(positions_m, radius_m)
    if kind == "erdos_renyi":
        if rng is None or p is None:
            raise GraphError("erdos_renyi needs a random generator and p")
        return erdos_renyi_edges(n, p, rng)
    raise GraphError(f"graph kind {kind!r}: must be one of {', '.join(repr(k) for k in GRAPH_KINDS)}")


def weighted_graph(kind: str, n: int, edges: Sequence[Edge], **weight_kw: float | str) -> Graph:
    """Check connectivity, then assign weights (:func:`assign_weights` keywords)."""
    edges = _canonical(edges)
    comps = components(n, edges)
    if len(comps) != 1:
        cut = sorted(k + 1 for g in comps[1:] for k in g)
        raise GraphError(
            f"{kind} graph on {n} vehicles is not connected: {len(comps)} components, vehicle(s) "
            f"{cut[:10]}{'...' if len(cut) > 10 else ''} cannot be reached from vehicle 1"
        )
    return Graph(kind, n, edges, assign_weights(n, edges, **weight_kw))  # type: ignore[arg-type]
