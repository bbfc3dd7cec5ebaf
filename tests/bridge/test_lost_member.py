"""The swarm's policy for a lost member (``[bridge.lost_member]``, docs/faults.md "A lost member", D200-D204).

Unit: the config's checks, the landing radius, the remaining graph's components, the measurement
layer's declaration (lost after the timeout, out of the consensus, a ball that stops growing at the
landing radius, back on fresh data).
End to end (SITL + 3 bridge processes, lockstep, real UDP on 127.0.0.1): the small-quad mission from
the ground (a 2 m take-off), bridge 2 SIGKILLed 3 s after the hand-over and never restarted; its
vehicle lands by itself (companion_loss) and the survivors, each bridge with its own geofence on,
either fly the rest of the run (``continue``) or land (``land``) without any fence breach, on each
personality.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from rdv_mav.bridge.autopilot import ArduPilotAdapter, Px4Adapter
from rdv_mav.bridge.config import parse_bridge
from rdv_mav.bridge.measurement import BridgeMeasurement, NeighbourSample, SafetyModel
from rdv_mav.bridge.supervisor.actions import Do
from rdv_mav.bridge.supervisor.agreement import FlightPhase, StartAgreement
from rdv_mav.bridge.supervisor.facts import Facts
from rdv_mav.bridge.supervisor.flight import FlightPlan, PhaseConfig
from rdv_mav.bridge.supervisor.lost import LostMemberConfig, LostPolicy, components, landing_radius
from rdv_mav.config import ConfigError
from rdv_mav.config.scenario import read_toml_file
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.scenarios.toml_out import dumps as toml_dumps
from tests.sitl_harness import ROOT, free_port_block

MISSION = ROOT / "configs" / "small_quad_mission.toml"
KILL_AT_S = 3.0  # ground-truth time (from the release, i.e. the hand-over)
# the restart comes R wall seconds after the kill; the survivors' bridges pace the lockstep clock for
# this long (simulated), so the restarted bridge is up well before the run ends on any machine speed
RESTART_RUN_S = 60.0


# --- settings --------------------------------------------------------------------------------
def _cfg(tmp_path, autopilot: str, lost: dict, change=None):
    raw = read_toml_file(MISSION)
    raw["sitl"]["autopilot"] = autopilot
    raw["bridge"]["lost_member"] = lost  # configs/small_quad_mission.toml's own: continue
    if not lost:
        raw["bridge"].pop("lost_member")
    if change is not None:
        change(raw["bridge"])
    p = tmp_path / "s.toml"
    p.write_text(toml_dumps(raw))
    return parse_bridge(load_scenario(p))


def test_config_reads_fills_the_timeline_and_checks(tmp_path):
    c = _cfg(tmp_path, "ardupilot", {"policy": "continue", "timeout_s": 1.5}).lost_member
    # ArduCopter: GUID_TIMEOUT = bridge.offboard_loss.timeout_s 1 s, failsafe FS_GCS_TIMEOUT 2 s + 0.3 s check;
    # the acceleration while the last command acts: separation.turn_accel_mps2 (3.25)
    assert (c.policy, c.timeout_s, c.accel_mps2, c.brake_accel_mps2) == ("continue", 1.5, 3.25, 2.5)
    assert (c.command_s, c.failsafe_s) == (1.0, pytest.approx(2.3))
    p = _cfg(tmp_path, "px4", {"policy": "land"}).lost_member
    assert p.command_s == p.failsafe_s == 1.5  # COM_OF_LOSS_T 1 s + the failsafe's delay (§2.14), rounded up
    assert _cfg(tmp_path, "px4", {}).lost_member is None
    with pytest.raises(ConfigError, match="companion_loss"):
        _cfg(tmp_path, "px4", {"policy": "continue"}, lambda b: b["companion_loss"].update(action="rtl"))
    with pytest.raises(ConfigError, match="companion_loss"):
        _cfg(tmp_path, "ardupilot", {"policy": "continue"}, lambda b: b.pop("companion_loss"))
    with pytest.raises(ConfigError, match="bridge.phases.enabled"):
        _cfg(tmp_path, "px4", {"policy": "land"}, lambda b: b["phases"].update(enabled=False))
    with pytest.raises(ConfigError, match="fade_end_s"):
        _cfg(tmp_path, "px4", {"policy": "continue", "timeout_s": 0.2})
    with pytest.raises(ConfigError, match="policy"):
        _cfg(tmp_path, "px4", {"policy": "ignore"})


def test_landing_radius_and_components():
    c = LostMemberConfig("continue", 1.0, 3.25, 2.5, 1.0, 2.3)
    # accelerate 1 s at 3.25 (1.625 m), coast 1.3 s at 3.25 m/s (4.225 m), brake 3.25^2 / 5 (2.1125 m)
    assert landing_radius(0.0, c) == pytest.approx(1.625 + 4.225 + 2.1125)
    assert landing_radius(1.0, c) > landing_radius(0.0, c)
    assert components(3, [(1, 2), (2, 3), (1, 3)], {2}) == [[1, 3]]
    assert components(3, [(1, 2), (2, 3)], {2}) == [[1], [3]]  # a path without its middle
    assert components(4, [(1, 2), (2, 3), (3, 4)], set()) == [[1, 2, 3, 4]]


class _Plan:
    """The flight plan's side of the policy: what it was asked (record, lost_member)."""

    def __init__(self) -> None:
        self.records: list[str] = []
        self.landings: list[str] = []

    def record(self, t_s: float, text: str) -> None:
        self.records.append(text)

    def lost_member(self, t_s: float, why: str) -> list:
        self.landings.append(why)
        return [why]


def test_policy_continue_lands_only_when_the_graph_falls_apart_and_land_always():
    c = LostMemberConfig("continue", 1.0, 3.25, 2.5, 1.0, 2.3)
    ring, path = [(1, 2), (2, 3), (1, 3)], [(1, 2), (2, 3)]
    plan = _Plan()
    pol = LostPolicy(c, 1, 3, ring, lost={})
    pol.declared([("lost", 2, 5_000_000, "lost vehicle 2: ...")], plan)
    assert plan.records == ["lost vehicle 2: ..."] and plan.landings == [] and pol.landing is None
    assert pol.report()["graph_components"] == [[1, 3]]
    plan = _Plan()
    pol = LostPolicy(c, 1, 3, path, lost={})
    pol.declared([("lost", 2, 5_000_000, "lost vehicle 2: ...")], plan)
    assert len(plan.landings) == 1 and "falls apart into [[1], [3]]" in plan.landings[0], plan.landings
    plan = _Plan()
    pol = LostPolicy(LostMemberConfig("land", 1.0, 3.25, 2.5, 1.0, 2.3), 1, 3, ring, lost={})
    pol.declared([("lost", 3, 5_000_000, "lost vehicle 3: ...")], plan)
    assert plan.landings == ["lost vehicle 3: ...: the group lands"] and pol.landing == plan.landings[0]
    pol.declared([("rejoined", 3, 9_000_000, "vehicle 3 heard again")], plan)
    assert pol.report()["lost"]["3"]["rejoined_t_s"] == [9.0] and pol.report()["graph_components"] == [[1, 2, 3]]


def _sample(j: int, t_us: int, seq: int, x: float) -> NeighbourSample:
    return NeighbourSample(j, t_us, seq, (x, 0.0, -10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 9.8, 0.0)


def test_measurement_declares_caps_and_readmits():
    cfg = LostMemberConfig("continue", 1.0, 3.25, 2.5, 1.0, 2.3)
    m = BridgeMeasurement(1, [2, 3], mass_kg=1.0, gravity_mps2=9.8, fade_start_s=0.1, fade_end_s=0.5,
                          max_extrapolation_s=0.2, with_own_velocity=False,
                          safety=SafetyModel(10.0, 8.0, 0.1), lost=cfg)  # fmt: skip
    m.own.t_att_us = m.own.t_pos_us = 0
    m.own.position_m = (0.0, 0.0, -10.0)
    for k in range(100):  # vehicle 3 talks throughout; vehicle 2 stops at 0.1 s
        m.table.offer(_sample(3, k * 10_000, k, 5.0))
        if k <= 10:
            m.table.offer(_sample(2, k * 10_000, k, -5.0))
        m.build(k * 10_000)
    assert m.lost == {} and m.take_lost_events() == []
    ev = []
    for k in range(100, 400):
        m.table.offer(_sample(3, k * 10_000, k, 5.0))
        inp, used = m.build(k * 10_000)
        ev += m.take_lost_events()
        if k == 110:  # 1.00 s after the last sample (0.10 s): not yet (strictly longer than the timeout)
            assert ev == []
    assert [(e[0], e[1]) for e in ev] == [("lost", 2)] and "lost vehicle 2" in ev[0][3], ev
    assert ev[0][2] == 1_110_000  # the first tick more than 1 s after its last sample
    assert [u for u in used if u[0] == 2][0][2] == 0.0 and [n.vehicle_id for n in inp.neighbours] == [3]  # out of the consensus
    ball = {o.vehicle_id: o for o in inp.others}[2]
    r = landing_radius(0.0, cfg)
    assert ball.radius_m == r and ball.radius_rate_mps == 0.0 and not ball.cooperative  # stopped growing
    m.table.offer(_sample(2, 4_000_000, 500, -5.0))  # heard again
    inp, used = m.build(4_000_000)
    assert [e[:2] for e in m.take_lost_events()] == [("rejoined", 2)] and m.lost == {} and 2 in [n.vehicle_id for n in inp.neighbours]


# --- end to end: SIGKILL a bridge in the mission -----------------------------------------------
def mission_raw(autopilot: str, policy: str, run_s: float) -> dict:
    raw = read_toml_file(MISSION)
    raw["sitl"].update(autopilot=autopilot, ekf_position_ready_s=0.5, gnss_bias_m=0.0)
    ph = raw["bridge"]["phases"]
    ph.update(takeoff_alt_m=2.0, takeoff_tolerance_m=0.3, start_lead_s=1.0, run_s=run_s)
    raw["bridge"]["geofence"]["altitude_min_m"] = 1.0
    raw["controller"]["anchor"]["target_ned_m"] = [0.0, 0.0, -2.0]
    raw["bridge"]["lost_member"] = {"policy": policy, "timeout_s": 1.0}
    return raw


def run_mission(raw: dict, tmp_path, duration_s: float, kill: str) -> dict:
    cfg = tmp_path / "scenario.toml"
    cfg.write_text(toml_dumps(raw))
    b, o, g = free_port_block(6)
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + 3}"]  # fmt: skip
    args = [sys.executable, "-m", "rdv_mav", "swarm", str(cfg), "--clock", "lockstep", "--duration", str(duration_s),
            "--out", str(tmp_path / "run"), "--force", "--quiet", *[a for s in sets for a in ("--set", s)],
            "--kill-bridge", kill]  # fmt: skip
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads((tmp_path / "run" / "summary.json").read_text())


def _bridge(tmp_path, i: int) -> dict:
    return json.loads((tmp_path / "run" / f"bridge{i}" / "summary.json").read_text())


@pytest.mark.parametrize(("autopilot", "policy"), [
    ("ardupilot", "continue"), ("px4", "land"),  # each personality once in the default run (50-60 s wall each at load 20)
    pytest.param("px4", "continue", marks=pytest.mark.slow), pytest.param("ardupilot", "land", marks=pytest.mark.slow)])
def test_a_killed_member_is_lost_and_the_survivors_keep_their_fences(autopilot, policy, tmp_path):
    run_s = 12.0
    run_mission(mission_raw(autopilot, policy, run_s), tmp_path, run_s + 2.0, f"2@{KILL_AT_S}:never")
    sitl = json.loads((tmp_path / "run" / "sitl" / "summary.json").read_text())
    v2 = sitl["vehicles"][1]
    assert v2["mode_changes"][-1]["mode"] in ("LAND", "AUTO.LAND"), v2["mode_changes"]  # landing by its failsafe
    for i in (1, 3):
        b = _bridge(tmp_path, i)
        assert b["geofence"]["breach"] is None, (i, b["geofence"])
        lm = b["lost_member"]
        assert list(lm["lost"]) == ["2"] and lm["graph_components"] == [[1, 3]], lm
        t_lost = lm["lost"]["2"]["t_s"]
        tl = b["flight_phases"]["timeline"]
        noted = [e for e in tl if e.get("event")]
        assert len(noted) == 1 and noted[0]["why"].startswith("lost vehicle 2: silent for") and noted[0]["phase"] == "run"
        phases = [e["phase"] for e in tl if not e.get("event")]
        k = phases.index("run")
        assert phases[k:k + 2] == ["run", "land"] and phases[k + 2:] in ([], ["landed"]), tl
        land = [e for e in tl if e["phase"] == "land" and not e.get("event")][0]
        if policy == "land":
            assert "lost vehicle 2" in land["why"] and land["t_s"] == t_lost, land
            assert lm["landed_for"] == land["why"]
        else:
            assert land["why"].startswith("end of the run"), land
            assert lm["landed_for"] is None
        v = sitl["vehicles"][i - 1]
        assert v["armed"] or v["arming_events"][-1]["why"] == "landing", v["arming_events"]
        assert v["mode_changes"][-1]["mode"] in ("LAND", "AUTO.LAND"), v["mode_changes"]  # the bridge's landing
    # the declaration is made in the tick's measurement: a survivor's log re-executes bit for bit
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "replay", str(tmp_path / "run" / "bridge1" / "bridge.tlog"),
                        "--check", "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0 and "0 mismatches" in p.stdout + p.stderr, p.stdout + p.stderr
    # the dead vehicle's silence was declared about KILL + timeout after the hand-over
    b1 = _bridge(tmp_path, 1)
    handover = b1["flight_phases"]["handover_s"]
    assert 0.0 < b1["lost_member"]["lost"]["2"]["t_s"] - handover - KILL_AT_S < 2.0, (b1["lost_member"], handover)
    assert math.isfinite(handover)


# --- a killed bridge restarted mid-run (D205) ---------------------------------------------------
def _found(ap, mode: int, armed: bool = True, started: str | None = None):
    plan = FlightPlan(PhaseConfig(enabled=True, run_s=10.0), ap, StartAgreement(3, 2), retry_s=1.0)
    plan.agreement.group_started = started
    f = Facts()
    f.armed, f.custom_mode, f.in_control_mode, f.mode_name = armed, mode, ap.is_control_mode(mode), ap.mode_name(mode)
    f.system_status, f.z_m = 4, -5.0
    return plan, f, plan.step(100.0, f)


def test_the_flight_plan_of_a_restarted_bridge():
    px4, ardu = Px4Adapter(), ArduPilotAdapter()
    for ap, mode in ((px4, (4 << 16) | (6 << 24)), (px4, (4 << 16) | (5 << 24)), (ardu, 9), (ardu, 6), (ardu, 21)):
        plan, f, acts = _found(ap, mode)  # the failsafe's LAND / RTL: left alone, nothing commanded
        assert plan.phase == FlightPhase.LAND and plan.hands_off and "not taking it back" in plan.timeline[-1]["why"]
        for t in range(101, 120):
            acts += plan.step(float(t), f)
        assert not [a for a in acts if a.kind in (Do.COMMAND, Do.HANDOVER, Do.STREAM)], (ap.label, mode, acts)
        f.armed = False
        plan.step(121.0, f)
        assert plan.phase == FlightPhase.LANDED
    for ap, mode in ((ardu, 5), (px4, (4 << 16) | (3 << 24))):  # the autopilot's hold (LOITER, AUTO.LOITER): landed (D243)
        plan, f, acts = _found(ap, mode)
        assert plan.phase == FlightPhase.LAND and not plan.hands_off and "landing it" in plan.timeline[-1]["why"]
        cmds = [a for a in acts + plan.step(105.0, f) if a.kind is Do.COMMAND]
        assert cmds and cmds[0].command.command == ap.land().command, (ap.label, acts)  # MAV_CMD_NAV_LAND (or the mode)
    plan, f, acts = _found(ardu, 2)  # a pilot's ALT_HOLD: hold, commanding nothing
    assert plan.phase == FlightPhase.HOLD and not [a for a in acts + plan.step(105.0, f) if a.kind is Do.COMMAND]
    plan, f, acts = _found(ardu, 4)  # GUIDED: re-join
    assert plan.phase == FlightPhase.RUN and [a.kind for a in acts][-1] is Do.HANDOVER and plan.rejoined
    plan.agreement.group_start_us = 95_000_000  # the group's start, heard after the re-join: the run ends with it
    assert [a.kind for a in plan.step(104.9, f)] == [] and plan.step(105.0, f)[0].kind is Do.STOP
    plan, f, acts = _found(px4, 0, armed=False, started="vehicle 1 in run since 95.000 s")  # landed by its failsafe
    assert plan.phase == FlightPhase.LANDED and "not taking off alone" in plan.timeline[-1]["why"] and not acts[1:]


def _control_modes_after(v: dict, t_s: float) -> list[str]:
    return [m["mode"] for m in v["mode_changes"] if m["t_s"] > t_s and m["mode"] in ("GUIDED", "OFFBOARD")]


@pytest.mark.slow  # 95-100 s wall each at load 20 (a 60 s lockstep run); the unit tests above cover the logic
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_restarted_bridge_never_takes_back_the_autopilots_landing(autopilot, tmp_path):
    """Killed 3 s after the hand-over, restarted 2 wall s later: by then the failsafe (companion_loss)
    is landing the vehicle (PX4 AUTO.LAND 1.5 s, ArduCopter LAND 2.3 s after the last setpoint), and
    the restarted bridge leaves it alone (found armed in LAND: phase land, nothing commanded; or, on a
    fast machine, found it disarmed on the ground after the group's hand-over: not taking off alone)."""
    run_mission(mission_raw(autopilot, "continue", RESTART_RUN_S), tmp_path, RESTART_RUN_S, f"2@{KILL_AT_S}:2")
    sitl = json.loads((tmp_path / "run" / "sitl" / "summary.json").read_text())
    v2 = sitl["vehicles"][1]
    fs = [m for m in v2["mode_changes"] if m["mode"] in ("LAND", "AUTO.LAND")]
    assert fs, v2["mode_changes"]
    assert _control_modes_after(v2, fs[0]["t_s"]) == [], v2["mode_changes"]  # never taken back
    assert [e["armed"] for e in v2["arming_events"]].count(True) == 1, v2["arming_events"]  # never re-armed
    b = json.loads((tmp_path / "run" / "bridge2-restart1" / "summary.json").read_text())
    tl = b["flight_phases"]["timeline"]
    last = tl[-1]
    found_landing = last["phase"] in ("land", "landed") and any("not taking it back" in e["why"] for e in tl)
    found_down = last["phase"] == "landed" and "not taking off alone" in last["why"]
    assert found_landing or found_down, tl
    assert b["time_in_offboard_s"] == 0.0 and b["counters"]["setpoints_sent"] == 0 or found_down, b["counters"]


def test_a_restarted_bridge_rejoins_a_vehicle_still_in_guided_with_signing(tmp_path):
    """ArduCopter with a 60 s GCS failsafe: the killed bridge's vehicle levels and holds in GUIDED
    (GUID_TIMEOUT); the restarted bridge finds it armed in GUIDED, re-joins (RUN, control setpoints,
    signed: the SITL and the other bridges accept its frames), and its neighbours take it back into
    the consensus."""
    raw = mission_raw("ardupilot", "continue", RESTART_RUN_S)
    raw["bridge"]["companion_loss"]["timeout_s"] = 120.0
    raw["bridge"]["signing_key_dir"] = "keys"
    (tmp_path / "scenario.toml").write_text(toml_dumps(raw))
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "keygen", str(tmp_path / "scenario.toml")], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr
    run_mission(raw, tmp_path, RESTART_RUN_S, f"2@{KILL_AT_S}:1")
    b = json.loads((tmp_path / "run" / "bridge2-restart1" / "summary.json").read_text())
    tl = b["flight_phases"]["timeline"]
    phases = [e["phase"] for e in tl if not e.get("event")]
    assert phases[:2] == ["health", "run"] and "re-joining" in tl[1]["why"], tl
    assert phases[2:] in ([], ["land"]), tl  # the group's run end (run_s from the group's start), not one of its own
    assert not [e for e in tl if e.get("event")], tl  # it lost nobody: the others land when it does
    assert b["time_in_offboard_s"] > 1.0, b["time_in_offboard_s"]
    sitl = json.loads((tmp_path / "run" / "sitl" / "summary.json").read_text())
    v2 = sitl["vehicles"][1]
    assert [m["mode"] for m in v2["mode_changes"]].count("LAND") <= 1 and "RTL" not in str(v2["mode_changes"])
    sig = v2["signing"]  # the autopilot link: both bridge processes' frames accepted, none refused as a replay
    assert sig["accepted"] > 0 and not any(sig["rejected"].values()), sig
    for i in (1, 3):
        s = _bridge(tmp_path, i)
        nb = s["neighbours"]["2"]
        assert nb["sender_restarts"] >= 1 and s["neighbour_link"]["signing"]["rejected"].get("bad_signature", 0) == 0, nb
        rec = s["lost_member"]["lost"].get("2")
        # whether the restart's silence (1 s + the new process's start-up, wall time) outlasts the 1 s timeout on
        # the SITL's clock depends on how fast the machine runs the SITL: if it was declared lost, it came back
        assert rec is None or rec.get("rejoined_t_s"), s["lost_member"]
