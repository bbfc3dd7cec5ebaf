"""``rdv-mav bench --suite scale``: the batched engine from 10 to 10,000 vehicles.

A vehicle-step is one control evaluation plus one fixed-step RK4 physics step for one vehicle.
Measured in the same run, interleaved so that the shared machine's load hits both alike:

* **Full closed loop** (:class:`rdv_mav.batched.BatchEngine`: sensors, the RC law with both
  derivative levels, the command, one RK4 step; no disturbances, no metrics) for N = 10, 100,
  1,000, 10,000 on a ring lattice of degree 4 (each vehicle sensing its 2 nearest ids on either
  side, ``a_ij = 1``), from random positions, velocities and attitudes uniform on SO(3).
* **The plain reference**: vectorised numpy, fixed-step RK4 of the 18-state rigid body (position,
  velocity, rotation matrix, body rate) with a PD hover law on position and attitude and
  Gram-Schmidt re-orthonormalisation each step, written the ordinary way ((N, 3) and (N, 3, 3)
  arrays, ``@``, ``np.cross``), no per-vehicle Python loop. The ratio closed-loop / reference at
  N = 1,000 is the headline number (target >= 0.5).
* Controller-only cost per vehicle, physics-only cost, engine memory per vehicle (numpy
  allocations, tracemalloc), cost against degree (2, 4, 6, 10 at N = 1,000, ring lattice and a
  randomly relabelled one whose neighbour gathers have no memory locality), the converged regime
  (every relative distance and speed below the tanh series radius), the online metrics' cost, and
  stacked Monte Carlo trials of the paper scenario against the per-vehicle simulator.
"""

from __future__ import annotations

import statistics
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

from rdv_mav.batched import BatchEngine, SwarmSpec
from rdv_mav.batched.metrics import SpreadCalculator
from rdv_mav.bench.core import PAPER, machine_info, machine_line, write_json
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator

SIZES = (10, 100, 1000, 10000)
DEGREES = (2, 4, 6, 10)
DT = 0.004  # s, the paper's 250 Hz tick


# -- the plain reference ---------------------------------------------------------------------------
class PDHoverReference:
    """N rigid bodies, 18 states each, RK4 with a PD hover law held over the step (ZOH).

    ``ẋ = v``, ``m v̇ = m g e3 - u R e3``, ``Ṙ = R ω^×``, ``J ω̇ = τ - ω × Jω``; the law: desired
    force ``F = -k_x x - k_v v - m g e3`` (hover at the origin), ``u = ‖F‖``, desired thrust axis
    ``b3_d = -F/u`` with yaw reference ``b1 = e1``, attitude error
    ``e_R = ½ vee(R_dᵀR - RᵀR_d)``, ``τ = -k_R e_R - k_ω ω + ω × Jω``.
    """

    def __init__(self, n: int, seed: int = 0, m: float = 2.0, J: float = 1.2416, g: float = 9.80665) -> None:
        rng = np.random.default_rng(seed)
        self.m, self.g = m, g
        self.J = np.diag([J, J, J])
        self.Jinv = np.linalg.inv(self.J)
        self.kx, self.kv, self.kR, self.kw = 2.0, 3.0, 50.0, 10.0
        self.x = rng.normal(0.0, 1.0, (n, 3))
        self.v = rng.normal(0.0, 0.5, (n, 3))
        ax = rng.normal(size=(n, 3))
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        self.R = _axis_angle(ax, rng.uniform(0.0, 0.3, n))
        self.w = rng.normal(0.0, 0.1, (n, 3))

    def _hat(self, w: np.ndarray) -> np.ndarray:
        H = np.zeros(w.shape[:-1] + (3, 3))
        H[..., 0, 1], H[..., 0, 2] = -w[..., 2], w[..., 1]
        H[..., 1, 0], H[..., 1, 2] = w[..., 2], -w[..., 0]
        H[..., 2, 0], H[..., 2, 1] = -w[..., 1], w[..., 0]
        return H

    def _deriv(self, x, v, R, w, u, tau):
        vd = -(u / self.m)[:, None] * R[:, :, 2]
        vd[:, 2] += self.g
        Rd = R @ self._hat(w)
        wd = (tau - np.cross(w, w @ self.J.T)) @ self.Jinv.T
        return v, vd, Rd, wd

    def _control(self):
        x, v, R, w = self.x, self.v, self.R, self.w
        F = -self.kx * x - self.kv * v
        F[:, 2] -= self.m * self.g
        u = np.linalg.norm(F, axis=1)
        b3 = -F / u[:, None]
        b2 = np.cross(b3, np.array([1.0, 0.0, 0.0]))
        b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
        b1 = np.cross(b2, b3)
        Rd = np.stack([b1, b2, b3], axis=2)
        E = np.swapaxes(Rd, 1, 2) @ R - np.swapaxes(R, 1, 2) @ Rd
        eR = 0.5 * np.stack([E[:, 2, 1], E[:, 0, 2], E[:, 1, 0]], axis=1)
        tau = -self.kR * eR - self.kw * w + np.cross(w, w @ self.J.T)
        return u, tau

    def step(self, dt: float) -> None:
        u, tau = self._control()
        s = (self.x, self.v, self.R, self.w)
        k1 = self._deriv(*s, u, tau)
        k2 = self._deriv(*[a + 0.5 * dt * b for a, b in zip(s, k1)], u, tau)
        k3 = self._deriv(*[a + 0.5 * dt * b for a, b in zip(s, k2)], u, tau)
        k4 = self._deriv(*[a + dt * b for a, b in zip(s, k3)], u, tau)
        x, v, R, w = (a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
        # Gram-Schmidt on the columns
        c0 = R[:, :, 0] / np.linalg.norm(R[:, :, 0], axis=1, keepdims=True)
        c1 = R[:, :, 1] - np.sum(c0 * R[:, :, 1], axis=1, keepdims=True) * c0
        c1 /= np.linalg.norm(c1, axis=1, keepdims=True)
        self.x, self.v, self.w = x, v, w
        self.R = np.stack([c0, c1, np.cross(c0, c1)], axis=2)


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    K = np.zeros((len(axis), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K -= np.swapaxes(K, 1, 2)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * K + (1.0 - c) * (K @ K)


# -- the swarms ------------------------------------------------------------------------------------
def ring_lattice(n: int, degree: int, relabel_seed: int | None = None) -> np.ndarray:
    """Undirected edges of the ring lattice (i ~ i±1..±degree/2), optionally with the vehicle ids
    randomly permuted (same graph, no memory locality)."""
    i = np.arange(n)
    e = np.concatenate([np.stack([i, (i + k) % n], axis=1) for k in range(1, degree // 2 + 1)])
    if relabel_seed is not None:
        perm = np.random.default_rng(relabel_seed).permutation(n)
        e = perm[e]
    return e


def scale_spec(n: int, degree: int = 4, *, seed: int = 0, converged: bool = False, relabel: bool = False) -> SwarmSpec:
    """The paper's vehicle and gains on a ring lattice; ``a_ij = min(1, 0.45 m g / degree)`` keeps the
    gain condition. Random states (attitudes uniform on SO(3)); ``converged``: every vehicle within
    0.1 m and 0.1 m/s of the others (the tanh series branch everywhere)."""
    base = SwarmSpec.from_scenario(load_scenario(PAPER, ["disturbances.enabled=false"]))
    rng = np.random.default_rng(seed)
    s = np.zeros((n, 13))
    spread = 0.05 if converged else 10.0 * n ** (1.0 / 3.0)
    s[:, 0:3] = rng.uniform(-1.0, 1.0, (n, 3)) * spread
    s[:, 3:6] = rng.normal(0.0, 0.03 if converged else 1.0, (n, 3))
    q = rng.normal(size=(n, 4))
    s[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
    a = min(1.0, 0.45 * base.controller.alpha_w_N / degree)
    return base.with_swarm(ring_lattice(n, degree, relabel_seed=seed + 1 if relabel else None), a, s, name=f"ring{degree}-{n}")


# -- timing ----------------------------------------------------------------------------------------
def _rate(fn: Callable[[], None], n: int, steps: int) -> float:
    """Vehicle-steps per second of ``steps`` calls of ``fn`` for ``n`` vehicles."""
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    return n * steps / (time.perf_counter() - t0)


_STEPS = {10: 400, 100: 400, 1000: 150, 10000: 20}  # about 0.15 s per timed run here


def _steps(n: int, quick: bool) -> int:
    s = _STEPS.get(n, max(10, int(1.5e5 / n)))
    return max(5, s // 4) if quick else s


class _Loop:
    def __init__(self, spec: SwarmSpec) -> None:
        self.eng = BatchEngine([spec])
        self.k = 0
        for _ in range(3):
            self.tick()

    def tick(self) -> None:
        self.eng.control(self.k)
        self.eng.advance(self.k)
        self.k += 1

    def control_only(self) -> None:
        e = self.eng
        e.controller.compute(e.S[0:6], e.R, e.S[10:13], e.u_shared, e.u_dot_shared, simultaneous=False)

    def physics_only(self) -> None:
        c = self.eng.controller
        self.eng.body.step(self.eng.S, c.u_cmd, c.tau_cmd, DT)


def _engine_bytes(spec: SwarmSpec) -> int:
    """Peak numpy allocation (tracemalloc) for building the engine and running 3 ticks."""
    tracemalloc.start()
    tracemalloc.reset_peak()
    before = tracemalloc.get_traced_memory()[0]
    loop = _Loop(spec)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    del loop
    return peak - before


def _paired(loop: _Loop, ref: PDHoverReference, n: int, steps: int, repeats: int) -> tuple[list[float], list[float], list[float]]:
    """Closed-loop and reference rates measured alternately (so the shared machine's load hits
    both alike), and their ratios."""
    full, base = [], []
    for _ in range(repeats):
        base.append(_rate(lambda: ref.step(DT), n, steps))
        full.append(_rate(loop.tick, n, steps))
    return full, base, [f / b for f, b in zip(full, base)]


def _reference(n: int) -> PDHoverReference:
    ref = PDHoverReference(n)
    for _ in range(3):
        ref.step(DT)
    return ref


def bench_sizes(quick: bool, repeats: int) -> list[dict]:
    rows = []
    for n in SIZES:
        spec = scale_spec(n)
        loop = _Loop(spec)
        ref = _reference(n)
        steps = _steps(n, quick)
        full, base, ratios = _paired(loop, ref, n, steps, repeats)
        ctrl = [_rate(loop.control_only, n, steps) for _ in range(repeats)]
        phys = [_rate(loop.physics_only, n, steps) for _ in range(repeats)]
        rows.append(
            {
                "n_vehicles": n,
                "degree": 4,
                "directed_edges": int(loop.eng.controller.n_edges),
                "steps_per_run": steps,
                "repeats": repeats,
                "closed_loop_vehicle_steps_per_s_median": statistics.median(full),
                "closed_loop_vehicle_steps_per_s_all": full,
                "reference_vehicle_steps_per_s_median": statistics.median(base),
                "reference_vehicle_steps_per_s_all": base,
                "ratio_median": statistics.median(ratios),
                "ratio_all": ratios,
                "controller_ns_per_vehicle_median": 1e9 / statistics.median(ctrl),
                "physics_rk4_ns_per_vehicle_median": 1e9 / statistics.median(phys),
                "engine_bytes_per_vehicle": _engine_bytes(spec) / n,
                "reference_state_finite": bool(np.isfinite(ref.x).all() and np.abs(ref.x).max() < 1e3),
            }
        )
    return rows


def bench_degree(quick: bool, repeats: int, n: int = 1000) -> list[dict]:
    rows = []
    ref = _reference(n)
    for relabel in (False, True):
        for d in DEGREES:
            loop = _Loop(scale_spec(n, d, relabel=relabel))
            steps = _steps(n, quick)
            full, base, ratios = _paired(loop, ref, n, steps, repeats)
            ctrl = [_rate(loop.control_only, n, steps) for _ in range(repeats)]
            rows.append(
                {
                    "n_vehicles": n,
                    "degree": d,
                    "relabelled": relabel,
                    "closed_loop_vehicle_steps_per_s_median": statistics.median(full),
                    "reference_vehicle_steps_per_s_median": statistics.median(base),
                    "ratio_median": statistics.median(ratios),
                    "controller_ns_per_vehicle_median": 1e9 / statistics.median(ctrl),
                }
            )
    return rows


def bench_converged(quick: bool, repeats: int, n: int = 1000) -> dict:
    loop = _Loop(scale_spec(n, 4, converged=True))
    ref = _reference(n)
    steps = _steps(n, quick)
    full, base, ratios = _paired(loop, ref, n, steps, repeats)
    ctrl = [_rate(loop.control_only, n, steps) for _ in range(repeats)]
    return {
        "n_vehicles": n,
        "degree": 4,
        "closed_loop_vehicle_steps_per_s_median": statistics.median(full),
        "reference_vehicle_steps_per_s_median": statistics.median(base),
        "ratio_median": statistics.median(ratios),
        "controller_ns_per_vehicle_median": 1e9 / statistics.median(ctrl),
    }


def bench_metrics(quick: bool) -> list[dict]:
    """Cost of one online spread sample (exact max pairwise distance) per vehicle."""
    rows = []
    for n in SIZES:
        loop = _Loop(scale_spec(n))
        calc = SpreadCalculator(loop.eng.offsets)
        reps = 5 if quick else 20
        t0 = time.perf_counter()
        for _ in range(reps):
            calc(loop.eng.S[0:3])
        rows.append({"n_vehicles": n, "spread_sample_ns_per_vehicle": (time.perf_counter() - t0) / reps / n * 1e9})
    return rows


def bench_stacked_trials(quick: bool, repeats: int) -> dict:
    """Paper-scenario trials (5 vehicles, disturbances on) stacked in one batch, against the
    per-vehicle FixedStepSimulator running one trial."""
    sc = load_scenario(PAPER)
    trials = 40 if quick else 200
    spec = SwarmSpec.from_scenario(sc)
    specs = [SwarmSpec.from_scenario(sc, seed=s) for s in range(trials)]
    eng = BatchEngine(specs)
    n = eng.M
    k = [0]

    def tick():
        eng.control(k[0])
        eng.advance(k[0])
        k[0] += 1

    steps = 100 if quick else 300
    tick()
    batched = [_rate(tick, n, steps) for _ in range(repeats)]
    dur = 0.4 if quick else 1.2
    pv = []
    for r in range(repeats):
        t0 = time.perf_counter()
        FixedStepSimulator(sc, seed=r).run(dur)
        pv.append(spec.n * round(dur / DT) / (time.perf_counter() - t0))
    return {
        "trials": trials,
        "vehicles": n,
        "batched_vehicle_steps_per_s_median": statistics.median(batched),
        "per_vehicle_engine_vehicle_steps_per_s_median": statistics.median(pv),
        "speedup": statistics.median(batched) / statistics.median(pv),
    }


def run_scale_suite(*, quick: bool, json_path: str | None = None) -> dict:
    """Run the suite, print the table, optionally write JSON; returns the JSON-able results."""
    info = machine_info()
    repeats = 2 if quick else 5
    print(machine_line(info, quick, numpy=True))
    print("\nfull closed loop (sensors + RC law + command + RK4), ring lattice degree 4, median of "
          f"{repeats}; reference = plain numpy RK4 18-state + PD hover + re-orthonormalisation")
    print(f"  {'N':>6} {'closed loop':>14} {'reference':>14} {'ratio':>6} {'ctrl ns/veh':>12} {'RK4 ns/veh':>11} {'bytes/veh':>10}")
    sizes = bench_sizes(quick, repeats)
    for r in sizes:
        print(f"  {r['n_vehicles']:>6} {r['closed_loop_vehicle_steps_per_s_median'] / 1e6:>10.3f} M/s "
              f"{r['reference_vehicle_steps_per_s_median'] / 1e6:>10.3f} M/s {r['ratio_median']:>6.2f} "
              f"{r['controller_ns_per_vehicle_median']:>12.0f} {r['physics_rk4_ns_per_vehicle_median']:>11.0f} "
              f"{r['engine_bytes_per_vehicle']:>10.0f}", flush=True)  # fmt: skip
    print("\ncost against degree, N = 1000: closed loop M vehicle-steps/s (ratio to the reference), controller ns/vehicle")
    deg = bench_degree(quick, repeats)
    for relabel in (False, True):
        cells = [r for r in deg if r["relabelled"] == relabel]
        label = "relabelled ring" if relabel else "ring lattice   "
        print(f"  {label} " + "  ".join(f"d={r['degree']:>2}: {r['closed_loop_vehicle_steps_per_s_median'] / 1e6:.3f} "
                                        f"({r['ratio_median']:.2f}) {r['controller_ns_per_vehicle_median']:.0f} ns" for r in cells),
              flush=True)  # fmt: skip
    conv = bench_converged(quick, repeats)
    print(f"\nconverged regime (all |x_ij| < 0.3 m, |v_ij| < 0.3 m/s: tanh series), N = 1000: "
          f"{conv['closed_loop_vehicle_steps_per_s_median'] / 1e6:.3f} M/s ({conv['ratio_median']:.2f} of the reference), "
          f"controller {conv['controller_ns_per_vehicle_median']:.0f} ns/vehicle")  # fmt: skip
    met = bench_metrics(quick)
    print("online metrics (exact max pairwise distance, one sample): "
          + ", ".join(f"N={r['n_vehicles']}: {r['spread_sample_ns_per_vehicle']:.0f} ns/vehicle" for r in met)
          + "  (not in the closed-loop figures; run_trials takes one sample per 1/trajectory_rate_hz)")  # fmt: skip
    st = bench_stacked_trials(quick, repeats)
    print(f"stacked Monte Carlo: {st['trials']} paper trials ({st['vehicles']} vehicles, disturbances on) "
          f"{st['batched_vehicle_steps_per_s_median'] / 1e6:.3f} M vehicle-steps/s, per-vehicle engine "
          f"{st['per_vehicle_engine_vehicle_steps_per_s_median'] / 1e3:.1f} k/s: {st['speedup']:.0f}x", flush=True)  # fmt: skip
    n1000 = next(r for r in sizes if r["n_vehicles"] == 1000)
    targets = {"N1000_closed_loop_ge_half_reference": bool(n1000["ratio_median"] >= 0.5)}
    print(f"\nN = 1000: closed loop / reference = {n1000['ratio_median']:.2f} (target >= 0.5: "
          f"{'met' if targets['N1000_closed_loop_ge_half_reference'] else 'NOT met'})")
    doc = {"suite": "scale", "quick": quick, "machine": info, "vehicle_step": "one control evaluation + one RK4 step",
           "sizes": sizes, "degree": deg, "converged": conv, "metrics": met, "stacked_trials": st, "targets": targets}  # fmt: skip
    write_json(json_path, doc)
    return doc


def run_scale_bench(json_path: str | None = None, quick: bool = False) -> int:
    """The ``rdv-mav bench`` entry point (``BENCH_SUITES`` signature): runs the suite, exit code 0."""
    run_scale_suite(quick=quick, json_path=json_path)
    return 0
