"""The batched engine against the per-vehicle reference (controller, dynamics, simulator), stacking,
noise, NaN handling and input checks. docs/batched.md explains the tolerances."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import ks_2samp

from rdv_mav.batched import (
    BatchedRigidBody,
    BatchedSimulator,
    BatchEngine,
    BatchParams,
    EdgeLayout,
    SwarmSpec,
    run_specs,
    run_trials,
)
from rdv_mav.batched.disturbances import BatchedDisturbances
from rdv_mav.batched.metrics import SpreadCalculator, diameter, summary_from_spread
from rdv_mav.batched.rotations import quat_to_rot
from rdv_mav.control.errors import ClassConditionError
from rdv_mav.dynamics import DisturbanceModel, DisturbanceParams, RigidBody, RigidBodyParams
from rdv_mav.dynamics.rate_loop import rate_loop_torque
from rdv_mav.geometry import quat_to_euler
from rdv_mav.geometry import quat_to_rot as quat_to_rot_1
from rdv_mav.measurement import AbsoluteMeasurement
from rdv_mav.simulation import FixedStepSimulator, SwarmController
from rdv_mav.simulation.metrics import pairwise_max, rendezvous_metrics
from tests.conftest import paper, scenario_from, small_raw

FIELDS = ["T_d", "T_d_dot", "T_d_ddot", "q_tilde", "q_ref_dot", "q_ref_ddot", "omega_ref", "omega_ref_dot",
          "omega_tilde", "tau"]  # fmt: skip
FULL_J = [[1.2, 0.05, 0.0], [0.05, 1.3, 0.02], [0.0, 0.02, 1.1]]
FULL_K = [[10.0, 0.5, 0.0], [0.5, 9.0, 0.3], [0.0, 0.3, 8.0]]


def _graph(kind: str, n: int, rng) -> tuple[list[list[int]], list[float]]:
    """1-based edges and weights that satisfy the gain condition (2 Σ a < m g = 19.6 N)."""
    if kind == "path":
        e = [[i, i + 1] for i in range(1, n)]
    elif kind == "star":  # hub degree n-1: the layout's overflow rows
        e = [[1, j] for j in range(2, n + 1)]
    elif kind == "complete":
        e = [[i, j] for i in range(1, n + 1) for j in range(i + 1, n + 1)]
    else:  # random connected: a random spanning tree plus extra edges
        perm = rng.permutation(n) + 1
        e = [sorted([int(perm[k]), int(perm[rng.integers(0, k)])]) for k in range(1, n)]
        for _ in range(n):
            i, j = sorted(rng.choice(n, 2, replace=False) + 1)
            if [i, j] not in e:
                e.append([int(i), int(j)])
    deg = np.bincount(np.array(e).ravel(), minlength=n + 1)
    a = 0.9 * 19.6133 / (2 * deg.max())
    return e, [float(min(1.0, a) * rng.uniform(0.5, 1.0)) for _ in e]


def _scenario(rng, n: int, kind: str, **controller):
    vehicles = [{"position_m": [float(k), 0.0, 0.0], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]} for k in range(n)]
    edges, weights = _graph(kind, n, rng)
    full = controller.pop("full_matrices", False)
    raw = small_raw(vehicles, edges, **controller)
    raw["graph"]["weights"] = weights
    raw["vehicle"]["max_thrust_N"] = 25.0  # the rate law's thrust clips at 1 for some states
    if full:
        raw["vehicle"]["inertia_kgm2"] = FULL_J
        raw["controller"]["K_omega_Nms"] = FULL_K
    return scenario_from(raw)


def _random_states(rng, n: int):
    """Positions/velocities on mixed scales (relative distances from 1e-4 m: the tanh series branch)."""
    scale = rng.choice([1e-4, 0.05, 1.0, 10.0], size=n)
    X = rng.normal(size=(3, n)) * scale
    V = rng.normal(size=(3, n)) * rng.choice([1e-4, 0.05, 1.0, 3.0], size=n)
    q = rng.normal(size=(4, n))
    q /= np.linalg.norm(q, axis=0)
    w = rng.normal(0.0, 1.0, (3, n))
    return X, V, q, w, rng.uniform(15.0, 25.0, n), rng.normal(0.0, 3.0, n)


def _per_vehicle(sc, X, V, q, w, us, uds, simultaneous):
    sw = SwarmController(sc)
    meas = [AbsoluteMeasurement(tuple(X[:, i]), tuple(V[:, i]), quat_to_rot_1(tuple(q[:, i])), tuple(w[:, i]), us[i], uds[i])
            for i in range(sc.n)]  # fmt: skip
    outs = sw.evaluate_simultaneous(meas) if simultaneous else sw.evaluate(meas)
    return sw, meas, outs


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    err = np.abs(a - b) / (1.0 + np.abs(b))
    assert err.max() <= 1e-9, f"{what}: worst relative/absolute error {err.max():.3g}"


def _check_against_reference(sc, ctrl, R, cols, X, V, q, w, us, uds, simultaneous):
    full = ctrl.full_outputs(R)
    sw, meas, outs = _per_vehicle(sc, X[:, cols], V[:, cols], q[:, cols], w[:, cols], us[cols], uds[cols], simultaneous)
    J = sc.vehicle.inertia_kgm2
    bw = sc.simulation.rate_loop_bandwidth_radps
    for i, o in enumerate(outs):
        c = cols[i]
        _close(full["u"][c], o.u, "u")
        _close(full["u_dot"][c], o.u_dot, "u_dot")
        for f in FIELDS:
            _close(full[f][:, c], getattr(o, f), f)
        cmd = sw.controllers[i].rate_command(o)
        _close(ctrl.omega_cmd[:, c], cmd.omega_cmd, "omega_cmd")
        _close(ctrl.thrust_normalised[c], cmd.thrust_normalised, "thrust_normalised")
        assert bool(ctrl.thrust_saturated[c]) == cmd.thrust_saturated
        if sc.controller.output_mode == "rate":
            _close(ctrl.u_cmd[c], cmd.thrust_normalised * sc.vehicle.max_thrust_N, "u_cmd")
            _close(ctrl.tau_cmd[:, c], rate_loop_torque(J, bw, cmd.omega_cmd, meas[i].omega_body), "tau_cmd (rate loop)")
        else:
            _close(ctrl.u_cmd[c], o.u, "u_cmd")
            _close(ctrl.tau_cmd[:, c], o.tau, "tau_cmd")


def _controller_for(specs):
    eng = BatchEngine(specs)
    return eng.controller


MEMBERS = list(itertools.product(["tanh", "algebraic"], ["paper", "saturated_damping"], [False, True], ["torque", "rate"]))


@pytest.mark.parametrize("saturation,tdc,drift,mode", MEMBERS)
def test_controller_matches_per_vehicle(saturation, tdc, drift, mode):
    """Every output (u, u̇, τ, the RCOutput fields, the rate command, the applied command), every
    class member, both neighbour-data modes, on random graphs and states, to 1e-9."""
    rng = np.random.default_rng(100 + MEMBERS.index((saturation, tdc, drift, mode)))
    for kind, n in (("random", 12), ("star", 9), ("path", 5), ("complete", 6)):
        sc = _scenario(rng, n, kind, saturation=saturation, thrust_direction=tdc, output_mode=mode,
                       drift_removal={"enabled": drift, "gain_N": 0.7}, full_matrices=drift)  # fmt: skip
        ctrl = _controller_for([SwarmSpec.from_scenario(sc)])
        for simultaneous in (False, True):
            X, V, q, w, us, uds = _random_states(rng, n)
            R = np.empty((9, n))
            quat_to_rot(q, R, np.empty((10, n)))
            ctrl.compute(np.concatenate([X, V]), R, w, us, uds, simultaneous=simultaneous)
            _check_against_reference(sc, ctrl, R, np.arange(n), X, V, q, w, us, uds, simultaneous)


def test_mixed_batch_matches_each_swarm():
    """Swarms with different class members, gains, sizes and graphs in one batch."""
    rng = np.random.default_rng(21)
    scs = [
        _scenario(rng, 7, "random", saturation="tanh", thrust_direction="paper", b=1.3),
        _scenario(rng, 4, "path", saturation="algebraic", thrust_direction="saturated_damping", omega_sat_radps=1.5),
        _scenario(rng, 10, "star", saturation="tanh", thrust_direction="saturated_damping",
                  drift_removal={"enabled": True, "gain_N": 1.0}, full_matrices=True),  # fmt: skip
        _scenario(rng, 5, "complete", saturation="algebraic", thrust_direction="paper", k_q_Nm=30.0),
    ]
    ctrl = _controller_for([SwarmSpec.from_scenario(s) for s in scs])
    M = sum(s.n for s in scs)
    X, V, q, w, us, uds = _random_states(rng, M)
    R = np.empty((9, M))
    quat_to_rot(q, R, np.empty((10, M)))
    for simultaneous in (False, True):
        ctrl.compute(np.concatenate([X, V]), R, w, us, uds, simultaneous=simultaneous)
        off = 0
        for s in scs:
            _check_against_reference(s, ctrl, R, np.arange(off, off + s.n), X, V, q, w, us, uds, simultaneous)
            off += s.n


def test_row_chunks_do_not_change_results():
    """The controller processes vehicles in row chunks (L2-sized); any chunking gives the same bits."""
    rng = np.random.default_rng(31)
    scs = [_scenario(rng, 9, "star", drift_removal={"enabled": True, "gain_N": 0.5}), _scenario(rng, 12, "random")]
    specs = [SwarmSpec.from_scenario(s) for s in scs]
    one = BatchEngine(specs).controller
    many = BatchEngine(specs, chunk_edges=7).controller
    assert len(one.chunks) == 1 and len(many.chunks) > 5
    M = 21
    X, V, q, w, us, uds = _random_states(rng, M)
    R = np.empty((9, M))
    quat_to_rot(q, R, np.empty((10, M)))
    for simultaneous in (False, True):
        outs = []
        for c in (one, many):
            c.compute(np.concatenate([X, V]), R, w, us, uds, simultaneous=simultaneous)
            outs.append({**c.full_outputs(R), "omega_cmd": c.omega_cmd.copy(), "u_cmd": c.u_cmd.copy()})
        for f in outs[0]:
            assert np.array_equal(outs[0][f], outs[1][f]), f


def test_layout_overflow_rows_sum_in_edge_order():
    """A star graph uses overflow rows; their sums equal a sequential loop over the edge list bit for bit."""
    rng = np.random.default_rng(2)
    M = 40
    src = np.r_[np.zeros(M - 1, int), np.arange(1, M)]
    dst = np.r_[np.arange(1, M), np.zeros(M - 1, int)]
    o = np.lexsort((dst, src))
    src, dst = src[o], dst[o]
    a = rng.uniform(0.1, 1.0, len(src))
    L = EdgeLayout.build(M, src, dst, a)
    assert L.n_rows > M and L.width < M - 1  # no n² padding for the hub
    Y = rng.normal(size=(3, M)) * 10.0 ** rng.integers(-6, 6, (3, M))
    G = np.empty((3, L.width, L.n_rows))
    out = np.empty((3, M))
    L.reduce(L.gather(Y, G) * L.weight, out)
    ref = np.zeros((3, M))
    for e in range(len(src)):
        ref[:, src[e]] += a[e] * Y[:, dst[e]]
    assert np.array_equal(out, ref)


def test_batched_rigid_body_step_is_bit_identical():
    rng = np.random.default_rng(4)
    for J in ((1.2416, 0, 0, 0, 1.2416, 0, 0, 0, 1.2416), tuple(np.ravel(FULL_J))):
        raw = small_raw([{"position_m": [float(k), 0, 0], "quaternion_wxyz": [1, 0, 0, 0]} for k in range(50)],
                        [[k, k + 1] for k in range(1, 50)])  # fmt: skip
        raw["vehicle"]["inertia_kgm2"] = np.reshape(J, (3, 3)).tolist()
        sc = scenario_from(raw)
        body = BatchedRigidBody(BatchParams.from_specs([SwarmSpec.from_scenario(sc)]))
        ref = RigidBody(RigidBodyParams(sc.vehicle.mass_kg, sc.vehicle.inertia_kgm2, sc.gravity_mps2))
        n = 50
        S = np.vstack([rng.normal(0, 5, (3, n)), rng.normal(0, 2, (3, n)), rng.normal(size=(4, n)), rng.normal(0, 3, (3, n))])
        S[6:10] /= np.linalg.norm(S[6:10], axis=0)
        u, tau = rng.uniform(0, 40, n), rng.normal(0, 2, (3, n))
        f, te = rng.normal(0, 0.5, (3, n)), rng.normal(0, 0.5, (3, n))
        expect = np.array([ref.step(tuple(S[:, i]), u[i], tuple(tau[:, i]), 0.004, tuple(f[:, i]), tuple(te[:, i])) for i in range(n)]).T
        body.step(S, u, tau, 0.004, f, te)
        assert np.array_equal(S, expect)


@pytest.mark.parametrize(
    "sets",
    [(), ("controller.output_mode='rate'",), ("simulation.neighbour_data='simultaneous'",),
     ("simulation.physics_substeps=2", "controller.saturation='algebraic'")],
)  # fmt: skip
def test_noise_free_run_tracks_fixed_step_simulator(sets):
    """Paper scenario, 4 s including vehicle 3's flip from upside down. The physics is bit-identical,
    so the runs differ only by the controller's rounding (1e-15 relative per tick, measured 3e-14 m
    after 10 s); 1e-9 leaves a margin of 1e4 for the flip's sensitivity."""
    sc = paper(*sets)
    a = FixedStepSimulator(sc, disturbances=False).run(4.0)
    b = BatchedSimulator(sc, disturbances=False).run(4.0)
    assert np.array_equal(a.t, b.t)
    assert np.abs(a.x - b.x).max() < 1e-9
    assert np.abs(a.v - b.v).max() < 1e-9
    assert np.abs(a.q - b.q).max() < 1e-9
    assert np.abs(a.omega - b.omega).max() < 1e-9
    _close(b.u, a.u, "u")
    _close(b.tau, a.tau, "tau")
    sa, sb = a.summary, b.summary
    assert set(sa) == set(sb) and sb["engine"] == "batched" and sa["engine"] == "per-vehicle"
    for k in ("max_pairwise_distance_m", "max_pairwise_speed_mps", "group_speed_mps", "peak_spread_m", "t_final_s"):
        assert sb[k] == pytest.approx(sa[k], rel=1e-9, abs=1e-9), k
    assert sb["time_to_rendezvous_s"] == sa["time_to_rendezvous_s"] and not sb["nan_detected"]
    assert sb["max_orthonormality_error"] < 1e-12


def _stack_scenarios():
    sc1 = paper("simulation.duration_s=1.2")
    rng = np.random.default_rng(5)
    sc2 = _scenario(rng, 3, "path", saturation="algebraic", thrust_direction="saturated_damping")
    raw = small_raw([{"position_m": [3.0 * np.cos(k), 3.0 * np.sin(k), 0.5 * k], "velocity_mps": [0.0, 0.2 * k, 0.0],
                      "quaternion_wxyz": [np.cos(0.3 * k), np.sin(0.3 * k), 0.0, 0.0]} for k in range(7)],
                    [[k, k % 7 + 1] for k in range(1, 8)], drift_removal={"enabled": True, "gain_N": 1.0})  # fmt: skip
    raw["vehicle"]["inertia_kgm2"] = FULL_J
    raw["disturbances"].update({"enabled": True, "force_max_N": 0.3})
    raw["simulation"]["duration_s"] = 2.0
    sc3 = scenario_from(raw)
    return [sc1, scenario_from(sc2.raw, "simulation.duration_s=1.6"), sc3]


def test_stacked_trials_equal_each_trial_alone():
    """Different sizes, graphs, gains, class members, noise settings and durations in one batch: each
    trial's outcome is bit-identical to running it alone (trials that end leave the batch)."""
    scs = _stack_scenarios()
    seeds = [3, 4, 5]
    together = run_trials(scs, seeds=seeds)
    for sc, seed, o in zip(scs, seeds, together):
        alone = run_trials([sc], seeds=[seed])[0]
        assert o.summary == alone.summary
        assert np.array_equal(o.spread, alone.spread) and np.array_equal(o.spread_t, alone.spread_t)
        assert o.seed == seed and o.summary["engine"] == "batched"
    assert [o.summary["t_final_s"] for o in together] == pytest.approx([1.2, 1.6, 2.0])
    assert together[0].summary["disturbances"] and not together[1].summary["disturbances"]


def test_trial_metrics_match_fixed_step_simulator():
    """run_trials' online metrics equal rendezvous_metrics on FixedStepSimulator's recorded run."""
    sc = paper("disturbances.enabled=false")
    o = run_trials([sc], seeds=[0], duration_s=3.0)[0]
    r = FixedStepSimulator(sc).run(3.0)
    ref = rendezvous_metrics(r.t, r.x, r.v, sc.rendezvous_tolerance_m)
    assert set(ref) <= set(o.summary)
    for k, v in ref.items():
        if isinstance(v, float):
            assert o.summary[k] == pytest.approx(v, rel=1e-9, abs=1e-9), k
        elif isinstance(v, list):
            assert np.allclose(o.summary[k], v, rtol=1e-9, atol=1e-9)
        else:
            assert o.summary[k] == v, k
    assert np.array_equal(o.spread_t, r.t)
    assert np.allclose(o.spread, pairwise_max(r.x), rtol=1e-9, atol=1e-9)
    assert 0.0 < o.summary["min_thrust_N"] <= o.summary["max_thrust_N"] <= 2 * 19.6133


def test_disturbances_follow_the_per_vehicle_distributions():
    """Same distributions as rdv_mav.dynamics.disturbances (two-sample KS on seeded samples)."""
    p = DisturbanceParams(enabled=True, force_max_N=0.5, torque_max_Nm=0.3, attitude_max_rad=0.5,
                          rate_max_radps=0.4, gyro_bias_radps=(0.1, -0.05, 0.02))  # fmt: skip
    n, K = 20, 100
    bd = BatchedDisturbances([p], [11], np.array([0, n]), p.sample_period_s)
    ref = DisturbanceModel(p, n, 11)
    b = [bd.sample(k) for k in range(K)]
    f = np.concatenate([x[0].T for x in b])
    t = np.concatenate([x[1].T for x in b])
    att = np.concatenate([x[2].T for x in b])
    rate = np.concatenate([x[3].T for x in b])
    rs = [ref.sample(i, k) for i in range(n) for k in range(K)]
    rf = np.array([s.force_N for s in rs])
    rt = np.array([s.torque_Nm for s in rs])
    ra = np.array([quat_to_euler(s.attitude_noise) for s in rs])
    rr = np.array([s.rate_noise_radps for s in rs])
    be = np.array([quat_to_euler(tuple(a)) for a in att])
    for name, x, y in (("|force|", np.linalg.norm(f, axis=1), np.linalg.norm(rf, axis=1)),
                       ("force x", f[:, 0], rf[:, 0]),
                       ("|torque|", np.linalg.norm(t, axis=1), np.linalg.norm(rt, axis=1)),
                       ("roll", be[:, 0], ra[:, 0]), ("pitch", be[:, 1], ra[:, 1]), ("yaw", be[:, 2], ra[:, 2]),
                       ("|rate - bias|", np.linalg.norm(rate - p.gyro_bias_radps, axis=1),
                        np.linalg.norm(rr - p.gyro_bias_radps, axis=1))):  # fmt: skip
        assert ks_2samp(x, y).pvalue > 1e-3, name
    assert np.linalg.norm(f, axis=1).max() <= 0.5 and np.abs(be).max() <= 0.5 + 1e-12
    # the streams do not depend on the block length
    small = BatchedDisturbances([p], [11], np.array([0, n]), p.sample_period_s, block=7)
    for k in range(K):
        assert all(np.array_equal(x, y) for x, y in zip(small.sample(k), b[k]))


def test_disturbed_trials_are_seeded_and_deterministic():
    sc = paper()
    a = run_trials([sc, sc], seeds=[1, 2], duration_s=1.0)
    b = run_trials([sc], seeds=[1], duration_s=1.0)
    assert np.array_equal(a[0].spread, b[0].spread)
    assert not np.array_equal(a[0].spread, a[1].spread)
    s = BatchedSimulator(sc, seed=1).run(1.0)
    assert np.allclose(s.summary["max_pairwise_distance_m"], a[0].summary["max_pairwise_distance_m"], rtol=1e-12)


def test_nan_state_is_detected_and_reported():
    sim = BatchedSimulator(paper("disturbances.enabled=false"))
    sim.initial_state[1, 7] = np.nan
    res = sim.run(1.0)
    s = res.summary
    assert s["nan_detected"] and s["nan_time_s"] == 0.0 and s["t_final_s"] == 0.0
    assert s["time_to_rendezvous_s"] is None and len(res.t) == 1


def test_nan_mid_run_stops_only_its_trial(monkeypatch):
    """A NaN appearing in one trial's state at t = 0.2 s is reported with its time; the other trials
    continue and equal their runs alone."""
    scs = _stack_scenarios()
    specs = [SwarmSpec.from_scenario(s, seed=k) for k, s in enumerate(scs)]
    original = BatchedRigidBody.step
    calls = {"n": 0}

    def poisoned(self, S, *args, **kw):
        original(self, S, *args, **kw)
        calls["n"] += 1
        if calls["n"] == 50 and self.M == sum(s.n for s in specs):  # after tick 49, in trial 2 (vehicle 2)
            S[3, specs[0].n + 1] = np.nan

    monkeypatch.setattr(BatchedRigidBody, "step", poisoned)
    out = run_specs(specs)
    monkeypatch.setattr(BatchedRigidBody, "step", original)
    bad = out[1].summary
    assert bad["nan_detected"] and bad["nan_time_s"] == pytest.approx(50 * 0.004)
    assert bad["max_pairwise_distance_m"] is None and bad["time_to_rendezvous_s"] is None
    assert np.all(np.isfinite(out[1].spread)) and out[1].spread_t[-1] < bad["nan_time_s"]
    for k in (0, 2):
        alone = run_specs([specs[k]])[0]
        assert out[k].summary == alone.summary and not out[k].summary["nan_detected"]


def test_controller_flags_non_finite_vehicles():
    eng = BatchEngine([SwarmSpec.from_scenario(paper("disturbances.enabled=false"))])
    assert eng.control(0) is None
    eng.advance(0)
    eng.S[10, 3] = np.inf
    bad = eng.control(1)
    assert bad is not None and bad[3] and not bad[0]  # vehicle 4, and not the far end of the path


def test_mismatched_trials_rejected_with_the_setting_named():
    base = paper()
    for sets, key in ((["controller.control_rate_hz=500"], "controller.control_rate_hz"),
                      (["controller.output_mode='rate'"], "controller.output_mode"),
                      (["simulation.physics_substeps=2"], "simulation.physics_substeps"),
                      (["simulation.neighbour_data='simultaneous'"], "simulation.neighbour_data"),
                      (["simulation.trajectory_rate_hz=25"], "simulation.trajectory_rate_hz"),
                      (["disturbances.sample_period_s=0.008"], "disturbances.sample_period_s")):  # fmt: skip
        with pytest.raises(ValueError, match=key.replace(".", r"\.")):
            run_trials([base, paper(*sets)], seeds=[0, 1], duration_s=0.1)
    with pytest.raises(ValueError, match="one seed per trial"):
        run_trials([base, base], seeds=[0], duration_s=0.1)
    with pytest.raises(ValueError, match="empty"):
        run_trials([], seeds=[], duration_s=0.1)
    with pytest.raises(ValueError, match="duration_s"):
        run_trials([base], seeds=[0], duration_s=-1.0)


def test_bad_swarm_arrays_rejected_with_the_fix_named():
    spec = SwarmSpec.from_scenario(paper())
    s = spec.initial_state
    ring = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 0]])
    assert spec.with_swarm(ring, 1.0, s).n == 5
    cases = [
        (np.array([[0, 1], [1, 7]]), 1.0, s, ValueError, "out of range"),
        (np.array([[0, 1], [2, 2]]), 1.0, s, ClassConditionError, "own neighbour"),
        (np.array([[0, 1], [1, 0], [1, 2], [2, 3], [3, 4]]), 1.0, s, ValueError, "duplicate edge"),
        (ring, -1.0, s, ClassConditionError, "finite and > 0"),
        (ring, np.nan, s, ClassConditionError, "finite and > 0"),
        (np.array([[0, 1], [2, 3], [3, 4]]), 1.0, s, ClassConditionError, "not connected"),
        (ring, 5.0, s, ClassConditionError, "gain condition"),
        (ring, 1.0, s[:, :12], ValueError, r"shape \(n, 13\)"),
        (np.array([[0.0, 1.0]]), 1.0, s, ValueError, "integer"),
    ]
    for e, w, st, exc, msg in cases:
        with pytest.raises(exc, match=msg):
            spec.with_swarm(e, w, st)
    zero_q = s.copy()
    zero_q[2, 6:10] = 0.0
    with pytest.raises(ValueError, match="vehicle 3 has a zero quaternion"):
        spec.with_swarm(ring, 1.0, zero_q)
    inf_x = s.copy()
    inf_x[0, 0] = np.inf
    with pytest.raises(ValueError, match="vehicle 1 is not finite"):
        spec.with_swarm(ring, 1.0, inf_x)
    with pytest.raises(ValueError, match=r"state: expected shape \(13, 5\)"):
        BatchEngine([spec], np.zeros((13, 4)))


def test_diameter_is_exact():
    rng = np.random.default_rng(8)
    clouds = [rng.normal(size=(3, 500)), rng.normal(size=(3, 300)) / 1.0,
              np.vstack([np.linspace(0, 1, 200), np.zeros(200), np.zeros(200)]),  # collinear
              np.zeros((3, 100))]  # fmt: skip
    sphere = rng.normal(size=(3, 400))
    clouds.append(sphere / np.linalg.norm(sphere, axis=0))  # every point a candidate
    for P in clouds:
        assert diameter(P) == pairwise_max(P.T[None])[0]
    offsets = np.array([0, 5, 10, 110, 115])
    X = rng.normal(size=(3, 115))
    got = SpreadCalculator(offsets)(X)
    for t in range(4):
        assert got[t] == pairwise_max(X[:, offsets[t]:offsets[t + 1]].T[None])[0]


def test_summary_from_spread_matches_rendezvous_metrics():
    rng = np.random.default_rng(9)
    t = np.arange(30) * 0.02
    x = rng.normal(size=(30, 6, 3)) * np.linspace(2, 0.01, 30)[:, None, None]
    v = rng.normal(size=(30, 6, 3))
    ref = rendezvous_metrics(t, x, v, 0.1)
    got = summary_from_spread(t, pairwise_max(x), v[-1].T, 0.1)
    assert got.keys() == ref.keys()
    for k in ref:
        assert np.allclose(got[k], ref[k], rtol=1e-12) if ref[k] is not None else got[k] is None
