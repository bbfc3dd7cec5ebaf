"""One swarm as arrays: what the batched engine reads from a :class:`~rdv_mav.config.Scenario`.

A :class:`Scenario` stores the sensing graph as a dense ``n x n`` weight matrix of Python floats,
which is fine up to a few thousand vehicles and impossible at 10,000 (800 MB of pointers). A
:class:`SwarmSpec` keeps the same settings (the scenario's own ``ControllerSpec``,
``SimulationSpec``, ``VehicleModel`` and ``DisturbanceParams``) with the graph as an edge list and
the initial conditions as one ``(n, 13)`` array, so the benchmark can build large swarms without
a dense matrix (:meth:`SwarmSpec.with_swarm`). Every graph is checked as the config layer checks
it (symmetric, positive, connected, the class-CC gain condition), with errors naming the fix.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.scenario import ControllerSpec, Scenario, SimulationSpec, VehicleModel
from rdv_mav.control.errors import ClassConditionError
from rdv_mav.dynamics.disturbances import DisturbanceParams
from rdv_mav.simulation.fixed_step import initial_states

STATE_SIZE = 13
"""Per-vehicle state ``x(3) v(3) q(4) ω(3)``: NED position (m), NED velocity (m/s), unit
quaternion (w, x, y, z) FRD body -> NED, FRD body rate (rad/s); the layout of
:mod:`rdv_mav.dynamics.rigid_body`."""


@dataclass(frozen=True, eq=False)
class SwarmSpec:
    """One swarm (one Monte Carlo trial) for the batched engine.

    Attributes:
        name: for error messages and summaries.
        n: number of vehicles.
        edges: ``(E, 2)`` int array of undirected edges ``(i, j)``, 0-based, ``i < j``, sorted.
        edge_weights: ``(E,)`` ``a_ij > 0`` (N per unit of saturated error).
        initial_state: ``(n, 13)`` float64, layout :data:`STATE_SIZE` (quaternions unit).
        vehicle, controller, simulation, disturbances: the scenario's own settings.
        gravity_mps2: g, along +e3 (down) in NED.
        rendezvous_tolerance_m: ``metrics.rendezvous_tolerance_m``.
        seed: the disturbance seed.
        vehicle_names: ``n`` names in id order (``uav1``... when built from arrays).
    """

    name: str
    n: int
    edges: np.ndarray
    edge_weights: np.ndarray
    initial_state: np.ndarray
    vehicle: VehicleModel
    controller: ControllerSpec
    simulation: SimulationSpec
    disturbances: DisturbanceParams
    gravity_mps2: float
    rendezvous_tolerance_m: float
    seed: int
    vehicle_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_swarm(self)

    @classmethod
    def from_scenario(cls, scenario: Scenario, *, seed: int | None = None, disturbances: bool | None = None) -> SwarmSpec:
        """The scenario's swarm; ``seed`` and ``disturbances`` override ``scenario.seed`` and
        ``disturbances.enabled`` as in :class:`~rdv_mav.simulation.FixedStepSimulator`.

        Raises:
            ConfigError: the scenario enables the separation guard, formation offsets or relative sensing
                (per-vehicle only)."""
        if scenario.separation is not None or scenario.formation:
            what = "separation.enabled = true" if scenario.separation is not None else "vehicles.N.formation_offset_m"
            raise ConfigError(f"{scenario.source}: {what}: the batched engine has no separation guard or formation "
                              "offsets; run it with --engine per-vehicle (docs/separation.md)")  # fmt: skip
        if scenario.sensing.relative:
            raise ConfigError(f"{scenario.source}: sensing.mode = 'relative': the batched engine flies the shared "
                              "frame only; run it with --engine per-vehicle (docs/sensing.md)")  # fmt: skip
        W = np.asarray(scenario.weights, dtype=np.float64)
        i, j = np.nonzero(np.triu(W, 1))
        dp = scenario.disturbances
        if disturbances is not None and disturbances != dp.enabled:
            dp = DisturbanceParams(**{**dp.__dict__, "enabled": bool(disturbances)})
        return cls(
            name=scenario.name,
            n=scenario.n,
            edges=np.stack([i, j], axis=1).astype(np.intp),
            edge_weights=W[i, j].copy(),
            initial_state=np.asarray(initial_states(scenario), dtype=np.float64),
            vehicle=scenario.vehicle,
            controller=scenario.controller,
            simulation=scenario.simulation,
            disturbances=dp,
            gravity_mps2=float(scenario.gravity_mps2),
            rendezvous_tolerance_m=float(scenario.rendezvous_tolerance_m),
            seed=scenario.seed if seed is None else int(seed),
            vehicle_names=tuple(v.name for v in scenario.vehicles),
        )

    def with_swarm(
        self,
        edges: np.ndarray,
        edge_weights: np.ndarray | float,
        initial_state: np.ndarray,
        *,
        name: str | None = None,
        seed: int | None = None,
    ) -> SwarmSpec:
        """The same vehicle, gains and settings with another graph and initial conditions.

        Args:
            edges: ``(E, 2)`` undirected 0-based pairs (either order, no duplicates).
            edge_weights: ``(E,)`` or one number for every edge.
            initial_state: ``(n, 13)``; quaternions are normalised here.
        """
        e = np.asarray(edges)
        if e.ndim != 2 or e.shape[1] != 2 or not np.issubdtype(e.dtype, np.integer):
            raise ValueError(f"edges: expected an (E, 2) integer array of 0-based vehicle pairs, got shape {e.shape} dtype {e.dtype}")
        w = np.broadcast_to(np.asarray(edge_weights, dtype=np.float64), (len(e),)).copy()
        lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
        order = np.lexsort((hi, lo))
        s = np.array(initial_state, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != STATE_SIZE:
            raise ValueError(f"initial_state: expected shape (n, {STATE_SIZE}), got {s.shape}")
        qn = np.linalg.norm(s[:, 6:10], axis=1)
        if not np.all(qn > 0):
            raise ValueError(f"initial_state: vehicle {int(np.argmin(qn)) + 1} has a zero quaternion (columns 6..9, w x y z)")
        s[:, 6:10] /= qn[:, None]
        n = len(s)
        return dataclasses.replace(
            self,
            name=self.name if name is None else name,
            n=n,
            edges=np.stack([lo[order], hi[order]], axis=1).astype(np.intp),
            edge_weights=w[order],
            initial_state=s,
            seed=self.seed if seed is None else int(seed),
            vehicle_names=tuple(f"uav{k + 1}" for k in range(n)),
        )

    def directed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(src, dst, a)``: both directions of every edge, sorted by ``src`` then ``dst``
        (the per-vehicle controller's neighbour order)."""
        i, j = self.edges[:, 0], self.edges[:, 1]
        src = np.concatenate([i, j])
        dst = np.concatenate([j, i])
        a = np.concatenate([self.edge_weights, self.edge_weights])
        order = np.lexsort((dst, src))
        return src[order], dst[order], a[order]


def check_swarm(spec: SwarmSpec) -> None:
    """The config layer's graph and state checks, on arrays.

    Raises:
        ValueError: shapes, ids, duplicates, non-finite states.
        ClassConditionError: weights, connectivity or the gain condition (named with the vehicle).
    """
    n = spec.n
    where = f"swarm {spec.name!r}"
    if n < 2:
        raise ClassConditionError(f"{where}: rendezvous needs at least 2 vehicles, got {n}")
    s = spec.initial_state
    if s.shape != (n, STATE_SIZE) or s.dtype != np.float64:
        raise ValueError(f"{where}: initial_state must be float64 of shape ({n}, {STATE_SIZE}), got {s.dtype} {s.shape}")
    e = spec.edges
    if e.ndim != 2 or e.shape[1] != 2 or len(e) == 0:
        raise ValueError(f"{where}: edges must be a non-empty (E, 2) array of 0-based vehicle pairs")
    if e.min() < 0 or e.max() >= n:
        raise ValueError(f"{where}: edge vehicle index out of range 0..{n - 1} (edges are 0-based)")
    if np.any(e[:, 0] == e[:, 1]):
        k = int(np.flatnonzero(e[:, 0] == e[:, 1])[0])
        raise ClassConditionError(f"{where}: edge {k + 1} = {e[k].tolist()}: a vehicle is not its own neighbour")
    key = np.minimum(e[:, 0], e[:, 1]).astype(np.int64) * n + np.maximum(e[:, 0], e[:, 1])
    uniq, counts = np.unique(key, return_counts=True)
    if np.any(counts > 1):
        k = int(uniq[np.argmax(counts > 1)])
        raise ValueError(f"{where}: duplicate edge between vehicles {k // n + 1} and {k % n + 1}")
    w = spec.edge_weights
    if w.shape != (len(e),):
        raise ValueError(f"{where}: edge_weights must have shape ({len(e)},), got {w.shape}")
    bad = ~(np.isfinite(w) & (w > 0))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ClassConditionError(f"{where}: weight of edge {e[k].tolist()} = {w[k]}: edge weights must be finite and > 0 (class CC)")
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    ncomp, labels = connected_components(adj, directed=False)
    if ncomp != 1:
        missing = np.flatnonzero(labels != labels[0])[:10] + 1
        raise ClassConditionError(
            f"{where}: graph not connected: vehicle(s) {missing.tolist()}{'...' if ncomp > 1 and (labels != labels[0]).sum() > 10 else ''} "
            "cannot be reached from vehicle 1 (class CC needs a connected undirected graph)"
        )
    c = spec.controller
    if getattr(c, "anchor", False):
        raise ClassConditionError(
            f"{where}: controller.anchor.enabled = true: the batched engine does not implement the ABSOLUTE group "
            "anchor (docs/envelope.md); run it with --engine per-vehicle, or set controller.anchor.enabled = false"
        )
    wsum = np.bincount(e[:, 0], w, n) + np.bincount(e[:, 1], w, n)
    a0 = c.drift_gain_N if c.drift_removal else 0.0
    lhs = 2.0 * wsum + a0
    viol = ~(lhs < c.alpha_w_N)
    if np.any(viol):
        k = int(np.flatnonzero(viol)[0])
        raise ClassConditionError(
            f"{where}: vehicle {k + 1} violates the gain condition 2·Σ_j a_{k + 1}j{' + drift gain' if a0 else ''} = "
            f"{lhs[k]:g} < ‖α w‖ = {c.alpha_w_N:g} N (lower the weights or raise controller.alpha_w_N)"
        )
    if not np.all(np.isfinite(s)):
        k = int(np.flatnonzero(~np.isfinite(s).all(axis=1))[0])
        raise ValueError(f"{where}: initial state of vehicle {k + 1} is not finite")
    if not (math.isfinite(spec.gravity_mps2) and spec.gravity_mps2 > 0):
        raise ValueError(f"{where}: gravity_mps2 = {spec.gravity_mps2} must be finite and > 0")
