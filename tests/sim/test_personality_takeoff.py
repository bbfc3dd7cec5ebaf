"""Take-off, landing, landed state and auto-disarm (PX4 personality) from a ground start, against
the real SITL over UDP (docs/autopilot-facts.md §2.20-2.23). Times are simulated (summary.json,
message stamps); the SITL runs at 2x to keep the test short."""

from __future__ import annotations

import math
import time

import pytest

from tests.sitl_harness import client, command, sitl, wait

HOLD, LAND, TAKEOFF = 50593792, 100925440, 33816576
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 1, 2, 3, 4
GROUND = ("disturbances.enabled=false", "sitl.start_on_ground=true", "sitl.ground.enabled=true")


def _landed(c, want, timeout=10.0):
    m = wait(c, "EXTENDED_SYS_STATE", timeout, lambda m: m.landed_state == want)
    assert m is not None, f"landed_state never {want}"


def _cmd(c, *args):
    """A command after draining the telemetry backlog (PX4's default streams are ~450 messages/s)."""
    while c.recv_match(blocking=False):
        pass
    return command(c, *args)


def _sample(c, mtype, seconds):
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = c.recv_match(type=mtype, blocking=True, timeout=0.2)
        if m is not None:
            out.append(m)
    return out


def test_px4_takeoff_loiter_land_and_disarm(tmp_path):
    with sitl(tmp_path, *GROUND, extra=("--speed", "2")) as sp:
        c = client(sp.offboard + 0)
        c2 = client(sp.offboard + 1)
        c3 = client(sp.offboard + 2)
        try:
            for k in (c, c2, c3):
                assert wait(k, "HEARTBEAT", 3.0)
            _landed(c, ON_GROUND, 3.0)
            gpi = wait(c, "GLOBAL_POSITION_INT", 2.0)
            assert gpi.relative_alt == 0 and gpi.alt == 150000  # on the ground at home
            assert command(c, 1, 400, 1) == 0
            assert command(c, 1, 22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0  # NaN: MIS_TAKEOFF_ALT
            assert wait(c, "HEARTBEAT", 3.0, lambda m: m.custom_mode == TAKEOFF) is not None
            _landed(c, TAKING_OFF, 3.0)
            climb = [m.vz for m in _sample(c, "LOCAL_POSITION_NED", 0.6)]
            assert min(climb) == pytest.approx(-1.5, abs=0.08)  # MPC_TKO_SPEED
            assert wait(c, "HEARTBEAT", 8.0, lambda m: m.custom_mode == HOLD) is not None  # AUTO.LOITER
            _landed(c, IN_AIR, 3.0)
            gpi = wait(c, "GLOBAL_POSITION_INT", 2.0)
            assert gpi.relative_alt == pytest.approx(2500, abs=200)
            # vehicle 2: param7 is AMSL (home 150 m): 154 m is 4 m up
            assert _cmd(c2, 2, 400, 1) == 0
            assert _cmd(c2, 2, 22, 0, 0, 0, math.nan, math.nan, math.nan, 154.0) == 0
            # vehicle 3 armed and left on the ground: COM_DISARM_PRFLT
            assert _cmd(c3, 3, 400, 1) == 0
            time.sleep(2.0)
            while c.recv_match(blocking=False):
                pass
            assert command(c, 1, 21) == 0  # NAV_LAND
            assert wait(c, "HEARTBEAT", 3.0, lambda m: m.custom_mode == LAND) is not None
            _landed(c, LANDING, 3.0)
            sink = [m.vz for m in _sample(c, "LOCAL_POSITION_NED", 1.2)]
            assert max(sink) == pytest.approx(0.7, abs=0.04)  # MPC_LAND_SPEED
            _landed(c, ON_GROUND, 10.0)
            assert wait(c, "HEARTBEAT", 5.0, lambda m: not m.base_mode & 128) is not None
            while c2.recv_match(blocking=False):
                pass
            gpi2 = wait(c2, "GLOBAL_POSITION_INT", 2.0)
            assert gpi2.relative_alt == pytest.approx(4000, abs=200)
            assert wait(c3, "HEARTBEAT", 10.0, lambda m: not m.base_mode & 128) is not None  # COM_DISARM_PRFLT
        finally:
            for k in (c, c2, c3):
                k.close()
        sp.stop()
    v = sp.summary()["vehicles"]
    modes = [(mc["mode"], mc["why"]) for mc in v[0]["mode_changes"]]
    assert modes == [("TAKEOFF", "commanded"), ("HOLD", "take-off altitude reached"), ("LAND", "commanded")]
    td = v[0]["touchdowns"]
    assert len(td) == 1 and not td[0]["crash"] and td[0]["speed_mps"] == pytest.approx(0.7, abs=0.05)
    off = [e for e in v[0]["arming_events"] if not e["armed"]]
    assert off[0]["why"] == "landing" and off[0]["t_s"] - td[0]["t_s"] == pytest.approx(2.0, abs=0.01)  # COM_DISARM_LAND
    on3, off3 = v[2]["arming_events"]
    assert off3["why"] == "auto preflight disarming" and off3["t_s"] - on3["t_s"] == pytest.approx(10.0, abs=0.01)
    assert v[1]["armed"] and v[1]["mode"] == "HOLD"


def test_ground_start_config():
    from rdv_mav.config import ConfigError
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl
    from tests.sitl_harness import PAPER

    cfg = parse_sitl(load_scenario(PAPER, ["sitl.start_on_ground=[2, 4]", "sitl.ground.enabled=true"]))
    assert cfg.start_on_ground == (False, True, False, True, False)
    assert parse_sitl(load_scenario(PAPER, [])).start_on_ground == (False,) * 5  # the paper: frozen mid-air
    with pytest.raises(ConfigError, match="start_on_ground"):
        parse_sitl(load_scenario(PAPER, ["sitl.start_on_ground=[9]"]))
    with pytest.raises(ConfigError, match="ground plane"):
        parse_sitl(load_scenario(PAPER, ["sitl.start_on_ground=true"]))  # the paper config turns the ground off
