"""The ``camera`` sensor model (rdv_mav/sensing/camera.py): field of view, range, occlusion geometry,
noise growing with range, frame rate, latency jitter delivered in order, detection probability, seeded
determinism, and ``rdv-mav simulate`` flying on it."""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from rdv_mav.geometry import mat_t_mul
from rdv_mav.sensing import CameraMount, CameraSensorArray, CameraSensorParams, TruthState, relative_truth
from rdv_mav.sensing.camera import in_view, mount_rotation, occluded
from rdv_mav.sensing.so3 import IDENTITY, so3_exp, so3_log
from rdv_mav.simulation import FixedStepSimulator
from tests.conftest import paper

DT = 0.004
SPHERE = (CameraMount((0.0, 0.0, 0.0), 360.0, 180.0),)


def view(cam: CameraMount, los) -> bool:
    return in_view(mount_rotation(cam), 0.5 * math.radians(cam.hfov_deg), 0.5 * math.radians(cam.vfov_deg), los) is not None


def state(x, R=IDENTITY) -> TruthState:
    return TruthState(tuple(float(c) for c in x), (0.0, 0.0, 0.0), R, (0.0, 0.0, 0.0))


def test_field_of_view_and_mounting():
    fwd = CameraMount((0.0, 0.0, 0.0), 90.0, 70.0)
    assert view(fwd, (1.0, 0.0, 0.0)) and view(fwd, (1.0, 0.99, 0.0)) and not view(fwd, (1.0, 1.01, 0.0))
    assert view(fwd, (1.0, 0.0, 0.6)) and not view(fwd, (1.0, 0.0, 0.8))  # elevation 31° in, 39° out of ±35°
    assert not view(fwd, (-1.0, 0.0, 0.0))
    up = CameraMount((0.0, 90.0, 0.0), 90.0, 90.0)  # nose-up pitch: the optical axis is body -z (up in FRD)
    assert view(up, (0.0, 0.0, -1.0)) and not view(up, (1.0, 0.0, 0.0)) and not view(up, (0.0, 0.0, 1.0))
    back = CameraMount((0.0, 0.0, 180.0), 90.0, 70.0)
    assert view(back, (-1.0, 0.2, 0.1)) and not view(back, (1.0, 0.0, 0.0))
    half = CameraMount((0.0, 0.0, 0.0), 180.0, 180.0)  # the forward hemisphere
    assert view(half, (0.01, 1.0, 0.0)) and view(half, (0.01, 0.0, -1.0)) and not view(half, (-0.01, 1.0, 0.0))
    for los in [(1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (-0.3, -0.4, 0.2)]:
        assert view(SPHERE[0], los)


def test_occlusion_geometry():
    a, b = (0.0, 0.0, 0.0), (10.0, 0.0, 0.0)
    assert occluded(a, b, [(5.0, 0.4, 0.0)], 0.5)  # 0.4 m off the line of sight, radius 0.5
    assert not occluded(a, b, [(5.0, 0.6, 0.0)], 0.5)
    assert not occluded(a, b, [(11.0, 0.0, 0.0)], 0.5)  # beyond the target
    assert not occluded(a, b, [(-1.0, 0.0, 0.0)], 0.5)  # behind the observer
    assert not occluded(a, b, [(10.3, 0.0, 0.0)], 0.5)  # just behind the target: the marker faces the observer
    assert occluded(a, b, [(9.7, 0.3, 0.0)], 0.5)  # just in front of it
    assert not occluded(a, b, [(5.0, 0.0, 0.0)], 0.0)  # radius 0: no occlusion
    # in the sensor: 1 sees 3 only when 2 is out of the way; 2 is seen either way
    p = CameraSensorParams(cameras=SPHERE, detection_probability=1.0, position_std_m=0.0, position_std_per_m2=0.0,
                           attitude_std_rad=0.0, attitude_std_per_m=0.0)  # fmt: skip
    for y2, seen in [(0.0, {2}), (2.0, {2, 3})]:
        arr = CameraSensorArray(p, [[1, 2], [], []], seed=0)
        arr.sample(0.0, [state((0, 0, 0)), state((5, y2, 0)), state((10, 0, 0))])
        got = {o.target_id for o in arr.delivered(0, 1.0)}
        assert got == seen and arr.counts[0]["occluded"] == (1 if y2 == 0.0 else 0)


def test_range_view_and_reasons_are_counted():
    p = CameraSensorParams(max_range_m=20.0, detection_probability=1.0)  # one forward 90 x 70 camera
    arr = CameraSensorArray(p, [[1, 2, 3], [], [], []], seed=0)
    truth = [state((0, 0, 0)), state((19.9, 0, 0)), state((20.1, 0, 0)), state((-5, 0, 0))]
    assert arr.sample(0.0, truth) == 1
    assert [o.target_id for o in arr.delivered(0, 1.0)] == [2]
    assert arr.counts[0] == {"detected": 1, "out_of_range": 1, "out_of_view": 1, "occluded": 0, "missed": 0}
    # the observer's attitude moves its cameras: yawed 180°, it sees the vehicle behind it instead
    turned = [state((0, 0, 0), so3_exp((0.0, 0.0, math.pi))), *truth[1:]]
    arr2 = CameraSensorArray(p, [[1, 2, 3], [], [], []], seed=0)
    arr2.sample(0.0, turned)
    assert [o.target_id for o in arr2.delivered(0, 1.0)] == [4]


def pair_observations(p: CameraSensorParams, distance: float, frames: int, seed: int = 1):
    arr = CameraSensorArray(p, [[1], []], seed=seed)
    Rj = so3_exp((0.2, -0.1, 0.4))
    ti, tj = state((0, 0, 0)), TruthState((distance, 0.0, 0.0), (0.0, 0.0, 0.0), Rj, (0.0, 0.0, 0.0))
    out = []
    for k in range(frames):
        arr.sample(k / p.rate_hz, [ti, tj])
        out += arr.delivered(0, math.inf)
    return arr, out, relative_truth(ti, tj)


@pytest.mark.parametrize("distance", [2.0, 8.0, 16.0])
def test_noise_grows_with_range_as_stated_and_reported(distance):
    p = CameraSensorParams(cameras=SPHERE, detection_probability=1.0, max_range_m=50.0)
    _, obs, (pos, Rij, _, _) = pair_observations(p, distance, 3000)
    sp = p.position_std_m + p.position_std_per_m2 * distance**2
    sa = p.attitude_std_rad + p.attitude_std_per_m * distance
    assert all(o.position_std_m == sp and o.attitude_std_rad == sa for o in obs)
    dp = [o.position_body_m[k] - pos[k] for o in obs for k in range(3)]
    da = [c for o in obs for c in so3_log(mat_t_mul(Rij, o.R_rel))]
    # 9000 samples each: the sample standard deviation is within ~1.5 % (1 σ) of the true one
    assert statistics.pstdev(dp) == pytest.approx(sp, rel=0.06)
    assert statistics.pstdev(da) == pytest.approx(sa, rel=0.06)
    assert abs(statistics.fmean(dp)) < 4 * sp / math.sqrt(len(dp))
    assert all(o.velocity_body_mps is None and o.omega_rel_body_radps is None for o in obs)  # pose only
    assert all(o.quality == round(100 * (1 - distance / 50.0)) for o in obs)


def test_frame_rate_latency_jitter_in_order_and_detection_probability():
    p = CameraSensorParams(cameras=SPHERE)  # 30 Hz, 30-80 ms, p_d = 0.95
    arr = CameraSensorArray(p, [[1], []], seed=4)
    ti, tj = state((0, 0, 0)), state((5, 0, 0))
    got = []
    for k in range(int(round(20.0 / DT))):  # 20 s at 250 Hz
        t = k * DT
        arr.sample(t, [ti, tj])
        for o in arr.delivered(0, t):
            assert o.t_delivery_s <= t + 1e-9
            got.append(o)
    assert arr.frames == 600  # 30 Hz: the first tick at or after each k/30
    lat = [o.t_delivery_s - o.t_exposure_s for o in got]
    assert min(lat) >= 0.03 - 1e-12 and max(lat) <= 0.08 + DT  # FIFO may hold a frame behind a slower one
    assert 0.05 < statistics.fmean(lat) < 0.06  # uniform 30-80 ms: mean 55 ms (FIFO adds a little)
    assert all(b.t_delivery_s >= a.t_delivery_s and b.t_exposure_s > a.t_exposure_s for a, b in zip(got, got[1:]))
    # binomial(600, 0.95): mean 570, σ 5.3
    n = len(got) + len(arr.queues[0])  # the last frames are still in flight
    assert arr.counts[0]["detected"] == n and 570 - 25 < n < 570 + 25
    assert arr.counts[0]["missed"] == 600 - n


def test_seeded_and_reproducible():
    p = CameraSensorParams(cameras=SPHERE)
    a = pair_observations(p, 6.0, 200, seed=7)[1]
    b = pair_observations(p, 6.0, 200, seed=7)[1]
    c = pair_observations(p, 6.0, 200, seed=8)[1]
    assert a == b and a != c


CAMERA = ("sensing.mode='relative'", "sensing.model='camera'", "sensing.camera.cameras=[{hfov_deg=360, vfov_deg=180}]",
          "sensing.camera.max_range_m=100")  # fmt: skip


def test_simulate_flies_on_cameras_seeded():
    """``rdv-mav simulate`` in relative mode on cameras (all-round, 100 m range, the default noise, rate,
    latency and detection): every neighbour is tracked, nothing rejected, the summary carries the
    camera's counts; a rerun is bit-identical, another seed is not."""
    a = FixedStepSimulator(paper(*CAMERA)).run(2.0)
    b = FixedStepSimulator(paper(*CAMERA)).run(2.0)
    c = FixedStepSimulator(paper(*CAMERA, "sensing.seed=5")).run(2.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u) and a.summary["sensing"] == b.summary["sensing"]
    assert not np.array_equal(a.u, c.u)
    s = a.summary["sensing"]
    assert s["model"] == "camera" and s["camera"]["frames"] == 61
    counts = s["camera"]["per_vehicle"]
    assert sum(c["detected"] for c in counts) == s["observations"] > 0.9 * 8 * 61
    rows = [r for v in s["per_vehicle"] for r in v["neighbours"]]
    assert all(r["accepted"] > 40 and r["late"] == 0 for r in rows)
    assert s["graph"]["disconnected_ticks"] < 30  # out of use only until the first frame arrives


def test_the_sitl_sends_the_same_camera_detections_seeded():
    """The SITL's sensor component (sim/sensing.py) runs the same camera model: at the lockstep tick the
    same truth and seed give the same RDV_RELATIVE_POSE bytes, another seed others; the detections carry
    the range-dependent σ and quality, pose only; the summary counts each outcome."""
    from types import SimpleNamespace

    from rdv_mav.mavlink import dialect as mavlink
    from rdv_mav.sensing.camera import CameraSensorArray as Array
    from sim.sensing import SitlSensing

    states = [(10.0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0), (0, 10.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0),
              (0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0), (0, -10.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0),
              (-10.0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0)]  # fmt: skip
    slots = [SimpleNamespace(index=i, vehicle=SimpleNamespace(state=s)) for i, s in enumerate(states)]

    def run(*sets):
        sc = paper(*CAMERA, *sets)
        s = SitlSensing(sc, [v.system_id for v in sc.vehicles], sc.controller.period_s)
        assert isinstance(s.array, Array)
        out = [data for k in range(250) for _, data in s.due(10.0 + 0.004 * k, slots, released=True)]
        return out, s.summary()

    a, sa = run()
    b, _ = run()
    c, _ = run("sensing.seed=3")
    assert a == b and a != c and len(a) == sum(sa["observations_sent"]) > 0.85 * 8 * 30
    assert sa["model"] == "camera" and sa["camera"]["frames"] == 30
    m = mavlink.MAVLink(None).parse_buffer(a[0])[0]
    d = 10.0 if abs(math.hypot(m.x, m.y, m.z) - 10.0) < 1.0 else 10.0 * math.sqrt(2.0)  # the true range
    assert m.position_std == pytest.approx(0.01 + 0.001 * d * d, rel=1e-6) and m.flags == 0
    assert m.quality == round(100 * (1 - d / 100.0)) and m.get_srcComponent() == 100
    off, _ = run("sensing.sitl_sensor=false")
    assert off == []
