"""The geofence (issue 11 item 1(c); docs/envelope.md): enforced by the bridge, set in the autopilot,
held by the autopilot when the bridge is dead.

Unit: the bridge's checks and latch, the parameters it sets for PX4 and ArduPilot, config errors,
the personalities' own fences (pure logic). End to end (SITL + 3 bridges, lockstep, rate mode):
a climbing group breaches the bridge's ceiling and the bridges stop and command hold (PX4); a
killed bridge's vehicle drifts out and ArduPilot's own fence stops it.
"""

from __future__ import annotations

import csv
import json
import math
import sys

import pytest

from rdv_mav.bridge.config import parse_bridge
from rdv_mav.bridge.geofence import GeofenceConfig, GeofenceMonitor, autopilot_fence_params, breach_reason
from rdv_mav.config import ConfigError
from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.mavlink.lockstep import LOCKSTEP_EPOCH_US as UNIX_EPOCH_US
from rdv_mav.mavlink.tlog import iter_tlog
from rdv_mav.scenarios.load import load_scenario
from sim.autopilot import ACCEPTED, SEV_CRITICAL, Mode
from sim.personality import ArduCopterAutopilot, ArduOptions, Px4Autopilot, Px4Options
from sim.personality.ardupilot import CopterMode
from tests.sitl_harness import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import envelope_study as study  # noqa: E402

ENV = ROOT / "configs" / "envelope_three.toml"
FENCE = GeofenceConfig(True, 5.0, 40.0, 30.0, 8.0, "hold", True, 5.0, "hold", 1.0)


def test_breach_reasons():
    assert breach_reason(FENCE, (0.0, 0.0, -20.0), (1.0, 0.0, 0.0), floor_armed=True) is None
    assert "ceiling" in breach_reason(FENCE, (0.0, 0.0, -40.5), (0.0, 0.0, 0.0), floor_armed=True)
    assert "floor" in breach_reason(FENCE, (0.0, 0.0, -4.0), (0.0, 0.0, 0.0), floor_armed=True)
    assert breach_reason(FENCE, (0.0, 0.0, -4.0), (0.0, 0.0, 0.0), floor_armed=False) is None
    assert "radius" in breach_reason(FENCE, (21.3, 21.3, -20.0), (0.0, 0.0, 0.0), floor_armed=True)
    assert "speed" in breach_reason(FENCE, (0.0, 0.0, -20.0), (6.0, 6.0, 0.0), floor_armed=True)


def test_monitor_arms_the_floor_latches_and_retries_the_action_until_the_mode_shows():
    m = GeofenceMonitor(FENCE, "px4")
    assert m.check(0, (0.0, 0.0, -1.0), (0.0, 0.0, -1.0)) is None  # below the floor before ever above it
    assert m.check(100, (0.0, 0.0, -6.0), (0.0, 0.0, 0.0)) is None and m.floor_armed
    why = m.check(200, (0.0, 0.0, -4.9), (0.0, 0.0, 0.0))
    assert "floor" in why and m.breached
    assert m.check(300, (0.0, 0.0, -50.0), (0.0, 0.0, 0.0)) is None  # latched: one breach
    cmd = m.action_due(300, 393216)
    assert cmd.command == 176 and cmd.params == (1.0, 4.0, 3.0)  # AUTO.LOITER
    assert m.action_due(800, 393216) is None  # retried once a second
    assert m.action_due(1300, 393216) is not None
    hold = (4 << 16) | (3 << 24)
    assert m.action_due(1400, hold) is None and m.action_confirmed_ms == 1400
    assert m.action_due(5000, 393216) is None and m.action_sent == 2
    a = GeofenceMonitor(FENCE, "ardupilot")
    assert a.on_statustext(10, "Fence Breached: Circle") and a.breach["by"] == "autopilot"
    assert not a.on_statustext(20, "Fence enabled")
    assert a.action_due(30, 4) is None  # the autopilot acted itself: the bridge commands nothing


def test_autopilot_parameters_loosened_by_margin_and_home_offset():
    home = (3.0, 4.0, -20.0)  # 5 m from the datum horizontally, 20 m above it
    px4 = autopilot_fence_params(FENCE, "px4", home)
    assert px4 == {"GF_ACTION": 2, "GF_MAX_HOR_DIST": 40.0, "GF_MAX_VER_DIST": 25.0, "COM_OBL_RC_ACT": 5,
                   "COM_OF_LOSS_T": 1.0}  # fmt: skip
    ardu = autopilot_fence_params(FENCE, "ardupilot", home)
    assert ardu == {"FENCE_ENABLE": 1, "FENCE_TYPE": 11, "FENCE_ALT_MAX": 25.0, "FENCE_ALT_MIN": -20.0,
                    "FENCE_RADIUS": 40.0, "FENCE_ACTION": 4, "GUID_TIMEOUT": 1.0}  # fmt: skip
    land = GeofenceConfig(True, 5.0, 40.0, 30.0, 8.0, "land", False, 5.0, "", 0.0)
    assert autopilot_fence_params(land, "px4", home) == {}  # autopilot fence off, offboard loss left alone


def test_bridge_config_sets_and_errors():
    sc = load_scenario(ENV)
    cfg = parse_bridge(sc)
    assert cfg.geofence.enabled and cfg.geofence.action == "hold" and cfg.hover_from_autopilot
    assert parse_bridge(load_scenario(ROOT / "configs" / "three_rate.toml")).geofence is None  # default: nothing
    for sets, match in [
        (["bridge.geofence.altitude_min_m=50"], r"bridge.geofence.altitude_min_m = 50.0 \(from --set\): must be below"),
        (["bridge.geofence.action='loiter'"], r"bridge.geofence.action = 'loiter'"),
        (["bridge.geofence.radius_m=3"], r"vehicle 1 starts outside it"),
        (["bridge.offboard_loss.action='land'", "sitl.autopilot='ardupilot'"], r"ArduPilot's GUIDED has no offboard-loss"),
        (["bridge.geofence.ceiling_m=3"], r"bridge.geofence.ceiling_m.*unknown key"),
    ]:
        with pytest.raises(ConfigError, match=match):
            parse_bridge(load_scenario(ENV, sets))


def _in_air(ap):
    ap.armed = True
    ap.in_air = True
    return ap


def test_px4_personality_fence_actions_and_statustext():
    ap = _in_air(Px4Autopilot(1, Px4Options()))
    ap.fence_check(1.0, (500.0, 0.0, -200.0))  # defaults: GF_MAX_* 0 = off
    assert ap.mode == Mode.HOLD and not ap.fence_events
    for name, v in (("GF_ACTION", 5), ("GF_MAX_HOR_DIST", 30.0), ("GF_MAX_VER_DIST", 25.0)):
        ap.set_param(name, v)
    ap.mode = Mode.OFFBOARD
    ap.fence_check(2.0, (10.0, 0.0, -24.0))
    assert ap.mode == Mode.OFFBOARD and ap.statustext == []
    ap.fence_check(3.0, (10.0, 0.0, -25.5))
    assert ap.mode == Mode.LAND and ap.statustext[-1][0] == SEV_CRITICAL and "max altitude" in ap.statustext[-1][1]
    ap.fence_check(3.1, (10.0, 0.0, -26.0))
    assert len(ap.fence_events) == 1  # latched while outside
    ap.set_param("GF_ACTION", 2)
    ap.fence_check(4.0, (0.0, 0.0, -20.0))  # back inside: re-armed
    ap.mode = Mode.OFFBOARD
    ap.fence_check(5.0, (31.0, 0.0, -20.0))
    assert ap.mode == Mode.HOLD and "max distance" in ap.fence_events[-1][1]
    assert ap.set_mode(6.0, 1, 4, 5) == ACCEPTED and ap.mode == Mode.RTL  # AUTO.RTL, flown as a landing here
    assert ap.flight_task().kind == "descend"


def test_ardupilot_personality_fence_actions():
    ap = _in_air(ArduCopterAutopilot(1, ArduOptions(position_ready_s=0.0)))
    ap.mode = CopterMode.GUIDED
    ap.fence_check(1.0, (400.0, 0.0, -150.0))  # FENCE_ENABLE 0 by default
    assert ap.mode == CopterMode.GUIDED
    for name, v in (("FENCE_ENABLE", 1), ("FENCE_TYPE", 11), ("FENCE_ALT_MIN", 5.0), ("FENCE_ACTION", 4)):
        ap.set_param(name, v)
    ap.fence_check(2.0, (0.0, 0.0, -4.0))
    assert ap.mode == CopterMode.BRAKE and ap.statustext[-1] == (SEV_CRITICAL, "Fence Breached: Min Alt")
    ap.fence_check(3.0, (0.0, 0.0, -20.0))
    ap.mode = CopterMode.GUIDED
    ap.set_param("FENCE_ACTION", 2)
    ap.fence_check(4.0, (301.0, 0.0, -20.0))
    assert ap.mode == CopterMode.LAND and ap.fence_events[-1][1] == "Fence Breached: Circle"
    ap.armed = False
    ap.mode = CopterMode.GUIDED
    ap.fence_check(5.0, (0.0, 0.0, -500.0))  # disarmed: no fence
    assert ap.mode == CopterMode.GUIDED


# --- end to end --------------------------------------------------------------------------------------
def _gt(path, vehicle):
    return [r for r in csv.DictReader(path.open()) if r["vehicle"] == str(vehicle) and r["released"] == "1"]


def test_bridge_breach_stops_setpoints_and_commands_hold(tmp_path):
    """Pure law with every true hover 7 % low: the group climbs; the bridges' ceiling is 22 m above
    the datum. Each bridge breaches, stops, commands AUTO.LOITER, sees it confirmed and stays out;
    the vehicles then hold below 23.5 m. No setpoint leaves a bridge after its breach. The autopilots
    hold the fence parameters the bridges set."""
    raw = study.scenario_raw(3, study.CASES[3]["all_low"], 20.0, envelope=False)
    raw["bridge"]["geofence"].update(enabled=True, altitude_max_m=22.0)
    study.run_swarm(raw, tmp_path, 20.0, extra=("--no-plots",))
    run = tmp_path / "run"
    for k in (1, 2, 3):
        b = json.loads((run / f"bridge{k}" / "summary.json").read_text())
        g = b["geofence"]
        assert g["breach"]["by"] == "bridge" and "ceiling 22" in g["breach"]["reason"], g
        assert g["action_confirmed_ms"] is not None and g["action_commands_sent"] >= 1, g
        assert b["phase"] == "paused"
        home_alt = -raw["vehicles"][k - 1]["position_m"][2]
        assert b["autopilot_params"]["confirmed"]["GF_MAX_VER_DIST"] == pytest.approx(22.0 - home_alt + 5.0)
        assert b["autopilot_params"]["confirmed"]["GF_ACTION"] == 2
        # no control setpoint leaves the bridge after the breach (SET_ATTITUDE_TARGET, 82, from component 191)
        t_breach = UNIX_EPOCH_US + 1000 * g["breach"]["t_ms"]
        sent = [t for t, p in iter_tlog(run / f"bridge{k}" / "bridge.tlog")
                if p[0] == 0xFD and p[6] == 191 and msgid_v2(p) == 82]  # fmt: skip
        assert sent and sent[0] < t_breach and max(sent) < t_breach, (len(sent), max(sent) - t_breach)
    sitl = json.loads((run / "sitl" / "summary.json").read_text())
    for v in sitl["vehicles"]:
        assert v["mode"] == "HOLD" and v["mode_changes"][-1]["why"] == "commanded", v["mode_changes"]
    for k in (1, 2, 3):
        rows = _gt(run / "sitl" / "ground_truth.csv", k)
        assert max(-float(r["z_m"]) for r in rows) < 23.5
        late = [r for r in rows if float(r["t_s"]) >= 15.0]
        assert abs(float(late[-1]["z_m"]) - float(late[0]["z_m"])) < 0.2  # held, not climbing


def test_killed_bridge_the_autopilot_fence_holds(tmp_path):
    """ArduPilot, no drag: bridge 2 is killed while its vehicle moves at ~1.5 m/s; after GUID_TIMEOUT
    GUIDED only levels (the vehicle drifts on). ArduPilot's own FENCE_RADIUS, set by the bridge
    before the flight, catches it: STATUSTEXT, BRAKE, and the vehicle stops within a few metres."""
    raw = study.scenario_raw(3, study.CASES[3]["mixed"], 22.0)
    raw["sitl"]["autopilot"] = "ardupilot"
    raw["sitl"]["thrust"]["drag_N_per_mps"] = 0.0
    raw["controller"]["anchor"]["target_ned_m"] = [8.0, -4.0, -21.0]
    raw["bridge"]["geofence"].update(radius_m=12.0, autopilot_margin_m=1.0)
    study.run_swarm(raw, tmp_path, 22.0, extra=("--no-plots", "--kill-bridge", "2@8:never"))
    run = tmp_path / "run"
    b1 = json.loads((run / "bridge1" / "summary.json").read_text())
    radius = b1["autopilot_params"]["confirmed"]  # vehicle 1's; vehicle 2's from its home offset:
    home = raw["vehicles"][1]["position_m"]
    fence_r = 12.0 + math.hypot(home[0], home[1]) + 1.0
    assert radius["FENCE_ENABLE"] == 1 and radius["FENCE_ACTION"] == 4
    sitl = json.loads((run / "sitl" / "summary.json").read_text())
    v2 = sitl["vehicles"][1]
    assert [e["reason"] for e in v2["fence_events"]] == ["Fence Breached: Circle"], v2["fence_events"]
    assert v2["mode"] == "BRAKE" and v2["armed"]
    rows = _gt(run / "sitl" / "ground_truth.csv", 2)
    dist = [math.hypot(float(r["x_m"]) - home[0], float(r["y_m"]) - home[1]) for r in rows]
    assert max(dist) < fence_r + 3.0, (max(dist), fence_r)
    assert max(dist) > fence_r  # it did drift out: the fence, not the bridge, stopped it
    last = rows[-1]
    assert math.hypot(float(last["vx_mps"]), float(last["vy_mps"])) < 0.2
    for v in (sitl["vehicles"][0], sitl["vehicles"][2]):
        assert v["mode"] == "GUIDED" and not v["fence_events"]  # the live bridges flew on
