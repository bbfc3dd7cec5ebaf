"""Relative sensing over MAVLink (docs/sensing.md "Over MAVLink"): the RDV_RELATIVE_POSE message, the
SITL's sensor component (sim/sensing.py) and the bridge's relative mode (rdv_mav/bridge/sensing.py).

The lockstep test flies the paper scenario through ``rdv-mav swarm`` (real processes, UDP on
127.0.0.1) in relative mode with exact ideal sensors and compares it with the in-process relative
simulator; the same recording then shows, by bit-exact re-execution, that the bridge never uses the
neighbours' absolute states."""

from __future__ import annotations

import collections
import csv
import json
import math
import random
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rdv_mav.geometry import euler_to_quat, quat_to_rot
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink import relative_pose
from rdv_mav.mavlink.fastcodec import FastDecoder, msgid_v2
from rdv_mav.mavlink.tlog import TlogWriter, iter_tlog
from rdv_mav.replay.reexec import reexecute
from rdv_mav.sensing import Observation
from rdv_mav.simulation import FixedStepSimulator
from sim.sensing import SitlSensing
from tests.bridge_harness import swarm, swarm_ports
from tests.conftest import ROOT, paper

RELATIVE = ("sensing.mode=relative", "sensing.ideal.twist=true")
CALM = ("disturbances.enabled=false", "sitl.motor_time_constant_s=0")
DURATION_S = 4.0
NB_ID = mavlink.MAVLink_rdv_neighbour_state_message.id
_FAST = FastDecoder([mavlink.MAVLink_rdv_relative_pose_message])


def _obs(twist: bool) -> Observation:
    R = quat_to_rot(euler_to_quat(0.3, -0.2, 2.5))
    return Observation(3, 4, 12.004, 12.004, (101.25, -37.5, 4.125), R, (0.5, -1.0, 0.25) if twist else None,
                       (0.1, 0.2, -0.3) if twist else None, 0.05, 0.01, 0.02 if twist else 0.0, 0.03 if twist else 0.0)  # fmt: skip


@pytest.mark.parametrize("twist", [True, False])
def test_relative_pose_round_trip(twist):
    """Packed by the sensor component (system 3, component 100), parsed by pymavlink and by the fast
    decoder to the same fields, back to the observation to float32 precision; without the twist its
    fields are zero and flagged absent."""
    mav = mavlink.MAVLink(None, srcSystem=3, srcComponent=relative_pose.SENSOR_COMPONENT_ID)
    frame = relative_pose.pack(mav, _obs(twist), 12_004_000)
    (m,) = mavlink.MAVLink(None).parse_buffer(frame)
    assert m.get_type() == "RDV_RELATIVE_POSE" and (m.get_srcSystem(), m.get_srcComponent()) == (3, 100)
    assert (m.time_usec, m.vehicle_id, m.observed_id, m.quality, m.flags) == (12_004_000, 3, 4, 100, int(twist))
    name, f, src, comp = _FAST.decode(frame)
    assert f == relative_pose.fields_of(m) and relative_pose.valid(f)
    back = relative_pose.observation(f, 12.004, 12.01)
    ref = _obs(twist)
    assert np.allclose(back.position_body_m, ref.position_body_m, atol=2e-5)
    assert np.allclose(back.R_rel, ref.R_rel, atol=1e-6)
    assert (back.velocity_body_mps is None) == (not twist) and back.position_std_m == pytest.approx(0.05)
    if twist:
        assert np.allclose(back.omega_rel_body_radps, ref.omega_rel_body_radps, atol=1e-7)
    bad = list(f)
    bad[4:8] = [0.0, 0.0, 0.0, 0.0]
    assert not relative_pose.valid(tuple(bad))
    bad = list(f)
    bad[2] = math.nan
    assert not relative_pose.valid(tuple(bad))


def _slots(states):
    return [SimpleNamespace(index=i, vehicle=SimpleNamespace(state=s)) for i, s in enumerate(states)]


def test_sitl_sensor_component_is_seeded_and_deterministic():
    """The SITL's sensors, noisy, 50 Hz, 48 ms latency: the same truth and seed give the same bytes;
    another seed other bytes; nothing is observed before the release."""
    sc = paper("sensing.mode=relative", "sensing.ideal.rate_hz=50", "sensing.ideal.latency_s=0.048",
               "sensing.ideal.position_std_m=0.05", "sensing.ideal.attitude_std_rad=0.01")  # fmt: skip
    rng = random.Random(1)
    states = [(*(rng.uniform(-50, 50) for _ in range(6)), *euler_to_quat(0.1 * k, 0.2, -0.3 * k), 0.1, 0.0, -0.1)
              for k in range(sc.n)]  # fmt: skip

    def run(seed_sc):
        s = SitlSensing(seed_sc, [v.system_id for v in seed_sc.vehicles], seed_sc.controller.period_s)
        assert s.due(10.0, _slots(states), released=False) == []
        out = []
        for k in range(100):
            out += [(slot.index, data) for slot, data in s.due(10.0 + 0.004 * k, _slots(states), released=True)]
        return out, s.summary()

    a, sa = run(sc)
    b, _ = run(sc)
    c, _ = run(paper("sensing.mode=relative", "sensing.seed=7", "sensing.ideal.rate_hz=50",
                     "sensing.ideal.position_std_m=0.05"))  # fmt: skip
    assert a == b and a != c
    # 0.396 s at 50 Hz: 20 samples, 18 of them delivered by the end (48 ms latency); 4 edges, both ways
    assert len(a) == 18 * 8 and sa["observations_sent"] == [18, 36, 36, 36, 18]
    (m,) = mavlink.MAVLink(None).parse_buffer(a[0][1])
    assert m.time_usec == 10_000_000 and m.get_srcComponent() == 100 and m.position_std == pytest.approx(0.05)


# --- through rdv-mav swarm ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def relative_swarm(tmp_path_factory):
    """The paper scenario in lockstep, relative mode, exact ideal sensors with twist, 4 s."""
    out = tmp_path_factory.mktemp("relative") / "run"
    return out, swarm(out, *CALM, *RELATIVE, duration=DURATION_S, timeout=300)


def _ground_truth(out: Path) -> dict[float, np.ndarray]:
    rows: dict[float, np.ndarray] = {}
    with open(out / "sitl" / "ground_truth.csv") as f:
        for r in csv.DictReader(f):
            x = rows.setdefault(round(float(r["t_s"]), 6), np.zeros((5, 3)))
            x[int(r["vehicle"]) - 1] = (float(r["x_m"]), float(r["y_m"]), float(r["z_m"]))
    return rows


def _max_difference(res, gt: dict[float, np.ndarray]) -> tuple[float, int]:
    d, n = 0.0, 0
    for k, t in enumerate(np.round(res.t, 6)):
        if float(t) in gt:
            d = max(d, float(np.linalg.norm(res.x[k] - gt[float(t)], axis=1).max()))
            n += 1
    return d, n


def _spread(x: np.ndarray) -> float:
    return max(float(np.linalg.norm(x[a] - x[b])) for a in range(5) for b in range(a + 1, 5))


def test_relative_swarm_flies_like_the_in_process_relative_simulator(relative_swarm, monkeypatch):
    """Lockstep relative mode against ``rdv-mav simulate`` in relative mode, same settings.

    Not bit-exact, for one reason and a rounding: at t = 0 the in-process simulator gives every
    vehicle its neighbours' thrusts of that same instant (D8), while a bridge's first tick has heard no
    neighbour's (u, u̇) yet and weighs every neighbour 0 (D163); and the wire is float32 (telemetry,
    RDV_RELATIVE_POSE, setpoints). Measured over these 4 s: 0.48 m of a 77 m spread against the plain
    in-process run (the first tick's difference, 1e-5 m at 20 ms, grows with the divergent start: 1.1 m
    of 130 m at 8 s); 3.3e-7 m against the in-process run given the bridge's first tick (neighbours
    weighed 0 at t = 0), i.e. the float32 rounding alone (9.1e-7 m at 8 s). The same holds in the shared frame (tests/bridge/test_bridge_e2e.py
    compares the whole 130 s run to 10 %)."""
    out, s = relative_swarm
    assert s["lockstep_lost_setpoints"] == [0] * 5 and all(rc == 0 for rc in s["exit_codes"].values())
    gt = _ground_truth(out)
    plain = FixedStepSimulator(paper(*RELATIVE), disturbances=False).run(DURATION_S)
    d_plain, n = _max_difference(plain, gt)
    assert n == int(DURATION_S * 50) + 1
    t_end = max(gt)
    assert abs(_spread(gt[t_end]) - _spread(plain.x[-1])) <= 0.02 * _spread(plain.x[-1])  # measured 0.59 %
    assert d_plain <= 1.0  # measured 0.48 m

    import rdv_mav.simulation.relative as rel_sim

    build = rel_sim.build_relative_input

    def first_tick_unheard(up, omega, ids, estimates, thrusts, a, b):  # the bridge's first tick: no (u, u̇) heard
        inp, fades = build(up, omega, ids, estimates, thrusts, a, b)
        if any(e is not None and e.t_s == 0.0 for e in estimates):
            inp = inp._replace(neighbours=tuple(nb._replace(fade=0.0) for nb in inp.neighbours))
        return inp, fades

    monkeypatch.setattr(rel_sim, "build_relative_input", first_tick_unheard)
    same_start = FixedStepSimulator(paper(*RELATIVE), disturbances=False).run(DURATION_S)
    d_same, _ = _max_difference(same_start, gt)
    assert d_same <= 1e-5  # float32 on the wire; measured 3.3e-7 m


def test_relative_pose_is_sent_by_the_sensor_component_and_recorded(relative_swarm):
    """Each bridge's tlog holds its own vehicle's RDV_RELATIVE_POSE from component 100, one per
    neighbour per tick; the estimator accepted all of them; the bridge's own RDV_NEIGHBOUR_STATE
    carries no absolute state (D162)."""
    out, s = relative_swarm
    sitl = json.loads((out / "sitl" / "summary.json").read_text())["sensing"]
    ticks = int(DURATION_S * 250)  # each bridge's; the SITL's last burst (one more observation each) ends the run
    degree = {1: 1, 2: 2, 3: 2, 4: 2, 5: 1}
    assert sitl["observations_sent"] == [degree[v] * (ticks + 1) for v in range(1, 6)]
    for v in range(1, 6):
        frames = [p for _, p in iter_tlog(out / f"bridge{v}" / "bridge.tlog")]
        poses = [p for p in frames if msgid_v2(p) == relative_pose.MSGID]
        assert len(poses) == degree[v] * (ticks + 1) and all((p[5], p[6]) == (v, 100) for p in poses)
        sent = [mavlink.MAVLink(None).parse_buffer(p)[0] for p in frames if msgid_v2(p) == NB_ID and p[5] == v]
        assert len(sent) == ticks
        assert all((m.x, m.y, m.z, m.vx, m.vy, m.vz, *m.q, m.rollspeed, m.pitchspeed, m.yawspeed)
                   == (0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0) and m.u > 0 for m in sent)  # fmt: skip
        sens = json.loads((out / f"bridge{v}" / "summary.json").read_text())["sensing"]
        assert sens["observations"]["received"] == degree[v] * (ticks + 1)
        for row in sens["neighbours"].values():
            assert row["rejected"] == 0 and row["late"] == 0 and row["max_age_s"] == 0.0
            assert row["accepted"] == ticks and row["ticks_out"] == 1 and row["ticks_in_use"] == ticks - 1  # tick 0: no u_j


def _garbage_neighbour_states(src: Path, dst: Path, own_sysid: int, seed: int) -> int:
    """``src`` with every received RDV_NEIGHBOUR_STATE's absolute fields (position, velocity, attitude,
    body rate) replaced by garbage, re-packed with valid CRCs (the same sequence numbers)."""
    rng = random.Random(seed)
    w = TlogWriter(dst)
    n = 0
    for t, p in iter_tlog(src):
        if msgid_v2(p) == NB_ID and p[5] != own_sysid:
            (m,) = mavlink.MAVLink(None).parse_buffer(p)
            enc = mavlink.MAVLink(None, srcSystem=p[5], srcComponent=p[6])
            enc.seq = p[4]
            q = [rng.uniform(-3, 3) for _ in range(4)]
            big = [rng.choice([0.0, 1e30, -7.5e5, math.nan]) + rng.uniform(-1e3, 1e3) for _ in range(6)]
            p = mavlink.MAVLink_rdv_neighbour_state_message(m.time_usec, m.seq, *big[:3], *big[3:], q, *big[:3], m.u,
                                                            m.u_dot, m.vehicle_id, m.flags).pack(enc)  # fmt: skip
            n += 1
        w.write(t, p)
    w.close()
    return n


def _reexecute_with_garbage(folder: Path, tmp: Path, own_sysid: int) -> tuple[dict, int]:
    shutil.copytree(folder, tmp)
    (tmp / "bridge.tlog").unlink()
    rc = json.loads((tmp / "run_config.json").read_text())
    rc["source"] = str(ROOT / rc["source"])  # a recording's scenario path may be relative to the checkout
    (tmp / "run_config.json").write_text(json.dumps(rc))
    n = _garbage_neighbour_states(folder / "bridge.tlog", tmp / "bridge.tlog", own_sysid, seed=own_sysid)
    return reexecute(tmp / "bridge.tlog").as_dict(), n


def test_relative_bridge_never_uses_the_neighbours_absolute_states(relative_swarm, tmp_path):
    """Every recorded relative-mode bridge re-executes bit-exactly (replay works in relative mode) and
    still does with every neighbour state's absolute fields replaced by garbage (huge, NaN, non-unit
    quaternions): not one setpoint bit changes. The same treatment of the shared-frame golden recording
    changes its setpoints (the test has teeth)."""
    out, _ = relative_swarm
    for v in (1, 3):
        rep = reexecute(out / f"bridge{v}" / "bridge.tlog").as_dict()
        assert rep["ticks_compared"] == rep["setpoints_compared"] == rep["ticks"] == 1000 and rep["mismatches"] == 0
        bad, n = _reexecute_with_garbage(out / f"bridge{v}", tmp_path / f"rel{v}", v)
        assert n >= 999 and bad["ticks_compared"] == rep["ticks"] and bad["mismatches"] == 0, bad
        assert bad["max_abs_diff"] == 0.0
    golden = ROOT / "tests" / "golden" / "paper_lockstep"
    shared, n = _reexecute_with_garbage(golden, tmp_path / "shared", 1)  # the golden case records bridge 1
    assert n > 0 and shared["mismatches"] > 0


def test_a_camera_pipeline_of_ones_own_flies_the_bridges(relative_swarm, tmp_path):
    """bridge.sensing_port_base, with the SITL's own sensor off (sensing.sitl_sensor = false): the example
    sender (tools/relative_pose_sender.py) replays the first run's detections, extracted from its bridge
    tlogs to a CSV, to each bridge's camera socket, paced by the autopilots' clocks read from the SITL's
    GCS stream (lockstep), from the moment each vehicle is reported armed (its bridge listens) and 8 s
    of simulated time ahead (``--lead-s``; the bridge holds each detection until its exposure's tick).
    Every detection is received from the sender's socket and accepted, none late or rejected, the
    recording re-executes bit-exactly, and the swarm flies the first run's flight to a few % of its
    spread. Not bit for bit: the SITL's clock jumps to the release (10 s) right after arming, and the
    GCS heartbeat (1 Hz) tells the sender of the arming only then, so the detections of the first
    0.1-0.5 s arrive late (measured: the first detection used 28 and 119 ticks after the release in two
    runs; 3.0 m of a 76 m spread, 1.4 % on the final spread, in the first); how late depends on the
    machine, hence the loose bounds (a known weakness: the sender cannot see when the bridges listen)."""
    out, _ = relative_swarm
    detections = tmp_path / "detections.csv"
    tool = str(ROOT / "tools" / "relative_pose_sender.py")
    tlogs = [str(out / f"bridge{v}" / "bridge.tlog") for v in range(1, 6)]
    subprocess.run([sys.executable, tool, "extract", *tlogs, "--out", str(detections)], check=True, timeout=120)
    with open(detections) as f:
        per_vehicle = collections.Counter(int(r["vehicle_id"]) for r in csv.DictReader(f))
    ports = swarm_ports()
    gcs = int(next(p for p in ports if p.startswith("sitl.gcs_port=")).split("=")[1])
    # the camera sockets: the second half of the SITL's bind block, which swarm_ports checked free and leaves unused
    cam = int(next(p for p in ports if p.startswith("sitl.bind_port_base=")).split("=")[1]) + 5
    sender = subprocess.Popen([sys.executable, tool, "send", str(detections), "--port-base", str(cam), "--clock",
                               "mavlink", "--listen", f"127.0.0.1:{gcs}", "--lead-s", "8", "--when-armed", "--idle-timeout-s", "5"], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        run = tmp_path / "run"
        s = swarm(run, *ports, *CALM, *RELATIVE, "sensing.sitl_sensor=false", f"bridge.sensing_port_base={cam}",
                  duration=DURATION_S, timeout=300)  # fmt: skip
        log_text = sender.communicate(timeout=120)[0]
    finally:
        if sender.poll() is None:
            sender.kill()
            sender.wait()
    assert sender.returncode == 0, log_text
    assert s["lockstep_lost_setpoints"] == [0] * 5
    assert json.loads((run / "sitl" / "summary.json").read_text())["sensing"]["observations_sent"] == [0] * 5
    for v in range(1, 6):
        sens = json.loads((run / f"bridge{v}" / "summary.json").read_text())["sensing"]
        assert sens["observations"]["received"] == per_vehicle[v], sens  # everything the sender had for v
        for row in sens["neighbours"].values():
            assert row["rejected"] == 0 and row["late"] == 0 and row["accepted"] >= per_vehicle[v] / len(sens["neighbours"]) - 2
            assert row["ticks_in_use"] >= 0.5 * DURATION_S * 250  # measured 881 and 972 of 1000 (the start, below)
    a, b = _ground_truth(out), _ground_truth(run)
    common = sorted(set(a) & set(b))
    assert len(common) >= DURATION_S * 50
    assert abs(_spread(a[common[-1]]) - _spread(b[common[-1]])) <= 0.2 * _spread(a[common[-1]])  # measured 1.4 %
    rep = reexecute(run / "bridge3" / "bridge.tlog").as_dict()
    assert rep["ticks_compared"] == rep["ticks"] == 1000 and rep["mismatches"] == 0
