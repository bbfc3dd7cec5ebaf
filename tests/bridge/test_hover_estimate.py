"""The bridge's online hover-thrust estimate (rdv_mav/bridge/hover.py, D45): synthetic data for
the estimator itself, then the whole swarm in lockstep (SITL + 3 bridge processes over MAVLink
UDP on 127.0.0.1) with a true hover apart from the advertised one, scored on ground truth."""

from __future__ import annotations

import csv
import json
import math
import random
import subprocess
import sys

import pytest

from rdv_mav.bridge.hover import HoverEstimator, HoverOptions
from tests.sitl_harness import ROOT, free_port_block

G = 9.80665
LEVEL = (1.0, 0.0, 0.0, 0.0)


def _tilted(deg: float) -> tuple[float, float, float, float]:
    a = math.radians(deg) / 2
    return (math.cos(a), math.sin(a), 0.0, 0.0)  # roll about x


def _vertical(h0: float, h_true: float, drag_per_s: float, seconds: float, imu_hz: float = 50.0, noise: float = 0.0,
              seed: int = 1, opts: HoverOptions | None = None):  # fmt: skip
    """The group's common vertical mode, closed through the estimate: the relative-only law asks
    for u = m g, the bridge sends x = u h_est / (m g) = h_est; the vehicle feels g x / h_true - g
    and drag. Returns the estimator and ``(t, h_est, climb rate)`` per IMU sample."""
    rng = random.Random(seed)
    e = HoverEstimator(h0, G, opts or HoverOptions())
    dt = 1.0 / imu_hz
    v = 0.0  # NED, down positive
    out = []
    for k in range(int(seconds * imu_hz)):
        x = e.hover
        y = G * x / h_true + drag_per_s * v  # -a_z,body, level: thrust / m + (k / m) v_bz
        e.update(k * dt, (0.0, 0.0, -y + noise * rng.gauss(0.0, 1.0)), LEVEL, (0.0, 0.0, v), x)
        for _ in range(10):  # the vehicle between IMU samples
            v -= (G * x / h_true - G + drag_per_s * v) * dt / 10
        out.append((k * dt, e.hover, -v))
    return e, out


@pytest.mark.parametrize("h0, h_true", [(0.5, 0.485), (0.39, 0.363)])
def test_converges_from_the_advertised_to_the_true_hover(h0, h_true):
    """PX4 (0.5 advertised, 0.485 true) and ArduCopter (0.39 assumed, 0.363 true), drag k/m = 1.8/s
    (the SITL evidence config), nothing but the common mode (no relative motion to excite the
    fit), IMU at 250 Hz (the bridge asks for the control rate): within 1 % of the truth in under
    0.1 s, 0.5 % at the end, and the common climb is below 20 mm/s after 20 s (0.17 and 0.41 m/s
    without). What is left is what the first tenth of a second could not tell apart, a thrust
    error from drag; a steady climb cannot undo it (module docstring); the rendezvous' own motion
    does (end to end below: 0.000 m/s)."""
    e, tr = _vertical(h0, h_true, 1.8, 30.0, imu_hz=250.0)
    t_in = next(t for t, h, _ in tr if all(abs(h2 - h_true) < 0.01 * h_true for t2, h2, _ in tr if t2 >= t))
    assert t_in < 0.1, t_in
    assert abs(e.hover - h_true) < 5e-3 * h_true
    assert max(abs(c) for t, _, c in tr if t >= 20.0) < 0.02


def _excited(h0: float, h_true: float, drag_per_s: float, seconds: float, opts: HoverOptions) -> HoverEstimator:
    """As :func:`_vertical`, plus a 0.01 thrust oscillation at 0.3 Hz (what the law's relative
    manoeuvres add on top of the common mode), IMU at 50 Hz."""
    e = HoverEstimator(h0, G, opts)
    dt, v = 0.02, 0.0
    for k in range(int(seconds / dt)):
        x = e.hover + 0.01 * math.sin(2 * math.pi * 0.3 * k * dt)
        e.update(k * dt, (0.0, 0.0, -(G * x / h_true + drag_per_s * v)), LEVEL, (0.0, 0.0, v), x)
        for _ in range(10):
            v -= (G * x / h_true - G + drag_per_s * v) * dt / 10
    return e


@pytest.mark.parametrize("h0, h_true", [(0.5, 0.485), (0.39, 0.363)])
def test_drag_term_is_what_makes_it_exact(h0, h_true):
    """With some vertical motion to learn from, the two-term model finds both the hover (0.05 %)
    and the drag (k/m 1.8 /s, 5 %); the same filter with the drag term held at 0 settles > 0.1 %
    off, because part of every climb's drag is taken for thrust."""
    e = _excited(h0, h_true, 1.8, 60.0, HoverOptions())
    assert e.hover == pytest.approx(h_true, rel=5e-4)
    assert e.drag_per_s == pytest.approx(1.8, rel=0.05)
    e0 = _excited(h0, h_true, 1.8, 60.0, HoverOptions(max_drag_per_s=0.0))
    assert abs(e0.hover - h_true) > 1e-3 * h_true


def test_noisy_accelerometer_still_converges():
    """0.3 m/s^2 rms of accelerometer noise (the jerk gate raised to match, as documented): within 1 %."""
    e, tr = _vertical(0.5, 0.485, 1.8, 60.0, noise=0.3, seed=7, opts=HoverOptions(max_jerk_mps3=200.0))
    assert abs(e.hover - 0.485) < 0.01 * 0.485
    assert e.accepted > 0.9 * len(tr)


def test_tilted_and_low_thrust_samples_are_skipped():
    e = HoverEstimator(0.5, G)
    # 30 deg of roll, with an accelerometer that would say "hover 0.25": ignored, counted
    for k in range(100):
        assert not e.update(k * 0.02, (0.0, 0.0, -2 * G), _tilted(30.0), (0.0, 0.0, 0.0), 0.5)
    assert e.hover == 0.5 and e.rejected_tilt == 100
    # 15 deg passes the gate and is used (once settled: 0.5 s after the first sample)
    for k in range(26):
        e.update(1.5 + k * 0.02, (0.0, 0.0, -G * 0.5 / 0.49), _tilted(15.0), (0.0, 0.0, 0.0), 0.5)
    assert e.update(2.02, (0.0, 0.0, -G * 0.5 / 0.49), _tilted(15.0), (0.0, 0.0, 0.0), 0.5)
    # thrust below min_thrust or saturated at 1: skipped
    assert not e.update(2.04, (0.0, 0.0, -G), LEVEL, (0.0, 0.0, 0.0), 0.01)
    assert not e.update(2.06, (0.0, 0.0, -G), LEVEL, (0.0, 0.0, 0.0), 1.0)
    assert e.rejected_thrust == 2


def test_motors_spinning_up_do_not_move_it():
    """The first samples after the release: setpoint 0.5, thrust spinning up from 0 (time constant
    20 ms, 250 Hz): skipped while the force changes faster than 20 m/s^3 or its own hover is > 15 %
    from the estimate, not fitted; so, later, is a setpoint stepping faster than the motors follow."""
    e = HoverEstimator(0.5, G)
    used = [e.update(k * 0.004, (0.0, 0.0, -G * (1 - math.exp(-k * 0.004 / 0.02))), LEVEL, (0.0, 0.0, 0.0), 0.5)
            for k in range(40)]  # fmt: skip
    first = used.index(True)
    assert first * 0.004 >= 0.06  # within 3.5 % of the final thrust by then
    assert abs(e.hover - 0.5) < 0.05 * 0.5
    e2 = HoverEstimator(0.5, G)
    e2.update(0.1, (0.0, 0.0, -G), LEVEL, (0.0, 0.0, 0.0), 0.5)
    assert not e2.update(0.104, (0.0, 0.0, -G), LEVEL, (0.0, 0.0, 0.0), 0.51)  # 2.5 /s
    e2.update(0.108, (0.0, 0.0, -1.5 * G), LEVEL, (0.0, 0.0, 0.0), 0.51)
    assert not e2.update(0.112, (0.0, 0.0, -1.5 * G), LEVEL, (0.0, 0.0, 0.0), 0.51)  # own hover 0.34
    assert e2.hover == 0.5 and e2.rejected_jump >= 1


def test_bounded_and_finite_under_garbage():
    e = HoverEstimator(0.5, G)
    bad = [
        (0.0, (0.0, 0.0, float("nan")), LEVEL, (0.0, 0.0, 0.0), 0.5),
        (0.0, (0.0, 0.0, -G), (float("nan"), 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5),
        (0.0, (0.0, 0.0, -G), LEVEL, (0.0, float("inf"), 0.0), 0.5),
        (0.0, (0.0, 0.0, -G), LEVEL, (0.0, 0.0, 0.0), float("nan")),
        (float("nan"), (0.0, 0.0, -G), LEVEL, (0.0, 0.0, 0.0), 0.5),
        (0.0, (0.0, 0.0, -1e9), LEVEL, (0.0, 0.0, 0.0), 0.5),
        (0.0, (0.0, 0.0, -G), (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5),  # q = 0
        (0.0, (0.0, 0.0), LEVEL, (0.0, 0.0, 0.0), 0.5),  # short
        (0.0, (0.0, 0.0, "x"), LEVEL, (0.0, 0.0, 0.0), 0.5),
        (0.0, None, LEVEL, (0.0, 0.0, 0.0), 0.5),
    ]
    for s in bad:
        assert not e.update(*s)
    assert e.rejected_bad == len(bad) and e.hover == 0.5
    # seeded random samples, plausible and not, between stretches of steady ones: the estimate
    # never leaves [h_min, h_max], never NaN
    rng = random.Random(3)
    o = e.o
    for k in range(20000):
        if k % 100 < 50:
            e.update(k * 0.02, (0.0, 0.0, -G * 0.5 / 0.47), LEVEL, (0.0, 0.0, 0.0), 0.5)
            continue
        q = [rng.uniform(-1, 1) for _ in range(4)]
        n = math.sqrt(sum(c * c for c in q)) or 1.0
        q = [c / n for c in q] if rng.random() < 0.5 else list(LEVEL)
        e.update(k * 0.02, (rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-50, 5)), q,
                 (rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-20, 20)), rng.uniform(-0.5, 1.5))  # fmt: skip
        assert math.isfinite(e.hover) and o.h_min <= e.hover <= o.h_max
        assert abs(e.drag_per_s) <= o.max_drag_per_s
    assert e.accepted > 0
    with pytest.raises(ValueError):
        HoverEstimator(float("nan"), G)
    with pytest.raises(ValueError):
        HoverEstimator(0.95, G)


# --- end to end: SITL + 3 bridges in lockstep ------------------------------------------------------
THREE = ROOT / "configs" / "three_rate.toml"
PX4_ERROR = ("vehicle.max_thrust_N=39.2266", "sitl.hover_thrust_param=0.5", "sitl.thrust.hover_true=0.485",
             "sitl.thrust.drag_N_per_mps=3.6")  # fmt: skip


def _swarm(out, *sets: str, duration: float = 40.0) -> dict:
    b, o, g = free_port_block(6)
    ports = (f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
             f"bridge.neighbour_port_base={o + 3}")  # fmt: skip
    args = [sys.executable, "-m", "rdv_mav", "swarm", str(THREE), "--clock", "lockstep", "--duration", str(duration),
            "--out", str(out), "--quiet", "--no-plots", *[a for s in (*ports, *sets) for a in ("--set", s)]]  # fmt: skip
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, f"rc {p.returncode}\n{p.stdout}\n{p.stderr[-4000:]}"
    return json.loads((out / "summary.json").read_text())


def _common_climb(out, last_s: float = 10.0) -> float:
    """Centroid climb rate (m/s, up positive) over the last ``last_s`` of ground truth."""
    by_t: dict[float, list[float]] = {}
    for r in csv.DictReader((out / "sitl" / "ground_truth.csv").open()):
        if r["released"] == "1":
            by_t.setdefault(float(r["t_s"]), []).append(float(r["z_m"]))
    ts = sorted(by_t)
    t1 = ts[-1]
    t0 = min(t for t in ts if t >= t1 - last_s)
    zc = {t: sum(by_t[t]) / len(by_t[t]) for t in (t0, t1)}
    return -(zc[t1] - zc[t0]) / (t1 - t0)


@pytest.fixture(scope="module")
def px4_hover_error(tmp_path_factory):
    base = tmp_path_factory.mktemp("hover")
    off = _swarm(base / "off", *PX4_ERROR)
    on = _swarm(base / "on", *PX4_ERROR, "bridge.hover_estimate=true")
    return base, off, on


def test_advertised_hover_climbs_like_real_px4(px4_hover_error):
    """Pure law, bridge normalising by the advertised 0.5, true 0.485, drag 3.6 N/(m/s): the group
    climbs at m g (0.5/0.485 - 1) / k = 0.1685 m/s, real PX4's 0.17 m/s within 30 %."""
    base, off, _ = px4_hover_error
    climb = _common_climb(base / "off")
    assert 0.17 * 0.7 < climb < 0.17 * 1.3, climb
    assert off["time_to_rendezvous_s"] is not None


def test_hover_estimate_stops_the_climb(px4_hover_error):
    """Same vehicles with bridge.hover_estimate = true: common climb < 0.03 m/s over the last 10 s,
    every bridge's estimate within 0.5 % of 0.485, and the group still meets."""
    base, _, on = px4_hover_error
    climb = _common_climb(base / "on")
    assert abs(climb) < 0.03, climb
    assert on["time_to_rendezvous_s"] is not None
    for b in (1, 2, 3):
        est = json.loads((base / "on" / f"bridge{b}" / "summary.json").read_text())["hover_estimate"]
        assert est["hover"] == pytest.approx(0.485, rel=0.005), est
        assert est["accepted"] > 1000


def test_option_off_leaves_the_bridge_summary_without_it(px4_hover_error):
    base, _, _ = px4_hover_error
    assert "hover_estimate" not in json.loads((base / "off" / "bridge1" / "summary.json").read_text())
