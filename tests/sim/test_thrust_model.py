"""The SITL's thrust model ([sitl.thrust], docs/sitl.md "Thrust model"): true hover apart from the
advertised parameter, a residual curve, linear drag. Each term against the real SITL process in
lockstep over UDP on 127.0.0.1, answered by a constant-thrust client, scored on ground truth."""

from __future__ import annotations

import csv
import math
import selectors
import socket
import time

import pytest

from rdv_mav.config import ConfigError
from rdv_mav.scenarios.load import load_scenario
from sim.config import parse_sitl
from sim.responder import HoverResponder
from tests.sitl_harness import ROOT, sitl

THREE = ROOT / "configs" / "three_rate.toml"
G = 9.80665
M = 2.0  # three_rate.toml's vehicle, kg
ADVERTISED = 0.5
BASE = ("disturbances.enabled=false", "sitl.motor_time_constant_s=0", f"vehicle.max_thrust_N={M * G / ADVERTISED}",
        f"sitl.hover_thrust_param={ADVERTISED}")  # fmt: skip


def _fly(tmp_path, thrusts: list[float], *sets: str, seconds: float = 4.0) -> dict[int, list[tuple[float, float, float]]]:
    """Run the SITL (lockstep) with vehicle i answered by the constant thrust ``thrusts[i]``;
    return per vehicle ``(t, z, v_z)`` after the release from ground truth."""
    with sitl(tmp_path, *BASE, *sets, clock="lockstep", config=THREE, n=3, extra=("--duration", str(seconds))) as sp:
        resp = [HoverResponder([i + 1], x, warmup=30) for i, x in enumerate(thrusts)]
        socks = []
        sel = selectors.DefaultSelector()
        for i in range(3):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", sp.offboard + i))
            s.setblocking(False)
            sel.register(s, selectors.EVENT_READ, i)
            socks.append(s)
        try:
            deadline = time.monotonic() + 120
            while sp.proc.poll() is None and time.monotonic() < deadline:
                for key, _ in sel.select(0.2):
                    s, i = key.fileobj, key.data
                    while True:
                        try:
                            data, addr = s.recvfrom(65536)
                        except BlockingIOError:
                            break
                        for out in resp[i](0, data):
                            s.sendto(out, addr)
            assert sp.proc.poll() is not None, "the SITL did not finish its lockstep run"
        finally:
            for s in socks:
                s.close()
        rows = list(csv.DictReader((sp.out / "ground_truth.csv").open()))
    out: dict[int, list] = {1: [], 2: [], 3: []}
    for r in rows:
        if r["released"] == "1":
            out[int(r["vehicle"])].append((float(r["t_s"]), float(r["z_m"]), float(r["vz_mps"])))
    assert all(len(v) > 100 for v in out.values()), {k: len(v) for k, v in out.items()}
    return out


def _accel_up(track) -> float:
    """Mean upward acceleration over the track (m/s^2), from the first and last velocities."""
    (t0, _, v0), (t1, _, v1) = track[0], track[-1]
    return -(v1 - v0) / (t1 - t0)


def _curve_thrust(x: float, c: float) -> float:
    return c * x * x + (1 - c) * x


def test_true_hover_apart_from_the_advertised_and_the_curve(tmp_path):
    """hover_true 0.485 with a residual curve c = 0.3: the true hover holds altitude; the advertised
    0.5 climbs at g (T(0.5) / T(0.485) - 1) (c = 0: g (0.5 / 0.485 - 1) = 0.303 m/s^2); 0.6 at
    g (T(0.6) / T(0.485) - 1). The advertised parameter itself stays 0.5."""
    c, h = 0.3, 0.485
    tr = _fly(tmp_path, [h, 0.5, 0.6], f"sitl.thrust.hover_true={h}", f"sitl.thrust.curve={c}")
    z = [p[1] for p in tr[1]]
    assert max(z) - min(z) < 1e-3 and abs(tr[1][-1][2]) < 1e-3
    for i, x in ((2, 0.5), (3, 0.6)):
        expect = G * (_curve_thrust(x, c) / _curve_thrust(h, c) - 1)
        assert _accel_up(tr[i]) == pytest.approx(expect, rel=0.02), (i, x)
    # the curve is really there: linear would give g (0.6 / 0.485 - 1) = 2.33 m/s^2
    assert abs(_accel_up(tr[3]) - G * (0.6 / h - 1)) > 0.1


def test_advertised_hover_climbs_at_the_thrust_error(tmp_path):
    """Exact-linear thrust, true hover 0.485, setpoint at the advertised 0.5: a_up = g (0.5/0.485 - 1)."""
    tr = _fly(tmp_path, [0.485, 0.5, 0.47], "sitl.thrust.hover_true=0.485", seconds=3.0)
    assert abs(tr[1][-1][2]) < 1e-3
    assert _accel_up(tr[2]) == pytest.approx(G * (0.5 / 0.485 - 1), rel=0.01)
    assert _accel_up(tr[3]) == pytest.approx(G * (0.47 / 0.485 - 1), rel=0.01)


def test_linear_drag_gives_terminal_speed_f_over_k(tmp_path):
    """drag 3.6 N/(m/s): the 0.5 vs 0.485 excess force m g (0.5/0.485 - 1) = 0.607 N ends in a
    steady 0.1685 m/s climb (F / k), reached with time constant m / k = 0.56 s; the true hover
    stays still."""
    k = 3.6
    tr = _fly(tmp_path, [0.485, 0.5, 0.46], "sitl.thrust.hover_true=0.485", f"sitl.thrust.drag_N_per_mps={k}",
              seconds=6.0)  # fmt: skip
    assert abs(tr[1][-1][2]) < 1e-6
    for i, x in ((2, 0.5), (3, 0.46)):
        f_up = M * G * (x / 0.485 - 1)
        assert -tr[i][-1][2] == pytest.approx(f_up / k, rel=0.01), (i, x)
        assert abs(_accel_up([p for p in tr[i] if p[0] >= tr[i][-1][0] - 1.0])) < 0.01  # steady


def test_defaults_are_the_exact_linear_vehicle():
    """No [sitl.thrust]: T_max is vehicle.max_thrust_N itself (not m g / (m g / T_max), which could
    differ in the last bit), no curve, no drag: nothing changes for configs without the section."""
    sc = load_scenario(THREE, [])
    th = parse_sitl(sc).thrust
    assert th.exact_linear and not th.has_drag and th.hover_true is None
    from rdv_mav.dynamics import DisturbanceModel
    from sim.vehicle import SimVehicle

    v = SimVehicle(0, sc.vehicles[0], sc, parse_sitl(sc), DisturbanceModel(sc.disturbances, sc.n, 0))
    assert v.max_thrust == sc.vehicle.max_thrust_N and v.thrust_N(0.37) == 0.37 * sc.vehicle.max_thrust_N


def test_curve_inverse_and_bad_keys():
    sc = load_scenario(THREE, ["sitl.thrust.hover_true=0.4", "sitl.thrust.curve=0.5", "sitl.thrust.drag_N_per_mps=[1, 1, 2]"])
    cfg = parse_sitl(sc)
    assert cfg.thrust.drag_N_per_mps == (1.0, 1.0, 2.0)
    from rdv_mav.dynamics import DisturbanceModel
    from sim.vehicle import SimVehicle

    v = SimVehicle(0, sc.vehicles[0], sc, cfg, DisturbanceModel(sc.disturbances, sc.n, 0))
    assert v.thrust_N(0.4) == pytest.approx(M * G)
    for x in (0.0, 0.1, 0.4, 0.77, 1.0):
        assert v.thrust_fraction(v.thrust_N(x)) == pytest.approx(x, abs=1e-12)
    for bad in ("sitl.thrust.curve=1.0", "sitl.thrust.hover_true=1.2", "sitl.thrust.drag_N_per_mps=-1",
                "sitl.thrust.drag_N_per_mps=[1, 2]", "sitl.thrust.drag=1", 'sitl.thrust.drag_N_per_mps="x"'):  # fmt: skip
        with pytest.raises(ConfigError, match="sitl.thrust"):
            parse_sitl(load_scenario(THREE, [bad]))
    assert math.isfinite(v.max_thrust)
