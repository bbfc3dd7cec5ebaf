"""The batched simulator: many vehicles, and many independent swarms, integrated as one array.

The tick timeline is :class:`rdv_mav.simulation.FixedStepSimulator`'s (its docstring): at
``t_k = k Δ`` the sensors are sampled (attitude and gyro noise), every controller runs
(neighbours' ``(u_j, u̇_j)`` from tick ``k-1``, or simultaneous; tick 0 always simultaneous),
the command is held over ``[t_k, t_{k+1})`` while RK4 integrates ``physics_substeps`` steps with
the disturbance force and torque in force at each substep. Swarms stacked in one batch share the
clock (``control_rate_hz``, ``physics_substeps``, ``trajectory_rate_hz``, the disturbance
``sample_period_s``) and ``output_mode``/``neighbour_data``; everything else may differ.

:class:`BatchEngine` is the loop body (used by the benchmark); :class:`BatchedSimulator` is the
drop-in for ``FixedStepSimulator`` (``rdv-mav simulate --engine batched``); :func:`run_trials`
runs Monte Carlo trials together with online metrics and no stored trajectories.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rdv_mav.batched.controller import CHUNK_EDGES, BatchedController
from rdv_mav.batched.disturbances import BatchedDisturbances
from rdv_mav.batched.dynamics import BatchedRigidBody
from rdv_mav.batched.metrics import SpreadCalculator, diameter, nan_summary, summary_from_spread
from rdv_mav.batched.params import BatchParams
from rdv_mav.batched.rotations import orthonormality_error, quat_mul, quat_to_rot
from rdv_mav.batched.spec import SwarmSpec
from rdv_mav.config.scenario import Scenario
from rdv_mav.simulation.fixed_step import ProgressFn, SimulationResult, run_fields
from rdv_mav.simulation.metrics import closest_approach

TrialProgressFn = Callable[[float, float], None]
"""``progress(t_sim_s, t_end_s)``, called about every 0.5 s of wall time."""

ENGINE = "batched"
_QUIET = {"invalid": "ignore", "over": "ignore", "divide": "ignore"}


def check_compatible(specs: Sequence[SwarmSpec]) -> None:
    """The settings swarms of one batch must share (they share one clock and one code path).

    Raises:
        ValueError: naming the setting and the differing values.
    """
    if not specs:
        raise ValueError("no swarms to run (an empty list of scenarios)")
    checks = [
        ("controller.control_rate_hz", lambda s: s.controller.control_rate_hz),
        ("simulation.physics_substeps", lambda s: s.simulation.physics_substeps),
        ("controller.output_mode", lambda s: s.controller.output_mode),
        ("simulation.neighbour_data", lambda s: s.simulation.neighbour_data),
        ("simulation.trajectory_rate_hz", lambda s: s.simulation.trajectory_rate_hz),
    ]
    for key, get in checks:
        vals = {get(s) for s in specs}
        if len(vals) > 1:
            first = get(specs[0])
            other = next(s for s in specs if get(s) != first)
            raise ValueError(
                f"{key} differs between trials ({specs[0].name!r}: {first!r}, {other.name!r}: {get(other)!r}); "
                "trials integrated together share it: run them in separate batches"
            )
    periods = {s.disturbances.sample_period_s for s in specs if s.disturbances.enabled}
    if len(periods) > 1:
        raise ValueError(
            f"disturbances.sample_period_s differs between trials with disturbances ({sorted(periods)}); "
            "trials integrated together share it: run them in separate batches"
        )


class BatchEngine:
    """One tick of the closed loop for a batch of swarms: :meth:`control`, then :meth:`advance`.

    Args:
        specs: the swarms, stacked in this order (vehicle columns ``offsets[t]:offsets[t+1]``).
        state: ``(13, M)`` initial state field (default: the specs' initial states).
        chunk_edges: the controller's row-chunk size (directed edges), see :class:`BatchedController`.
    """

    def __init__(self, specs: Sequence[SwarmSpec], state: np.ndarray | None = None, *, chunk_edges: int = CHUNK_EDGES,
                 _dist: BatchedDisturbances | None = None, _shared: tuple[np.ndarray, np.ndarray] | None = None) -> None:  # fmt: skip
        check_compatible(specs)
        self.specs = list(specs)
        self.chunk_edges = int(chunk_edges)
        sizes = [s.n for s in self.specs]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.intp)
        M = int(self.offsets[-1])
        self.M = M
        self.trial_of = np.repeat(np.arange(len(sizes)), sizes)
        srcs, dsts, ws = [], [], []
        for s, off in zip(self.specs, self.offsets[:-1]):
            a, b, w = s.directed()
            srcs.append(a + off)
            dsts.append(b + off)
            ws.append(w)
        self.params = BatchParams.from_specs(self.specs)
        self.controller = BatchedController(np.concatenate(srcs), np.concatenate(dsts), np.concatenate(ws), self.params,
                                            chunk_edges=chunk_edges)  # fmt: skip
        self.body = BatchedRigidBody(self.params)
        s0 = self.specs[0]
        self.rate_hz = float(s0.controller.control_rate_hz)
        self.dt = s0.controller.period_s
        self.substeps = int(s0.simulation.physics_substeps)
        self.h = self.dt / self.substeps
        self.simultaneous = s0.simulation.neighbour_data == "simultaneous"
        if state is None:
            state = np.concatenate([s.initial_state for s in self.specs], axis=0).T
        self.S = np.ascontiguousarray(state, dtype=np.float64)
        if self.S.shape != (13, M):
            raise ValueError(f"state: expected shape (13, {M}), got {self.S.shape}")
        if _shared is None:
            self.u_shared, self.u_dot_shared = np.zeros(M), np.zeros(M)
        else:
            self.u_shared, self.u_dot_shared = (np.array(a, dtype=np.float64) for a in _shared)
        noisy = [s.disturbances.enabled for s in self.specs]
        if _dist is not None:
            self.dist: BatchedDisturbances | None = _dist
        elif any(noisy):
            period = next(s.disturbances.sample_period_s for s in self.specs if s.disturbances.enabled)
            self.dist = BatchedDisturbances([s.disturbances for s in self.specs], [s.seed for s in self.specs], self.offsets, period)
        else:
            self.dist = None
        self.R = np.empty((9, M))
        self._qm = np.empty((4, M))
        self._wm = np.empty((3, M))
        self._work = np.empty((10, M))
        self._tmp = np.empty(M)
        self._sample: tuple[np.ndarray, np.ndarray] | None = None

    def control(self, k: int) -> np.ndarray | None:
        """Sensors and controllers at tick ``k`` (``t = k Δ``). Returns None, or the boolean mask
        of vehicles whose output ``(u, u̇, τ)`` is not finite."""
        t = k * self.dt
        S = self.S
        if self.dist is not None:
            f, tq, att, rate = self.dist.sample(self.dist.index_at(t))
            self._sample = (f, tq)
            quat_mul(S[6:10], att, self._qm, self._tmp)
            quat_to_rot(self._qm, self.R, self._work)
            np.add(S[10:13], rate, out=self._wm)
            w = self._wm
        else:
            quat_to_rot(S[6:10], self.R, self._work)
            w = S[10:13]
        c = self.controller
        with np.errstate(**_QUIET):  # a NaN/inf is reported below, not warned about per operation
            c.compute(S[0:6], self.R, w, self.u_shared, self.u_dot_shared, simultaneous=self.simultaneous or k == 0)
            if math.isfinite(float(c.u.sum() + c.u_dot.sum() + c.tau.sum())):
                return None
        return ~(np.isfinite(c.u) & np.isfinite(c.u_dot) & np.isfinite(c.tau).all(axis=0))

    def advance(self, k: int) -> None:
        """Share this tick's ``(u, u̇)``, hold the command and integrate to ``t_{k+1}``."""
        c = self.controller
        self.u_shared[...] = c.u
        self.u_dot_shared[...] = c.u_dot
        t = k * self.dt
        with np.errstate(**_QUIET):
            for j in range(self.substeps):
                if self.dist is not None:
                    if j == 0:
                        f, tq = self._sample
                    else:
                        f, tq, _, _ = self.dist.sample(self.dist.index_at(t + j * self.h))
                    self.body.step(self.S, c.u_cmd, c.tau_cmd, self.h, f, tq)
                else:
                    self.body.step(self.S, c.u_cmd, c.tau_cmd, self.h)

    def subset(self, keep: Sequence[int]) -> BatchEngine:
        """A new engine with swarms ``keep`` (positions in this batch) only, carrying on from the
        current state, shared thrusts and noise streams."""
        cols = np.concatenate([np.arange(self.offsets[t], self.offsets[t + 1]) for t in keep])
        dist = self.dist.subset(keep) if self.dist is not None else None
        return BatchEngine([self.specs[t] for t in keep], self.S[:, cols], chunk_edges=self.chunk_edges, _dist=dist,
                           _shared=(self.u_shared[cols], self.u_dot_shared[cols]))  # fmt: skip

    def true_attitudes(self) -> np.ndarray:
        """``(9, M)`` rotation field of the true (noise-free) attitudes."""
        R = np.empty((9, self.M))
        quat_to_rot(self.S[6:10], R, np.empty((10, self.M)))
        return R


class BatchedSimulator:
    """Drop-in for :class:`~rdv_mav.simulation.FixedStepSimulator` on the batched engine.

    Same arguments, same :class:`SimulationResult` fields and summary keys, with
    ``summary["engine"] = "batched"``. ``initial_state`` (``(n, 13)``) may be edited before
    :meth:`run` (tests inject a NaN this way).

    Args:
        scenario: the validated scenario.
        seed: disturbance seed (defaults to ``scenario.seed``).
        disturbances: override ``scenario.disturbances.enabled``.
    """

    def __init__(self, scenario: Scenario, *, seed: int | None = None, disturbances: bool | None = None) -> None:
        self.scenario = scenario
        self.spec = SwarmSpec.from_scenario(scenario, seed=seed, disturbances=disturbances)
        self.seed = self.spec.seed
        self.disturbance_params = self.spec.disturbances
        self.initial_state = self.spec.initial_state.copy()

    def run(self, duration_s: float | None = None, progress: ProgressFn | None = None) -> SimulationResult:
        sc, spec = self.scenario, self.spec
        n = spec.n
        T_end = sc.simulation.duration_s if duration_s is None else float(duration_s)
        eng = BatchEngine([spec], self.initial_state.T)
        rate = eng.rate_hz
        dt = eng.dt
        n_ticks = int(round(T_end * rate))
        rec_every = int(round(rate / sc.simulation.trajectory_rate_hz))
        K_max = n_ticks // rec_every + 2
        # recorded straight into SimulationResult's layout: no copy of the trajectory at the end
        rec_t = np.empty(K_max)
        rec_x, rec_v, rec_w = np.empty((K_max, n, 3)), np.empty((K_max, n, 3)), np.empty((K_max, n, 3))
        rec_q = np.empty((K_max, n, 4))
        rec_u = np.empty((K_max, n))
        rec_tau = np.empty((K_max, n, 3))
        spread = np.empty(K_max)
        kk = 0
        worst_orth = 0.0
        nan_at: float | None = None
        ctrl = eng.controller
        wall0 = time.perf_counter()
        next_report = wall0 + 0.5
        for k in range(n_ticks + 1):
            t = k * dt
            if eng.control(k) is not None:
                nan_at = t
            if k % rec_every == 0 or k == n_ticks or nan_at is not None:
                e = orthonormality_error(eng.true_attitudes())
                if not e <= worst_orth:
                    worst_orth = e
                if nan_at is None and not np.isfinite(eng.S).all():
                    nan_at = t
                S = eng.S
                rec_t[kk] = t
                rec_x[kk] = S[0:3].T
                rec_v[kk] = S[3:6].T
                rec_q[kk] = S[6:10].T
                rec_w[kk] = S[10:13].T
                rec_u[kk] = ctrl.u_cmd
                rec_tau[kk] = ctrl.tau_cmd.T
                spread[kk] = diameter(S[0:3])
                kk += 1
            if nan_at is not None or k == n_ticks:
                break
            eng.advance(k)
            if progress is not None:
                now = time.perf_counter()
                if now >= next_report:
                    next_report = now + 0.5
                    progress(t + dt, T_end, diameter(eng.S[0:3]))
        wall = time.perf_counter() - wall0
        res = SimulationResult(t=rec_t[:kk], x=rec_x[:kk], v=rec_v[:kk], q=rec_q[:kk], omega=rec_w[:kk], u=rec_u[:kk],
                               tau=rec_tau[:kk])  # fmt: skip
        if nan_at is None:
            summ = summary_from_spread(res.t, spread[:kk], res.v[-1].T, sc.rendezvous_tolerance_m)
        else:
            summ = {}
        summ.update(run_fields(worst_orth, nan_at, wall, float(res.t[-1]), self.seed, self.disturbance_params.enabled,
                               rate, eng.substeps, sc.controller.output_mode, ENGINE))  # fmt: skip
        if nan_at is not None:
            summ.update({"t_final_s": float(res.t[-1]), "time_to_rendezvous_s": None})
        summ.update(closest_approach(res.t, res.x))  # the per-vehicle engine's fields (from the recorded samples)
        res.summary = summ
        return res


@dataclass
class TrialOutcome:
    """One trial of :func:`run_trials`.

    Attributes:
        seed: its disturbance seed.
        summary: the :func:`~rdv_mav.simulation.metrics.rendezvous_metrics` keys (from samples at
            ``simulation.trajectory_rate_hz``), plus ``nan_detected``, ``nan_time_s``,
            ``min_thrust_N``/``max_thrust_N`` (applied thrust over all vehicles and ticks),
            ``max_orthonormality_error``, ``n_vehicles``, ``seed``, ``disturbances``,
            ``engine = "batched"``. A trial stopped by a NaN/inf has ``t_final_s`` = the detection
            time and None for the end-of-run metrics.
        spread_t: ``(K,)`` sample times, s.
        spread: ``(K,)`` max pairwise distance at each sample, m.
    """

    seed: int
    summary: dict
    spread_t: np.ndarray = field(repr=False)
    spread: np.ndarray = field(repr=False)


def run_trials(
    scenarios: Sequence[Scenario],
    *,
    seeds: Sequence[int],
    disturbances: bool | None = None,
    duration_s: float | None = None,
    progress: TrialProgressFn | None = None,
) -> list[TrialOutcome]:
    """Run independent trials stacked in one set of arrays (block-diagonal edge list).

    Args:
        scenarios: one per trial; they must share ``control_rate_hz``, ``physics_substeps``,
            ``output_mode``, ``neighbour_data``, ``trajectory_rate_hz`` and (with disturbances)
            ``sample_period_s`` (ValueError naming the mismatch). Vehicle counts, graphs, gains and
            initial conditions may differ.
        seeds: each trial's disturbance seed.
        disturbances: override every scenario's ``disturbances.enabled``.
        duration_s: simulated seconds for every trial (default: each scenario's
            ``simulation.duration_s``; trials that end earlier leave the batch).
        progress: ``progress(t_sim_s, t_end_s)`` about every 0.5 s of wall time.

    Returns:
        One :class:`TrialOutcome` per scenario, in order. No trajectories are kept.
    """
    seeds = list(seeds)
    if len(seeds) != len(scenarios):
        raise ValueError(f"run_trials: {len(scenarios)} scenario(s) but {len(seeds)} seed(s): give one seed per trial")
    specs = [SwarmSpec.from_scenario(sc, seed=s, disturbances=disturbances) for sc, s in zip(scenarios, seeds)]
    return run_specs(specs, duration_s=duration_s, progress=progress)


def run_specs(
    specs: Sequence[SwarmSpec],
    *,
    duration_s: float | None = None,
    progress: TrialProgressFn | None = None,
    initial_states: Sequence[np.ndarray] | None = None,
) -> list[TrialOutcome]:
    """:func:`run_trials` on :class:`SwarmSpec` objects (swarms too large for a dense
    :class:`Scenario`); ``initial_states`` optionally replaces each spec's ``(n, 13)`` state."""
    specs = list(specs)
    check_compatible(specs)
    T = len(specs)
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s = {duration_s}: must be > 0")
    s0 = specs[0]
    rate = float(s0.controller.control_rate_hz)
    dt = s0.controller.period_s
    rec_every = int(round(rate / s0.simulation.trajectory_rate_hz))
    ends = np.array([int(round((s.simulation.duration_s if duration_s is None else duration_s) * rate)) for s in specs])
    K_max = int(ends.max()) // rec_every + 2
    state = None
    if initial_states is not None:
        if len(initial_states) != T:
            raise ValueError(f"initial_states: {T} swarm(s) but {len(initial_states)} state array(s)")
        state = np.concatenate([np.asarray(x, dtype=np.float64) for x in initial_states], axis=0).T
    eng = BatchEngine(specs, state)
    active = np.arange(T)  # original trial index of each swarm in the engine, in order
    spreads = np.full((K_max, T), np.nan)
    count = np.zeros(T, dtype=np.intp)
    ticks: list[list[int]] = [[] for _ in range(T)]
    u_min = np.full(eng.M, np.inf)
    u_max = np.full(eng.M, -np.inf)
    orth = np.zeros(T)
    outcomes: list[TrialOutcome | None] = [None] * T
    spread_of = SpreadCalculator(eng.offsets)
    t_end = float(ends.max()) * dt
    wall_next = time.perf_counter() + 0.5

    def finish(pos: int, k: int, nan_time: float | None) -> None:
        trial = int(active[pos])
        sp = specs[trial]
        K = int(count[trial])
        tk = np.array(ticks[trial], dtype=np.float64) * dt
        sl = slice(eng.offsets[pos], eng.offsets[pos + 1])
        if nan_time is None:
            summ = summary_from_spread(tk, spreads[:K, trial], eng.S[3:6, sl], sp.rendezvous_tolerance_m)
        else:
            keep = tk < nan_time
            tk, K = tk[keep], int(keep.sum())
            summ = nan_summary(tk, spreads[:K, trial], nan_time, sp.rendezvous_tolerance_m)
        lo, hi = u_min[sl], u_max[sl]
        summ.update(
            {
                "nan_detected": nan_time is not None,
                "nan_time_s": nan_time,
                "min_thrust_N": float(lo.min()) if np.isfinite(lo).any() else None,
                "max_thrust_N": float(hi.max()) if np.isfinite(hi).any() else None,
                "max_orthonormality_error": float(orth[trial]),
                "n_vehicles": sp.n,
                "seed": sp.seed,
                "disturbances": sp.disturbances.enabled,
                "engine": ENGINE,
            }
        )
        outcomes[trial] = TrialOutcome(sp.seed, summ, tk, spreads[:K, trial].copy())

    k = 0
    while True:
        t = k * dt
        bad = eng.control(k)
        np.fmin(u_min, eng.controller.u_cmd, out=u_min)
        np.fmax(u_max, eng.controller.u_cmd, out=u_max)
        nan_pos: dict[int, float] = {}
        if bad is not None:
            for pos in np.unique(eng.trial_of[bad]):
                nan_pos[int(pos)] = t
        ending = ends[active] == k
        if k % rec_every == 0 or ending.any():
            rec = np.ones(len(active), bool) if k % rec_every == 0 else ending.copy()
            finite = np.isfinite(eng.S).all(axis=0)
            if not finite.all():
                for pos in np.unique(eng.trial_of[~finite]):
                    nan_pos.setdefault(int(pos), t)
            e = _orth_by_trial(eng)
            sp_now = spread_of(eng.S[0:3])
            for pos in np.flatnonzero(rec):
                trial = int(active[pos])
                orth[trial] = max(orth[trial], e[pos])
                spreads[count[trial], trial] = sp_now[pos]
                count[trial] += 1
                ticks[trial].append(k)
        done = [pos for pos in range(len(active)) if pos in nan_pos or ending[pos]]
        for pos in done:
            finish(pos, k, nan_pos.get(pos))
        if done:
            keep = [pos for pos in range(len(active)) if pos not in set(done)]
            if not keep:
                break
            cols = np.concatenate([np.arange(eng.offsets[p], eng.offsets[p + 1]) for p in keep])
            eng = eng.subset(keep)
            u_min, u_max = u_min[cols], u_max[cols]
            active = active[keep]
            spread_of = SpreadCalculator(eng.offsets)
            # the kept swarms' outputs at this tick are recomputed identically on the new engine
            eng.control(k)
        eng.advance(k)
        k += 1
        if progress is not None:
            now = time.perf_counter()
            if now >= wall_next:
                wall_next = now + 0.5
                progress(k * dt, t_end)
    return [o for o in outcomes if o is not None]


def _orth_by_trial(eng: BatchEngine) -> np.ndarray:
    """Worst ``max |RᵀR - I|`` of the true attitudes, per swarm."""
    R = eng.true_attitudes().reshape(3, 3, -1)
    P = np.einsum("rim,rjm->ijm", R, R)
    P[0, 0] -= 1.0
    P[1, 1] -= 1.0
    P[2, 2] -= 1.0
    per_vehicle = np.abs(P).reshape(9, -1).max(axis=0)
    return np.maximum.reduceat(per_vehicle, eng.offsets[:-1])
