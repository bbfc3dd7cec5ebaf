"""The in-process simulator's relative sensing (``sensing.mode = "relative"``, docs/sensing.md):
every vehicle's sensor (``ideal`` or ``camera``), its per-neighbour estimator and the controller input built from
them, with the same code a bridge will run (rdv_mav/sensing/, rdv_mav/measurement/relative.py).

Per control tick ``t_k``: the sensors sample the true states (only differences), each estimator takes
the own gyro at ``t_k``, the neighbours' ``u_j`` of tick ``k-1`` (stamped ``t_{k-1}``, over the
radio) and the observations delivered by ``t_k``, then gives its estimates at ``t_k``. After the
controller has run, the own commanded thrust is recorded for the next propagation.
"""

from __future__ import annotations

from collections.abc import Sequence

from rdv_mav.config.scenario import Scenario
from rdv_mav.control import RCOutput
from rdv_mav.geometry import Mat3, quat_to_rot
from rdv_mav.measurement import AbsoluteMeasurement
from rdv_mav.measurement.relative import build_relative_input, up_from_attitude
from rdv_mav.sensing import CameraSensorArray, RelativeEstimator, TruthState, sensor_array
from rdv_mav.simulation.swarm import SwarmController


class RelativeSensing:
    """All vehicles' sensors and estimators, and the per-neighbour visibility counts of the summary."""

    def __init__(self, scenario: Scenario, period_s: float) -> None:
        spec = scenario.sensing
        self.spec = spec
        self.n = scenario.n
        self.nb = [scenario.neighbours(i) for i in range(self.n)]
        self.ids = [[j + 1 for j in nb] for nb in self.nb]
        self.sensor = sensor_array(spec, self.nb, period_s)
        self.est = [RelativeEstimator(ids, spec.estimator) for ids in self.ids]
        self.t_prev: float | None = None
        # per vehicle, per neighbour: ticks fully in use (fade 1), fading (0 < fade < 1), out (fade 0)
        self.ticks = [[[0, 0, 0] for _ in nb] for nb in self.nb]
        self.max_age = [[0.0 for _ in nb] for nb in self.nb]
        # the sensing graph in use (an edge when either end weighs the other > 0): ticks it was disconnected,
        # the last tick it was connected
        self.edges = sorted({(min(i, j), max(i, j)) for i in range(self.n) for j in self.nb[i]})
        self.disconnected_ticks = 0
        self.ticks_total = 0
        self.last_connected_s: float | None = None
        self.first_disconnected_s: float | None = None

    def evaluate(self, swarm: SwarmController, t: float, states: Sequence[Sequence[float]],
                 meas: Sequence[AbsoluteMeasurement], thrusts: Sequence[tuple[float, float]],
                 simultaneous: bool) -> list[RCOutput]:  # fmt: skip
        """Every vehicle's RC output at ``t`` from its own sensing. ``states``: the true 13-tuples (the
        sensors' truth); ``meas``: what each vehicle's own navigation reports (only its attitude's up
        direction and its gyro are read); ``thrusts``: the ``(u, u̇)`` of the previous tick."""
        truth = [TruthState((s[0], s[1], s[2]), (s[3], s[4], s[5]), _rot(s), (s[10], s[11], s[12])) for s in states]
        self.sensor.sample(t, truth)
        inputs = []
        in_use: set[tuple[int, int]] = set()
        for i, est in enumerate(self.est):
            m = meas[i]
            est.gyro(t, m.omega_body)
            if self.t_prev is not None:
                for j in self.nb[i]:
                    est.neighbour_thrust(j + 1, self.t_prev, thrusts[j][0])
            for obs in self.sensor.delivered(i, t):
                est.observe(obs)
            estimates = est.estimates(t)
            inp, fades = build_relative_input(up_from_attitude(m.R), m.omega_body, self.ids[i], estimates,
                                              [thrusts[j] for j in self.nb[i]], self.spec.estimator.fade_start_s,
                                              self.spec.estimator.fade_end_s)  # fmt: skip
            for k, (f, e) in enumerate(zip(fades, estimates)):
                self.ticks[i][k][0 if f == 1.0 else (1 if f > 0.0 else 2)] += 1
                if f > 0.0:
                    j = self.nb[i][k]
                    in_use.add((min(i, j), max(i, j)))
                if e is not None and e.age_s > self.max_age[i][k]:
                    self.max_age[i][k] = e.age_s
            inputs.append(inp)
        self._connectivity(t, in_use)
        self.t_prev = t
        ctl = swarm.controllers
        outs = [c.compute(inp) for c, inp in zip(ctl, inputs)]
        if simultaneous:  # the continuous-time law: u_j, then u̇_j of the same instant (three passes, D8)
            for _ in range(2):
                cur = [(o.u, o.u_dot) for o in outs]
                outs = [c.compute(inp._replace(neighbours=tuple(nb._replace(u=cur[nb.vehicle_id - 1][0],
                                                                             u_dot=cur[nb.vehicle_id - 1][1])
                                                                for nb in inp.neighbours)))
                        for c, inp in zip(ctl, inputs)]  # fmt: skip
        return outs

    def _connectivity(self, t: float, in_use: set[tuple[int, int]]) -> None:
        self.ticks_total += 1
        if connected(self.n, in_use):
            self.last_connected_s = t
            return
        self.disconnected_ticks += 1
        if self.first_disconnected_s is None:
            self.first_disconnected_s = t

    def own_thrust(self, i: int, t: float, u: float) -> None:
        """Vehicle ``i``'s (0-based) commanded thrust from ``t`` on (the estimator's known input)."""
        self.est[i].own_thrust(t, u)

    def summary(self) -> dict:
        """The ``sensing`` block of summary.json (docs/outputs.md)."""
        per = []
        for i, est in enumerate(self.est):
            st = est.stats()
            rows = []
            for k, vid in enumerate(self.ids[i]):
                s = st[vid]
                used, fading, out = self.ticks[i][k]
                rows.append({
                    "neighbour": vid, "ticks_in_use": used, "ticks_fading": fading, "ticks_out": out,
                    "max_age_s": self.max_age[i][k], "accepted": s.accepted, "rejected": s.rejected,
                    "late": s.late, "reinits": s.reinits,
                    "nis_mean_per_dof": None if s.nis_mean is None else s.nis_mean / s.nis_dof,
                    "nis_max": s.nis_max,
                })  # fmt: skip
            per.append({"vehicle": i + 1, "neighbours": rows})
        summ: dict = {"mode": self.spec.mode, "model": self.spec.model, "seed": self.spec.seed,
               "observations": sum(self.sensor.fired), "per_vehicle": per,
               "graph": {"edges": len(self.edges), "ticks": self.ticks_total, "disconnected_ticks": self.disconnected_ticks,
                         "first_disconnected_s": self.first_disconnected_s, "last_connected_s": self.last_connected_s}}  # fmt: skip
        if isinstance(self.sensor, CameraSensorArray):
            summ["camera"] = self.sensor.summary()
        return summ


def connected(n: int, edges: set[tuple[int, int]]) -> bool:
    """Whether ``n`` vertices (0-based) are connected by the undirected ``edges``."""
    parent = list(range(n))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in edges:
        parent[root(a)] = root(b)
    return len({root(a) for a in range(n)}) == 1


def _rot(s: Sequence[float]) -> Mat3:
    return quat_to_rot((s[6], s[7], s[8], s[9]))
