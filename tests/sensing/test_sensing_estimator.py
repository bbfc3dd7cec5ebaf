"""The relative sensor and the per-neighbour estimator (rdv_mav/sensing/): the SO(3) maps, the
propagation against the kinematics, convergence and consistency with noise, exact data taken
exactly, latency compensation, outlier gating and seeded determinism."""

from __future__ import annotations

import math

import pytest

from rdv_mav.geometry import mat_mul, mat_t_mul
from rdv_mav.sensing import (
    EstimatorParams,
    IdealSensorArray,
    IdealSensorParams,
    Observation,
    RelativeEstimator,
    TruthState,
    relative_truth,
)
from rdv_mav.sensing.so3 import chi2_quantile, so3_exp, so3_log

W_I = (0.3, -0.2, 0.5)  # rad/s, constant body rates
W_J = (-0.4, 0.1, 0.25)
R_J0 = so3_exp((0.5, 0.2, -0.1))
DT = 0.004


def truth(t: float, accel=(0.0, 0.0, 0.0)) -> tuple[TruthState, TruthState]:
    """Observer i at the origin (world), j on a parabola; both spinning at constant body rates."""
    Ri = so3_exp(tuple(c * t for c in W_I))
    Rj = mat_mul(R_J0, so3_exp(tuple(c * t for c in W_J)))
    x0, v0 = (5.0, -2.0, 1.0), (1.0, 0.5, -0.3)
    xj = tuple(x0[k] + v0[k] * t + 0.5 * accel[k] * t * t for k in range(3))
    vj = tuple(v0[k] + accel[k] * t for k in range(3))
    return TruthState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Ri, W_I), TruthState(xj, vj, Rj, W_J)


def errors(est, ti, tj) -> tuple[float, float, float, float]:
    p, R, v, _ = relative_truth(ti, tj)
    return (math.dist(p, est.x_rel_body), math.dist(v, est.v_rel_body),
            math.sqrt(sum(c * c for c in so3_log(mat_t_mul(R, est.R_rel)))), math.dist(tj.omega_body, est.omega_body))  # fmt: skip


def fly(sensor: IdealSensorParams, params: EstimatorParams, seconds: float, accel=(0.0, 0.0, 0.0), seed: int = 3):
    """Run one observer/target pair at 250 Hz; returns the estimator and the per-tick errors."""
    arr = IdealSensorArray(sensor, [[1], [0]], DT, seed)
    est = RelativeEstimator([2], params)
    out = []
    for k in range(int(round(seconds / DT)) + 1):
        t = k * DT
        ti, tj = truth(t, accel)
        arr.sample(t, [ti, tj])
        est.gyro(t, ti.omega_body)
        for o in arr.delivered(0, t):
            est.observe(o)
        e = est.estimates(t)[0]
        if e is not None:
            out.append((t, *errors(e, ti, tj)))
    return est, out


def test_so3_maps_and_the_gate_quantile():
    for v in [(0.0, 0.0, 0.0), (1e-7, -2e-7, 3e-9), (0.3, -1.2, 0.8), (3.1, 0.0, 0.05)]:
        assert math.dist(so3_log(so3_exp(v)), v) < 1e-12
    assert so3_exp((0.0, 0.0, 0.0)) == (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    # chi-square quantiles (scipy.stats.chi2.ppf): 0.9999 at 3, 6, 12 dof; the median at 6
    for p, dof, q in [(0.9999, 3, 21.107513466), (0.9999, 6, 27.856341236), (0.9999, 12, 39.134403882),
                      (0.5, 6, 5.348120627)]:  # fmt: skip
        assert chi2_quantile(p, dof) == pytest.approx(q, rel=1e-8)


@pytest.mark.parametrize("acceleration", ["constant_velocity", "thrust"])
def test_propagation_matches_the_kinematics(acceleration):
    """d/dt(R_iᵀx_ij) = -ω_i × R_iᵀx_ij + R_iᵀv_ij, Ṙ_ij = R_ij ω_j^× - ω_i^× R_ij: with the gyro held in
    uneven steps the track carried 2 s matches the truth to rounding (constant rates; the thrust
    model with both vehicles level and non-rotating thrusts, a constant inertial acceleration)."""
    params = EstimatorParams(acceleration=acceleration, mass_kg=2.0)
    est = RelativeEstimator([2], params)
    if acceleration == "thrust":  # u_i = 30 N, u_j = 10 N along each body's -z, no rotation
        global W_I, W_J, R_J0
        saved = (W_I, W_J, R_J0)
        W_I, W_J, R_J0 = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), so3_exp((0.0, 0.0, 0.0))
        accel = (0.0, 0.0, (30.0 - 10.0) / 2.0)  # R_iᵀ v̇_ij = (u_i e3 - u_j R_ij e3)/m, level: +10 m/s² down
    else:
        saved, accel = None, (0.0, 0.0, 0.0)
    try:
        ti, tj = truth(0.0, accel)
        p, R, v, w = relative_truth(ti, tj)
        est.gyro(0.0, ti.omega_body)
        est.own_thrust(0.0, 30.0)
        est.neighbour_thrust(2, 0.0, 10.0)
        assert est.observe(Observation(1, 2, 0.0, 0.0, p, R, v, w))
        for k, t in enumerate([0.013, 0.4, 0.41, 1.2, 1.7]):  # later gyro samples (the same rate)
            est.gyro(t, ti.omega_body)
            est.own_thrust(t + 0.001 * k, 30.0)
        for t in (0.5, 2.0):
            e = est.estimates(t)[0]
            ep, ev, ea, ew = errors(e, *truth(t, accel))
            assert ep < 1e-12 and ev < 1e-12 and ea < 1e-12 and ew < 1e-12, (t, ep, ev, ea, ew)
    finally:
        if saved is not None:
            W_I, W_J, R_J0 = saved


def test_exact_observations_are_taken_exactly():
    """No noise: the estimate at each exposure is the sensor's value bit for bit (what makes relative
    mode agree with the shared frame); the body rate is ω_j = R_ijᵀ(ω_i + ω_ij) to rounding."""
    sensor = IdealSensorParams(twist=True)
    arr = IdealSensorArray(sensor, [[1], [0]], DT, 0)
    est = RelativeEstimator([2], EstimatorParams())
    for k in range(300):
        t = k * DT
        ti, tj = truth(t, (0.3, -0.2, 1.0))
        arr.sample(t, [ti, tj])
        est.gyro(t, ti.omega_body)
        (obs,) = arr.delivered(0, t)
        assert est.observe(obs)
        e = est.estimates(t)[0]
        p, R, v, _ = relative_truth(ti, tj)
        assert e.x_rel_body == p and e.v_rel_body == v and e.R_rel == R and e.age_s == 0.0
        assert math.dist(e.omega_body, W_J) < 1e-14
    assert est.stats()[2].rejected == 0


def test_estimator_converges_and_is_consistent_with_noise():
    """Pose only at 30 Hz, 50 ms latency, 5 cm / 0.01 rad noise, the target accelerating (unmodelled,
    covered by the process noise): after 10 s the errors are small and the NIS matches its dof."""
    sensor = IdealSensorParams(rate_hz=30.0, latency_s=0.05, position_std_m=0.05, attitude_std_rad=0.01)
    params = EstimatorParams(acceleration="constant_velocity", accel_psd_m2ps3=0.1, rate_psd_rad2ps3=0.01)
    est, out = fly(sensor, params, 12.0, accel=(0.1, 0.0, -0.05))
    tail = [r for r in out if r[0] >= 6.0]
    rms = [math.sqrt(sum(r[k] ** 2 for r in tail) / len(tail)) for k in (1, 2, 3, 4)]
    assert rms[0] < 0.06 and rms[1] < 0.15 and rms[2] < 0.01 and rms[3] < 0.05, rms
    s = est.stats()[2]
    assert s.rejected == 0 and s.late == 0 and s.accepted == 12 * 30 + 1 - 2  # the last 50 ms are in flight
    assert 0.6 < s.nis_mean / s.nis_dof < 1.5, s


def test_latency_is_compensated_to_the_control_instant():
    """100 ms latency, exact data, constant velocities and rates: carried forward on the buffered gyro
    the estimate is the truth NOW, though each observation is 0.1 s old."""
    sensor = IdealSensorParams(rate_hz=50.0, latency_s=0.1, twist=True)
    est, out = fly(sensor, EstimatorParams(acceleration="constant_velocity"), 3.0)
    assert all(r[1] < 1e-9 and r[2] < 1e-9 and r[3] < 1e-9 and r[4] < 1e-9 for r in out)
    stale = relative_truth(*truth(2.9))[0], relative_truth(*truth(3.0))[0]
    assert math.dist(*stale) > 0.05  # what an uncompensated 0.1 s old observation would be off by


def test_outliers_are_rejected_and_a_lost_track_restarts():
    sensor = IdealSensorParams(rate_hz=50.0, position_std_m=0.02, attitude_std_rad=0.005)
    params = EstimatorParams(acceleration="constant_velocity", accel_psd_m2ps3=0.1, reinit_after=5)
    est, _ = fly(sensor, params, 4.0)
    before = est.stats()[2]
    assert before.rejected == 0
    t = 4.0 + DT
    ti, tj = truth(t)
    p, R, _, _ = relative_truth(ti, tj)
    est.gyro(t, ti.omega_body)
    bad = Observation(1, 2, t, t, (p[0] + 3.0, p[1], p[2]), R, None, None, 0.02, 0.005)
    assert not est.observe(bad)
    e = est.estimates(t)[0]
    assert errors(e, ti, tj)[0] < 0.1  # unaffected
    assert est.stats()[2].rejected == 1 and est.stats()[2].nis_max > 1e3
    assert not est.observe(Observation(1, 2, t - 0.5, t, p, R, None, None, 0.02, 0.005))  # out of order
    assert est.stats()[2].late == 1
    for k in range(1, 6):  # the target "really" moved 3 m: the 5th consecutive rejection restarts the track
        tk = t + k * 0.02
        est.gyro(tk, ti.omega_body)
        ok = est.observe(bad._replace(t_exposure_s=tk, t_delivery_s=tk))
        assert ok == (k >= 4)
    s = est.stats()[2]
    assert s.reinits == 1 and s.rejected == 5


def test_sensor_noise_is_seeded():
    sensor = IdealSensorParams(rate_hz=30.0, position_std_m=0.1, attitude_std_rad=0.02, twist=True,
                               velocity_std_mps=0.1, rate_std_radps=0.05)  # fmt: skip

    def observations(seed):
        arr = IdealSensorArray(sensor, [[1], [0]], DT, seed)
        obs = []
        for k in range(100):
            arr.sample(k * DT, list(truth(k * DT)))
            obs += arr.delivered(0, k * DT) + arr.delivered(1, k * DT)
        return obs

    a, b, c = observations(7), observations(7), observations(8)
    assert a == b and a != c and len(a) == 2 * 12
    e1, e2 = fly(sensor, EstimatorParams(), 1.0, seed=5)[1], fly(sensor, EstimatorParams(), 1.0, seed=5)[1]
    assert e1 == e2


def test_continuing_from_the_last_estimate_is_bit_identical():
    """Between observations a track's estimate continues from the previous tick's (rdv_mav/sensing/
    estimator.py ``cache``) instead of propagating from the last exposure again: every estimate is the
    same bit for bit as with the continuation turned off (noisy 30 Hz pose, 48 ms latency, thrust input,
    late thrust samples)."""
    sensor = IdealSensorParams(rate_hz=30.0, latency_s=0.048, position_std_m=0.05, attitude_std_rad=0.01)
    params = EstimatorParams(mass_kg=2.0, gyro_noise_psd_rad2ps=2e-4)
    runs = []
    for cached in (True, False):
        arr = IdealSensorArray(sensor, [[1], [0]], DT, 5)
        est = RelativeEstimator([2], params)
        out = []
        for k in range(int(round(3.0 / DT)) + 1):
            t = k * DT
            ti, tj = truth(t, (0.2, -0.1, 0.05))
            arr.sample(t, [ti, tj])
            est.gyro(t, ti.omega_body)
            if k:
                est.own_thrust(t - DT, 19.0 + 0.1 * math.sin(t))
                if k % 3 == 0:  # the neighbour's thrust, heard late, stamped in the past
                    est.neighbour_thrust(2, t - 3 * DT, 20.0 + 0.2 * math.cos(t))
            for o in arr.delivered(0, t):
                est.observe(o)
            if not cached:
                est.tracks[2].cache = None
            out.append(est.estimates(t)[0])
        runs.append(out)
    assert runs[0] == runs[1] and sum(e is not None for e in runs[0]) > 700


@pytest.mark.parametrize("modelled", [True, False])
def test_the_gyro_noise_term_keeps_the_filter_consistent(modelled):
    """A far neighbour (40 m) and a noisy gyro (white, 2e-4 rad²/s: the paper's 0.5 rad/s every 4 ms):
    the propagation turns the frame with the noise, moving the prediction by |p| δφ. With the gyro term
    in the process model (D221) the NIS per dof stays near 1 and nothing is rejected; without it the
    filter is overconfident (NIS per dof > 2) and the gate throws good observations away."""
    import random

    psd = 2e-4
    sensor = IdealSensorParams(rate_hz=50.0, latency_s=0.02, position_std_m=0.05, attitude_std_rad=0.01)
    params = EstimatorParams(acceleration="constant_velocity", accel_psd_m2ps3=0.01, rate_psd_rad2ps3=0.01,
                             gyro_noise_psd_rad2ps=psd if modelled else 0.0)  # fmt: skip
    arr = IdealSensorArray(sensor, [[1], [0]], DT, 2)
    est = RelativeEstimator([2], params)
    rng = random.Random(9)
    s = math.sqrt(psd / DT)  # per-sample σ of a white noise of this density held for DT
    far = TruthState((40.0, -10.0, 5.0), (0.0, 0.0, 0.0), R_J0, (0.0, 0.0, 0.0))
    for k in range(int(round(20.0 / DT)) + 1):
        t = k * DT
        ti = TruthState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), so3_exp(tuple(c * t for c in W_I)), W_I)
        arr.sample(t, [ti, far])
        est.gyro(t, tuple(w + s * rng.gauss() for w in W_I))
        for o in arr.delivered(0, t):
            est.observe(o)
        est.estimates(t)
    st = est.stats()[2]
    per_dof = st.nis_mean / st.nis_dof
    if modelled:
        assert 0.6 < per_dof < 1.6 and st.rejected <= 2, st
    else:
        assert per_dof > 2.0, st
