"""The in-process simulator: n rigid bodies with the controller in the loop at a fixed rate.

Timeline of control tick ``k`` (``t_k = k Δ``, ``Δ = 1/control_rate_hz``):

1. each vehicle's sensors are sampled at ``t_k`` (attitude and gyro noise per the disturbance
   model, zero-order hold over its sample period);
2. each controller runs on its locally distributed input; neighbours' ``(u_j, u̇_j)`` are those
   of tick ``k-1`` (``neighbour_data = "previous_tick"``, what a network delivers) or of tick
   ``k`` itself (``"simultaneous"``, the continuous-time law);
3. ``(u, τ)`` is held over ``[t_k, t_{k+1})`` (zero-order hold) while RK4 integrates the physics
   in ``physics_substeps`` steps, with the disturbance force/torque in force at each substep.

With ``sensing.mode = "relative"`` step 2 reads no shared frame: each vehicle's input comes from its
own relative sensor and estimator (rdv_mav/simulation/relative.py, docs/sensing.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rdv_mav.config.controller import is_finite_output
from rdv_mav.config.errors import ConfigError
from rdv_mav.config.scenario import Scenario
from rdv_mav.control.demand import DemandPeaks, merge_reports
from rdv_mav.dynamics import DisturbanceModel, DisturbanceParams, make_state
from rdv_mav.dynamics.rate_loop import rate_loop_torque
from rdv_mav.geometry import mat_mul, mat_vec, orthonormality_error, quat_mul, quat_to_rot
from rdv_mav.measurement import AbsoluteMeasurement
from rdv_mav.simulation.metrics import closest_approach, rendezvous_metrics
from rdv_mav.simulation.relative import RelativeSensing
from rdv_mav.simulation.swarm import SwarmController, build_rigid_body

ProgressFn = Callable[[float, float, float], None]
"""``progress(t_sim_s, t_end_s, spread_m)``, called about every 0.5 s of wall time."""


@dataclass
class SimulationResult:
    """A finished run: trajectory arrays (``K`` samples, ``N`` vehicles) and the summary."""

    t: np.ndarray  # (K,) s
    x: np.ndarray  # (K, N, 3) m, NED
    v: np.ndarray  # (K, N, 3) m/s, NED
    q: np.ndarray  # (K, N, 4) (w, x, y, z) body->NED
    omega: np.ndarray  # (K, N, 3) rad/s, body
    u: np.ndarray  # (K, N) N, thrust applied over the tick starting at t
    tau: np.ndarray  # (K, N, 3) N m, torque applied over the tick starting at t
    summary: dict = field(default_factory=dict)


def run_fields(max_orth: float, nan_at: float | None, wall_s: float, t_end_s: float, seed: int, disturbances: bool,
               rate_hz: float, substeps: int, output_mode: str, engine: str) -> dict:  # fmt: skip
    """The summary.json fields that describe the run itself (both engines; docs/outputs.md)."""
    return {
        "max_orthonormality_error": max_orth,
        "nan_detected": nan_at is not None,
        "nan_time_s": nan_at,
        "wall_time_s": wall_s,
        "realtime_factor": t_end_s / wall_s if wall_s > 0 else None,
        "seed": seed,
        "disturbances": disturbances,
        "control_rate_hz": rate_hz,
        "physics_substeps": substeps,
        "output_mode": output_mode,
        "engine": engine,
        "clock": "in-process fixed-step",
    }


def vehicle_drag(scenario: Scenario) -> tuple[float, float, float] | None:
    """The vehicle's linear drag ``k`` (N/(m/s), NED axes) from ``sitl.thrust.drag_N_per_mps`` (D44), or
    ``None`` when there is none: one number for both the bundled SITL and the in-process simulator (D76)."""
    sitl = scenario.raw.get("sitl")
    k = sitl.get("thrust", {}).get("drag_N_per_mps", 0.0) if isinstance(sitl, dict) and isinstance(sitl.get("thrust"), dict) else 0.0
    ks = [k] * 3 if isinstance(k, (int, float)) and not isinstance(k, bool) else k
    if not (isinstance(ks, list) and len(ks) == 3 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                                           and math.isfinite(c) and c >= 0.0 for c in ks)):  # fmt: skip
        raise ConfigError(f"{scenario.source}: sitl.thrust.drag_N_per_mps = {k!r}: a number or [north, east, down], each >= 0")
    return None if not any(ks) else (float(ks[0]), float(ks[1]), float(ks[2]))


def initial_states(scenario: Scenario) -> list[tuple[float, ...]]:
    return [make_state(v.position_m, v.velocity_mps, v.quaternion_wxyz, v.omega_radps) for v in scenario.vehicles]


def _measure(states: Sequence[tuple[float, ...]], t: float, thrusts: Sequence[tuple[float, float]],
             dist: DisturbanceModel | None, nav: Sequence[Callable[[AbsoluteMeasurement], AbsoluteMeasurement]] | None,
             ) -> tuple[list[AbsoluteMeasurement], list]:  # fmt: skip
    """Step 1 of a tick: each vehicle's own measurement at ``t`` (attitude and gyro noise from ``dist``
    when disturbances are on, in its own navigation frame when ``nav`` is given) and the disturbance
    samples drawn for it."""
    meas = []
    samples = []
    for i, s in enumerate(states):
        q = (s[6], s[7], s[8], s[9])
        if dist is not None:
            d = dist.at_time(i, t)
            samples.append(d)
            R = quat_to_rot(quat_mul(q, d.attitude_noise))
            rn = d.rate_noise_radps
            w = (s[10] + rn[0], s[11] + rn[1], s[12] + rn[2])
        else:
            R = quat_to_rot(q)
            w = (s[10], s[11], s[12])
        m = AbsoluteMeasurement((s[0], s[1], s[2]), (s[3], s[4], s[5]), R, w, thrusts[i][0], thrusts[i][1])
        meas.append(m if nav is None else nav[i](m))
    return meas, samples


def _nav_frame(offset_m: Sequence[float], yaw_rad: float) -> Callable[[AbsoluteMeasurement], AbsoluteMeasurement]:
    """A vehicle's own navigation frame: the shared NED frame yawed by ``yaw_rad`` and moved by
    ``offset_m``: ``x' = R_z x + o``, ``v' = R_z v``, ``R' = R_z R`` (the down axis is kept)."""
    c, s_ = math.cos(yaw_rad), math.sin(yaw_rad)
    Rz = (c, -s_, 0.0, s_, c, 0.0, 0.0, 0.0, 1.0)
    o0, o1, o2 = (float(x) for x in offset_m)

    def apply(m: AbsoluteMeasurement) -> AbsoluteMeasurement:
        x, v = mat_vec(Rz, m.position_m), mat_vec(Rz, m.velocity_mps)
        return m._replace(position_m=(x[0] + o0, x[1] + o1, x[2] + o2), velocity_mps=v, R=mat_mul(Rz, m.R))

    return apply


class FixedStepSimulator:
    """Fixed-step, controller-in-the-loop simulation of a scenario.

    Args:
        scenario: the validated scenario.
        seed: disturbance seed (defaults to ``scenario.seed``).
        disturbances: override ``scenario.disturbances.enabled``.
        nav_frames: per vehicle ``(offset_m, yaw_rad)``: its own navigation reports positions, velocities
            and attitudes in its own frame, the shared NED frame yawed by ``yaw_rad`` about down and
            moved by ``offset_m`` (the invariance test's seam; ``None``: every vehicle in the shared frame).
    """

    def __init__(self, scenario: Scenario, *, seed: int | None = None, disturbances: bool | None = None,
                 thrust_scale: Sequence[float] | None = None,
                 nav_frames: Sequence[tuple[tuple[float, float, float], float]] | None = None) -> None:  # fmt: skip
        self.scenario = scenario
        if nav_frames is not None and len(nav_frames) != scenario.n:
            raise ValueError(f"nav_frames: expected {scenario.n} (offset_m, yaw_rad) pairs, got {len(nav_frames)}")
        self.nav_frames = None if nav_frames is None else [_nav_frame(o, y) for o, y in nav_frames]
        # per vehicle: applied thrust / commanded (the hover normalisation error of a real autopilot,
        # h_advertised / h_true; tools/envelope_study.py). None: exact, the paper's plant.
        if thrust_scale is not None and (len(thrust_scale) != scenario.n or not all(s > 0 for s in thrust_scale)):
            raise ValueError(f"thrust_scale: expected {scenario.n} factors > 0, got {list(thrust_scale)}")
        self.thrust_scale = None if thrust_scale is None else [float(s) for s in thrust_scale]
        self.seed = scenario.seed if seed is None else int(seed)
        dp = scenario.disturbances
        if disturbances is not None and disturbances != dp.enabled:
            dp = DisturbanceParams(**{**dp.__dict__, "enabled": disturbances})
        self.disturbance_params = dp
        self.swarm = SwarmController(scenario)
        self.body = build_rigid_body(scenario)

    def run(self, duration_s: float | None = None, progress: ProgressFn | None = None) -> SimulationResult:
        sc = self.scenario
        n = sc.n
        T_end = sc.simulation.duration_s if duration_s is None else float(duration_s)
        rate = sc.controller.control_rate_hz
        dt = sc.controller.period_s
        n_ticks = int(round(T_end * rate))
        sub = sc.simulation.physics_substeps
        h = dt / sub
        rec_every = int(round(rate / sc.simulation.trajectory_rate_hz))
        dist = DisturbanceModel(self.disturbance_params, n, self.seed)
        noisy = self.disturbance_params.enabled
        rate_mode = sc.controller.output_mode == "rate"
        simultaneous = sc.simulation.neighbour_data == "simultaneous"
        J = sc.vehicle.inertia_kgm2
        bw = sc.simulation.rate_loop_bandwidth_radps
        max_thrust = sc.vehicle.max_thrust_N
        step = self.body.step
        swarm = self.swarm
        scale = self.thrust_scale
        zero3 = (0.0, 0.0, 0.0)

        states = initial_states(sc)
        thrusts = [(0.0, 0.0)] * n
        rec_t: list[float] = []
        rec_s: list[list[tuple[float, ...]]] = []
        rec_u: list[list[float]] = []
        rec_tau: list[list[tuple[float, float, float]]] = []
        worst_orth = 0.0
        nan_at: float | None = None
        wall0 = time.perf_counter()
        next_report = wall0 + 0.5
        u_cmd = [0.0] * n
        tau_cmd = [zero3] * n
        limits, bounds = sc.limits, sc.demand_bounds  # as parse_scenario validated them (D84)
        peaks = [DemandPeaks() for _ in range(n)] if limits is not None else None  # opt-in with [limits] (D75)
        drag = vehicle_drag(sc)  # the SITL's linear drag, so that simulate predicts the swarm (D76); None: none
        # with the guard (or a formation) the closest approach is taken at every control tick, not
        # only at the recorded samples; guard activity per vehicle
        per_tick = sc.separation is not None or sc.formation
        tick_t: list[float] = []
        tick_x: list[list[tuple[float, ...]]] = []
        guard = {"active_ticks": [0] * n, "infeasible_ticks": [0] * n, "min_barrier_m": [math.inf] * n}
        rel = RelativeSensing(sc, dt) if sc.sensing.relative else None  # own sensing, no shared frame
        nav = self.nav_frames

        for k in range(n_ticks + 1):
            t = k * dt
            meas, samples = _measure(states, t, thrusts, dist if noisy else None, nav)
            outs = (rel.evaluate(swarm, t, states, meas, thrusts, simultaneous or k == 0) if rel is not None
                    else swarm.evaluate_simultaneous(meas) if (simultaneous or k == 0) else swarm.evaluate(meas))  # fmt: skip
            if per_tick:
                tick_t.append(t)
                tick_x.append([s[0:3] for s in states])
                if sc.separation is not None:
                    for i, c in enumerate(swarm.controllers):
                        gr = c.last_guard
                        guard["active_ticks"][i] += gr.active
                        guard["infeasible_ticks"][i] += not gr.feasible
                        if gr.min_h_m < guard["min_barrier_m"][i]:
                            guard["min_barrier_m"][i] = gr.min_h_m
            for i, o in enumerate(outs):
                if not is_finite_output(o):
                    nan_at = t
                    break
                if rate_mode:
                    cmd = swarm.controllers[i].rate_command(o)
                    u_cmd[i] = cmd.thrust_normalised * max_thrust
                    tau_cmd[i] = rate_loop_torque(J, bw, cmd.omega_cmd, meas[i].omega_body)
                else:
                    u_cmd[i] = o.u
                    tau_cmd[i] = o.tau
                if rel is not None:
                    rel.own_thrust(i, t, u_cmd[i])
                if peaks is not None:
                    Rm = meas[i].R
                    peaks[i].update(cmd.omega_cmd if rate_mode else None, o.u / max_thrust, o.T_d, (-Rm[6], -Rm[7], -Rm[8]))
                if scale is not None:
                    u_cmd[i] *= scale[i]
            if k % rec_every == 0 or k == n_ticks or nan_at is not None:
                # R(q) is orthonormal by construction; measure it anyway at every recorded sample.
                for s in states:
                    e = orthonormality_error(quat_to_rot((s[6], s[7], s[8], s[9])))
                    if not e <= worst_orth:
                        worst_orth = e
                if nan_at is None and not all(math.isfinite(c) for s in states for c in s):
                    nan_at = t
                rec_t.append(t)
                rec_s.append(list(states))
                rec_u.append(list(u_cmd))
                rec_tau.append(list(tau_cmd))
            if nan_at is not None or k == n_ticks:
                break
            thrusts = [(o.u, o.u_dot) for o in outs]
            for j in range(sub):
                ts = t + j * h
                for i in range(n):
                    if noisy:
                        d = samples[i] if j == 0 else dist.at_time(i, ts)
                        f = d.force_N
                        if drag is not None:
                            s = states[i]
                            f = (f[0] - drag[0] * s[3], f[1] - drag[1] * s[4], f[2] - drag[2] * s[5])
                        states[i] = step(states[i], u_cmd[i], tau_cmd[i], h, f, d.torque_Nm)
                    elif drag is not None:  # -k v on the step's starting velocity, as sim/vehicle.py
                        s = states[i]
                        states[i] = step(s, u_cmd[i], tau_cmd[i], h, (-drag[0] * s[3], -drag[1] * s[4], -drag[2] * s[5]))
                    else:
                        states[i] = step(states[i], u_cmd[i], tau_cmd[i], h)
            if progress is not None:
                now = time.perf_counter()
                if now >= next_report:
                    next_report = now + 0.5
                    xs = [s[0:3] for s in states]
                    spread = max(math.dist(a, b) for a in xs for b in xs)
                    progress(t + dt, T_end, spread)
        wall = time.perf_counter() - wall0

        S = np.asarray(rec_s, dtype=float)
        res = SimulationResult(
            t=np.asarray(rec_t),
            x=S[:, :, 0:3],
            v=S[:, :, 3:6],
            q=S[:, :, 6:10],
            omega=S[:, :, 10:13],
            u=np.asarray(rec_u, dtype=float),
            tau=np.asarray(rec_tau, dtype=float),
        )
        summ = rendezvous_metrics(res.t, res.x, res.v, sc.rendezvous_tolerance_m) if nan_at is None else {}
        summ.update(run_fields(worst_orth, nan_at, wall, float(res.t[-1]), self.seed, self.disturbance_params.enabled,
                               rate, sub, sc.controller.output_mode, "per-vehicle"))  # fmt: skip
        if nan_at is not None:
            summ.update({"t_final_s": float(res.t[-1]), "time_to_rendezvous_s": None})
        if peaks is not None:
            per = [p.report(limits, bd) for p, bd in zip(peaks, bounds)]
            summ["demand"] = {**(merge_reports(per, limits) or {}), "per_vehicle": per}
        if per_tick:
            summ.update(closest_approach(np.asarray(tick_t), np.asarray(tick_x, dtype=float)))
        else:
            summ.update(closest_approach(res.t, res.x))
        if rel is not None:
            summ["sensing"] = rel.summary()
        if sc.separation is not None:
            guard["min_barrier_m"] = [v if math.isfinite(v) else None for v in guard["min_barrier_m"]]
            summ["separation"] = {"min_distance_m": sc.separation.min_distance_m, **guard}
        res.summary = summ
        return res
