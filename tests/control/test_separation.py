"""Formations and the minimum-separation guard (docs/separation.md, docs/decisions.md D60-D64): the
filter's logic, the bridge keeping a stale vehicle in the guard, the GNSS-bias config check, a formation
reaching its offsets, dense starts in-process, and the guard over MAVLink in lockstep rate mode."""

from __future__ import annotations

import json
import math
import random
import subprocess
import sys

import numpy as np
import pytest

from rdv_mav.bridge.measurement import BridgeMeasurement, NeighbourSample, SafetyModel
from rdv_mav.config import ConfigError
from rdv_mav.control.separation import (
    SafetyNeighbour,
    SeparationParams,
    barrier_value,
    filter_thrust,
    pair_barrier,
    stale_ball,
)
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator
from tests.sitl_harness import ROOT, random_port_base

DENSE = ROOT / "configs" / "separation_dense.toml"
FOUR = ROOT / "configs" / "separation_four.toml"
THREE = ROOT / "configs" / "three_rate.toml"
P = SeparationParams(1.0, 2.0, 4.0, 1.0, 0.83, 1.0, 2.0, 9.80665)
UP = (0.0, 0.0, -1.0)  # level, FRD: up is -z
HOVER = (0.0, 0.0, -2.0 * 9.80665)  # T_d of hover, body frame


def test_far_vehicles_leave_the_command_unchanged():
    r = filter_thrust(P, (1.0, 0.5, -19.0), UP, (SafetyNeighbour(2, (30.0, 0.0, 0.0), (0.0, 0.0, 0.0)),))
    assert not r.active and r.T_d == (1.0, 0.5, -19.0) and r.feasible


def test_closing_pair_is_pushed_apart_and_holds_the_cbf_condition():
    """Vehicle 2 is 3 m ahead (+x) closing at 2 m/s; the nominal command pushes towards it. The filtered
    acceleration along n is at most -R/2 (the cooperative half), and the change is the smallest that
    does it (only along n)."""
    x, v = (3.0, 0.0, 0.0), (-2.0, 0.0, 0.0)
    T_nom = (4.0, 1.0, HOVER[2])
    r = filter_thrust(P, T_nom, UP, (SafetyNeighbour(2, x, v),))
    h, n, R = pair_barrier(P, x, v, 0.0, 0.0, 0.0, True)
    a_x = r.T_d[0] / P.mass_kg
    assert r.active and r.feasible and a_x <= -0.5 * R + 1e-6 and a_x < 0.0
    assert r.T_d[1] == pytest.approx(1.0) and r.T_d[2] == pytest.approx(HOVER[2])  # projection: only along n


def test_a_stale_neighbour_takes_full_responsibility():
    x, v = (3.0, 0.0, 0.0), (-1.0, 0.0, 0.0)
    coop = filter_thrust(P, HOVER, UP, (SafetyNeighbour(2, x, v, cooperative=True),))
    alone = filter_thrust(P, HOVER, UP, (SafetyNeighbour(2, x, v, cooperative=False),))
    assert alone.T_d[0] < coop.T_d[0] < 0.0


def test_projection_respects_the_acceleration_bound_and_reports_infeasible():
    """Squeezed between two closing vehicles on one line, no acceleration satisfies both: the result
    stays within |a| <= a_cap and says it is infeasible."""
    others = (SafetyNeighbour(2, (1.6, 0.0, 0.0), (-3.0, 0.0, 0.0)), SafetyNeighbour(3, (-1.6, 0.0, 0.0), (3.0, 0.0, 0.0)))
    r = filter_thrust(P, HOVER, UP, others)
    a = (r.T_d[0] / 2.0, r.T_d[1] / 2.0, r.T_d[2] / 2.0 + 9.80665)
    assert r.active and not r.feasible and math.sqrt(sum(c * c for c in a)) <= P.max_accel_mps2 + 1e-6


def test_barrier_sign_and_stale_ball_growth():
    assert barrier_value(P, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0)) > 0.0
    assert barrier_value(P, (1.5, 0.0, 0.0), (-2.0, 0.0, 0.0)) < 0.0
    r1, r2 = stale_ball(1.0, 10.0, 4.0)[0], stale_ball(2.0, 10.0, 4.0)[0]
    assert r1 == pytest.approx(12.0) and r2 == pytest.approx(28.0)


def _sample(j: int, t_us: int, pos) -> NeighbourSample:
    return NeighbourSample(j, t_us, t_us // 4000, pos, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 19.6, 0.0)


def test_stale_vehicle_stays_in_the_guard_with_a_growing_ball():
    """Vehicle 2 is heard once; long after the consensus has faded it out (fade 0 beyond fade_end_s),
    the guard still holds it, as a non-cooperating ball of radius v_max age + a_max age²/2."""
    m = BridgeMeasurement(1, [2, 3], mass_kg=2.0, gravity_mps2=9.80665, fade_start_s=0.1, fade_end_s=0.5,
                          max_extrapolation_s=0.2, with_own_velocity=False,
                          safety=SafetyModel(10.0, 4.0, 0.1))  # fmt: skip
    m.own.t_att_us = m.own.t_pos_us = 0
    m.own.position_m = (0.0, 0.0, -20.0)
    assert m.table.offer(_sample(2, 0, (3.0, 0.0, -20.0)))
    inp, used = m.build(2_000_000)  # 2 s later
    assert used[0] == (2, 0, 0.0)  # faded out of the consensus
    assert [o.vehicle_id for o in inp.others] == [2] and m.safety_unheard_ticks == 1  # 3 never heard
    o = inp.others[0]
    assert not o.cooperative and o.radius_m == pytest.approx(10.0 * 2 + 0.5 * 4.0 * 4)
    assert filter_thrust(P, HOVER, UP, inp.others).active  # and it still pushes vehicle 1 away
    fresh, _ = m.build(40_000)
    assert fresh.others[0].cooperative and fresh.others[0].radius_m < 0.01


def test_gnss_bias_must_fit_inside_the_minimum_distance():
    from sim.config import parse_sitl

    ok = parse_sitl(load_scenario(FOUR))
    assert len(ok.gnss_bias_ned_m) == 4 and all(math.dist(b, (0, 0, 0)) == pytest.approx(0.2) for b in ok.gnss_bias_ned_m)
    with pytest.raises(ConfigError, match=r"sitl.gnss_bias_m = 0.45.*2 x gnss_bias_m \+ separation.margin_m = 1.1"):
        parse_sitl(load_scenario(FOUR, ["sitl.gnss_bias_m=0.45"]))


def test_formation_offsets_closer_than_the_minimum_distance_are_refused():
    sets = [f"vehicles.{k}.formation_offset_m=[{0.3 * k}, 0, 0]" for k in range(1, 5)]
    with pytest.raises(ConfigError, match="formation_offset_m.*at least separation.min_distance_m"):
        load_scenario(FOUR, sets)


def test_formation_converges_to_its_offsets():
    """Three vehicles, no guard: x_j - x_i -> d_j - d_i (shared NED), the rest of the law unchanged."""
    d = [(0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (0.0, 3.0, -1.0)]
    sc = load_scenario(THREE, [f"vehicles.{k + 1}.formation_offset_m={list(d[k])}" for k in range(3)])
    res = FixedStepSimulator(sc).run(40.0)
    x = res.x[-1]
    for i in range(3):
        for j in range(3):
            err = np.linalg.norm((x[j] - x[i]) - (np.array(d[j]) - np.array(d[i])))
            assert err < 0.05, (i, j, err)
    assert res.summary["closest_approach_m"] > 0.0 and len(res.summary["closest_approach_pairs"]) == 3


def _dense_start(rng: random.Random, n: int) -> list[str]:
    """Random positions within a 6 m cube, random velocities (|v| <= 0.5 m/s), every pair inside
    the guaranteed set (tools/separation_study.py draws the same way)."""
    from rdv_mav.config.controller import separation_params

    p = separation_params(load_scenario(DENSE))
    while True:
        x = [np.array([rng.uniform(0, 6), rng.uniform(0, 6), -20 + rng.uniform(-3, 3)]) for _ in range(n)]
        v = [np.array([rng.uniform(-1, 1) for _ in range(3)]) * 0.5 / math.sqrt(3) for _ in range(n)]
        if all(barrier_value(p, tuple(x[j] - x[i]), tuple(v[j] - v[i])) >= 0.0 for i in range(n) for j in range(i + 1, n)):
            break
    sets = []
    for k in range(n):
        sets += [f"vehicles.{k + 1}.position_m={[float(c) for c in x[k]]}", f"vehicles.{k + 1}.velocity_mps={[float(c) for c in v[k]]}"]
    return sets


def test_dense_starts_inside_the_set_never_come_closer_than_the_limit():
    rng = random.Random(11)
    for _ in range(3):
        sc = load_scenario(DENSE, _dense_start(rng, 6), mavlink=False)
        s = FixedStepSimulator(sc).run(6.0).summary
        assert s["closest_approach_m"] >= sc.separation.min_distance_m, s["closest_approach_pairs"]


def test_the_same_start_without_the_guard_collides():
    """The check can fail: two vehicles 2 m apart with consensus pulling them together meet to well
    below the limit with the guard off."""
    sets = ["vehicles.1.position_m=[0, 0, -20]", "vehicles.2.position_m=[2, 0, -20]"]
    on = FixedStepSimulator(load_scenario(DENSE, sets)).run(8.0).summary
    off = FixedStepSimulator(load_scenario(DENSE, [*sets, "separation.enabled=false"])).run(8.0).summary
    assert on["closest_approach_m"] >= 1.0 > 0.5 > off["closest_approach_m"]


def test_guard_over_mavlink_lockstep_rate_mode_on_ground_truth(tmp_path):
    """Four bridges and the SITL (PX4 personality, lockstep, rate mode) with a 0.2 m GNSS bias per
    vehicle: every pair's closest approach on the SITL's ground truth stays above D - 2 x bias, the
    safety data reach every vehicle (not only graph neighbours), the run is deterministic and a
    bridge's log re-executes bit-exactly."""
    out = tmp_path / "run"
    w = 10
    base = random_port_base(4 * w)
    sets = [f"sitl.bind_port_base={base}", f"sitl.offboard_port_base={base + w}", f"sitl.gcs_port={base + 2 * w}",
            f"bridge.neighbour_port_base={base + 3 * w}"]  # fmt: skip
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(FOUR), "--clock", "lockstep", "--duration", "8", "--quiet", "--no-plots",
           "--out", str(out), *[a for s in sets for a in ("--set", s)]]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["deterministic"] is True
    assert s["closest_approach_m"] >= 1.0 - 2 * 0.2, s["closest_approach_pairs"]
    assert len(s["closest_approach_pairs"]) == 6
    b1 = json.loads((out / "bridge1" / "summary.json").read_text())
    assert b1["output_mode"] == "rate" and b1["counters"]["separation_active_ticks"] > 0
    assert b1["neighbours"]["3"]["received"] > 1000  # vehicle 3 is not a graph neighbour of 1 (ring 1-2-3-4)
    # the guard is inside the bridge's pure tick: the log re-executes bit for bit
    r = subprocess.run([sys.executable, "-m", "rdv_mav", "replay", str(out / "bridge1" / "bridge.tlog"), "--check"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0 and "0 mismatches" in r.stdout + r.stderr, (r.stdout + r.stderr)[-2000:]


def test_batched_engine_refuses_the_guard_with_a_clear_error():
    from rdv_mav.batched import BatchedSimulator

    with pytest.raises(ConfigError, match="separation.enabled = true: the batched engine.*--engine per-vehicle"):
        BatchedSimulator(load_scenario(FOUR))


def test_formation_with_the_guard_on_reaches_offsets_outside_the_rest_boundary():
    """Offsets 3 m apart (beyond the 2.02 m a pair at rest needs to be inside the set): the guard
    lets the formation form exactly and no pair comes closer than D on the way."""
    d = [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (3.0, 3.0, 0.0), (0.0, 3.0, 0.0)]
    sc = load_scenario(FOUR, [f"vehicles.{k + 1}.formation_offset_m={list(d[k])}" for k in range(4)])
    res = FixedStepSimulator(sc).run(30.0)
    x = res.x[-1]
    err = max(np.linalg.norm((x[j] - x[0]) - np.array(d[j])) for j in range(1, 4))
    assert err < 0.1, err
    assert res.summary["closest_approach_m"] >= sc.separation.min_distance_m


def test_realtime_bridge_sends_its_state_to_every_vehicle_not_only_graph_neighbours(tmp_path):
    """Realtime (unicast UDP, real sockets on 127.0.0.1): with the guard on, vehicle 1's bridge sends
    its RDV_NEIGHBOUR_STATE to vehicles 2, 3 and 4, though its ring neighbours are 2 and 4 only, and
    its consensus still weighs only 2 and 4."""
    import socket

    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.bridge.daemon import Bridge
    from rdv_mav.bridge.loop import Sockets
    from rdv_mav.mavlink import rdv_mav_dialect as mavlink
    from rdv_mav.mavlink.tlog import TlogWriter

    base = random_port_base(50)
    sc = load_scenario(FOUR, [f"bridge.neighbour_port_base={base}", f"bridge.autopilot_port_base={base + 20}"])
    socks = []
    b = None
    try:
        for j in (2, 3, 4):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", base + j - 1))
            s.settimeout(5.0)
            socks.append(s)
        b = Bridge(sc, parse_bridge(sc), 0, clock="realtime", out_dir=tmp_path / "b")
        endpoints = Sockets(b)  # the bridge's own sockets, as its run loop opens them
        b.attach(endpoints.ap_ep, endpoints.nb_ep, TlogWriter(tmp_path / "b" / "bridge.tlog"))
        b.outbox.neighbour_state(1_000_000, b.meas.own, b.control.u_N, b.control.u_dot_Nps, b.vid, 0)
        mav = mavlink.MAVLink(None)
        for j, s in zip((2, 3, 4), socks):
            m = mav.parse_char(s.recv(1024))
            assert m is not None and m.get_type() == "RDV_NEIGHBOUR_STATE" and m.vehicle_id == 1, j
        assert sorted(b.ctrl.consensus.weights) == [2, 4] and b.nbr_ids == [2, 3, 4]
    finally:
        for s in socks:
            s.close()
        if b is not None:
            for ep in (b.ap_ep, b.nb_ep):
                ep.close()
            b.tlog.close()


def test_the_study_results_hold_and_the_docs_quote_them():
    """docs/results/separation.json (tools/separation_study.py): no dense start inside the set came
    closer than the limit, in-process or over MAVLink, the start outside the set failed, and
    docs/separation.md quotes the file's figures."""
    r = json.loads((ROOT / "docs" / "results" / "separation.json").read_text())
    ip, mv, out = r["in_process"], r["mavlink"], r["outside"]
    assert ip["n_samples"] >= 50 and ip["below_limit"] == 0 and ip["min_closest_approach_m"] >= r["limit_m"]
    assert {s["n"] for s in ip["samples"]} == {6, 8, 10}
    assert len(mv["samples"]) >= 3 and all(m["deterministic"] and m["output_mode"] == "rate" for m in mv["samples"])
    assert mv["min_closest_approach_m"] >= mv["limit_true_m"]
    assert out["at_c_fail"]["closest_approach_m"] < r["limit_m"] and out["at_c_fail_mavlink"]["closest_approach_m"] < r["limit_m"]
    assert out["c_fail_mps"] > out["c_set_mps"] and out["at_c_set"]["closest_approach_m"] >= r["limit_m"]
    doc = (ROOT / "docs" / "separation.md").read_text()
    for v in (ip["min_closest_approach_m"], mv["min_closest_approach_m"], out["at_c_fail_mavlink"]["closest_approach_m"],
              out["c_set_mps"], out["c_fail_mps"]):  # fmt: skip
        assert f"{v:.3f}" in doc, v


def test_exact_projection_agrees_with_a_long_dykstra_run():
    """The active-set projection against Dykstra's algorithm run long, on random feasible sets of
    1-6 half-spaces and the acceleration ball: feasible, and the same point to 1e-3 (the ball is
    handled by tangent cuts, to 1e-7 of its radius)."""
    import rdv_mav.control.separation as S

    rng = random.Random(5)
    for _ in range(200):
        hs = []
        for _k in range(rng.randint(1, 6)):
            n = np.array([rng.gauss(0, 1) for _ in range(3)])
            n /= np.linalg.norm(n)
            hs.append((float(n[0]), float(n[1]), float(n[2]), rng.uniform(-1.5, 2.0)))
        a0 = tuple(rng.uniform(-6, 6) for _ in range(3))
        old = S._ITERATIONS
        S._ITERATIONS = 20000
        try:
            slow = S._dykstra(a0, hs, 4.0)
        finally:
            S._ITERATIONS = old
        ok = all(h[0] * slow[0] + h[1] * slow[1] + h[2] * slow[2] - h[3] <= 1e-6 for h in hs)
        if not ok:  # an empty set: nothing to compare
            continue
        fast = S._project(a0, hs, 4.0)
        assert all(h[0] * fast[0] + h[1] * fast[1] + h[2] * fast[2] - h[3] <= 1e-6 for h in hs)
        assert np.linalg.norm(fast) <= 4.0 * (1 + 1e-6)
        assert np.linalg.norm(np.array(fast) - np.array(slow)) < 1e-3, (a0, hs, fast, slow)
        assert np.linalg.norm(np.array(fast) - a0) <= np.linalg.norm(np.array(slow) - a0) + 1e-4


def _flee_from_a_dead_neighbour(speed_limit_mps: float, seconds: float = 20.0) -> tuple[float, int, int]:
    """Issue 22's kill: vehicle 2 is heard once, 3 m away, then never again. Vehicle 1 (level, 1 kg,
    configs/small_quad_mission.toml's guard: a_cap = a_b = 8, a_t = 3.25, τ = 0.84 s) holds hover
    and lets the guard move it, as a double integrator at 100 Hz, while vehicle 2's ball grows for
    ``seconds``. The own velocity reaches the filter only through the bridge's measurement layer
    (no drift removal). Returns (max speed m/s, infeasible ticks, speed-limited ticks)."""
    p = SeparationParams(1.0, 8.0, 8.0, 3.25, 0.84, 1.0, 1.0, 9.80665, speed_limit_mps=speed_limit_mps)
    m = BridgeMeasurement(1, [2], mass_kg=1.0, gravity_mps2=9.80665, fade_start_s=0.1, fade_end_s=0.5,
                          max_extrapolation_s=0.2, with_own_velocity=False,
                          safety=SafetyModel(10.0, 8.0, 0.1))  # fmt: skip
    m.own.t_att_us = m.own.t_pos_us = 0
    x, v = [0.0, 0.0, -10.0], [0.0, 0.0, 0.0]
    assert m.table.offer(_sample(2, 0, (3.0, 0.0, -10.0)))
    hover = (0.0, 0.0, -9.80665)
    vmax, infeasible, limited, dt = 0.0, 0, 0, 0.01
    for k in range(1, int(seconds / dt) + 1):
        m.own.position_m, m.own.velocity_mps = tuple(x), tuple(v)
        inp, _ = m.build(k * 10_000)
        assert inp.v_own_body is not None
        r = filter_thrust(p, hover, UP, inp.others, inp.v_own_body)
        infeasible += not r.feasible
        limited += r.speed_limited
        a = [r.T_d[i] - hover[i] for i in range(3)]  # level: body = NED, a = T_d/m - g up
        for i in range(3):
            v[i] += a[i] * dt
            x[i] += v[i] * dt
        vmax = max(vmax, math.sqrt(sum(c * c for c in v)))
    return vmax, infeasible, limited


def test_a_dead_neighbours_ball_does_not_push_the_survivor_past_its_speed_envelope():
    """D145: the ball grows at 10 + 8 age m/s, faster than any survivor within a 6 m/s envelope, so
    it swallows the survivor within about a second whatever it does. Without the speed envelope the
    guard flees at a_cap (the fence's 6 m/s trips, as measured in issue 22); with the bridge's
    envelope (fence 6 m/s less the 0.5 m/s margin) the commanded speed stays within 5.5 m/s for the
    whole 20 s, up to the sampling's creep: a command held for dt with a component at a_cap across
    the velocity settles at sqrt(V² + dt a_cap²/γ_v) = 5.529 m/s (docs/separation.md), and the
    ticks the ball is not escaped within the envelope are counted infeasible."""
    before, _, never = _flee_from_a_dead_neighbour(math.inf)
    assert before > 100.0 and never == 0  # 8 m/s² for ~20 s: far past the fence's 6 m/s
    after, infeasible, limited = _flee_from_a_dead_neighbour(5.5)
    assert 5.0 < after <= math.sqrt(5.5**2 + 0.01 * 8.0**2 / 2.0) + 1e-9 < 6.0  # backs away, within the envelope
    assert limited > 1000 and infeasible > 1000


def test_the_speed_envelope_clips_only_what_leaves_it():
    """The speed half-space v̂·a <= γ_v (V² - ‖v‖²) / (2 ‖v‖): a command accelerating a vehicle at
    the limit along its velocity loses that component, one braking passes bit for bit, and with no
    limit (the default) or no velocity the filter is the one without the envelope."""
    p = P._replace(speed_limit_mps=5.0)
    far = (SafetyNeighbour(2, (30.0, 0.0, 0.0), (0.0, 0.0, 0.0)),)
    push = (2.0 * 3.0, 0.0, HOVER[2])  # 3 m/s² forward
    r = filter_thrust(p, push, UP, far, (5.0, 0.0, 0.0))
    assert r.active and r.speed_limited and r.feasible and abs(r.T_d[0]) < 1e-9
    brake = (-2.0 * 3.0, 0.0, HOVER[2])
    assert filter_thrust(p, brake, UP, far, (5.0, 0.0, 0.0)) == filter_thrust(P, brake, UP, far)
    assert filter_thrust(P, push, UP, far, (5.0, 0.0, 0.0)) == filter_thrust(P, push, UP, far)
    assert filter_thrust(p, push, UP, far) == filter_thrust(P, push, UP, far)
    slow = filter_thrust(p, push, UP, far, (1.0, 0.0, 0.0))  # far below the limit: implied by a_cap
    assert not slow.active and slow.T_d == push


def test_the_bridge_gives_the_guard_its_fences_speed_less_the_margin():
    """D145's wiring: with [separation] and bridge.geofence on, the guard's speed limit is the fence's
    maximum less separation.speed_margin_mps; off with the fence off; a margin that leaves nothing is
    a config error naming both keys."""
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.bridge.tick.build import build_tick

    mission = ROOT / "configs" / "small_quad_mission.toml"

    def limit(sets: list[str]) -> float:
        sc = load_scenario(mission, sets)
        return build_tick(sc, parse_bridge(sc), 0, {}, lockstep=True).ctrl.separation.speed_limit_mps

    assert limit([]) == 6.0 - 0.5
    assert limit(["separation.speed_margin_mps=1.5"]) == 4.5
    assert limit(["bridge.geofence.enabled=false"]) == math.inf
    with pytest.raises(ConfigError, match=r"separation.speed_margin_mps.*bridge.geofence.max_speed_mps"):
        limit(["separation.speed_margin_mps=6"])
