"""A dead companion lands its vehicle (``[bridge.companion_loss]``, docs/faults.md, D140-D141).

Unit: the parameters the bridge sets for PX4 and ArduPilot, the config's checks, the heartbeat period;
the bundled ArduCopter's GCS failsafe (sim/personality/gcs_failsafe.py) as pure logic.
End to end (SITL + 3 bridge processes, lockstep, real UDP on 127.0.0.1): bridge 2 is SIGKILLed 3 s
after the release and never restarted; its vehicle lands and disarms by itself within the bound of
docs/faults.md, on each personality, while the other two fly on.
"""

from __future__ import annotations

import json
import sys

import pytest

from rdv_mav.bridge.autopilot.companion_loss import (
    CompanionLossConfig,
    companion_loss_params,
    heartbeat_period_s,
)
from rdv_mav.bridge.config import parse_bridge
from rdv_mav.config import ConfigError
from rdv_mav.scenarios.load import load_scenario
from sim.autopilot import SEV_WARNING
from sim.personality import ArduCopterAutopilot, ArduOptions
from sim.personality.ardupilot import LAND_DETECTOR_TRIGGER_S, MOT_SPOOL_TIME_DEFAULT_S
from sim.personality.ardupilot import CopterMode
from sim.personality.gcs_failsafe import CHECK_PERIOD_S, LAND_PAUSE_S
from tests.sitl_harness import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import envelope_study as study  # noqa: E402

ALT_M = 4.0
KILL_AT_S = 3.0  # scenario time (after the release)


# --- the bridge's side -------------------------------------------------------------------------
def test_params_px4_and_ardupilot():
    cfg = CompanionLossConfig("land", 2.0)
    assert companion_loss_params(cfg, "px4", 3) == {"COM_OBL_RC_ACT": 4.0}
    assert companion_loss_params(CompanionLossConfig("rtl", 2.0), "px4", 3) == {"COM_OBL_RC_ACT": 3.0}
    assert companion_loss_params(cfg, "ardupilot", 3) == {"MAV_GCS_SYSID": 3.0, "FS_GCS_ENABLE": 5.0,
                                                         "FS_GCS_TIMEOUT": 2.0}  # fmt: skip
    assert companion_loss_params(None, "ardupilot", 3) == {}
    assert heartbeat_period_s(cfg, "ardupilot") == 0.5
    assert heartbeat_period_s(CompanionLossConfig("land", 8.0), "ardupilot") == 1.0
    assert heartbeat_period_s(cfg, "px4") == 1.0 and heartbeat_period_s(None, "ardupilot") == 1.0


def _bridge_cfg(tmp_path, autopilot: str, extra: str):
    text = (ROOT / "configs" / "three_rate.toml").read_text()
    text = text.replace('[bridge]\n', f'[bridge]\nautopilot = "{autopilot}"\n', 1) + extra
    p = tmp_path / "s.toml"
    p.write_text(text)
    sc = load_scenario(p)
    return parse_bridge(sc)


def test_config_reads_and_checks(tmp_path):
    cfg = _bridge_cfg(tmp_path, "ardupilot", '\n[bridge.companion_loss]\naction = "land"\ntimeout_s = 3\n')
    assert cfg.companion_loss == CompanionLossConfig("land", 3.0)
    assert _bridge_cfg(tmp_path, "px4", "").companion_loss is None
    with pytest.raises(ConfigError, match="timeout_s"):
        _bridge_cfg(tmp_path, "ardupilot", '\n[bridge.companion_loss]\naction = "land"\ntimeout_s = 1\n')
    with pytest.raises(ConfigError, match="COM_OBL_RC_ACT"):
        _bridge_cfg(tmp_path, "px4", '\n[bridge.companion_loss]\naction = "land"\n'
                    '\n[bridge.offboard_loss]\naction = "hold"\n')  # fmt: skip
    with pytest.raises(ConfigError, match="action"):
        _bridge_cfg(tmp_path, "px4", '\n[bridge.companion_loss]\naction = "hover"\n')


# --- the bundled ArduCopter's GCS failsafe ------------------------------------------------------
def _copter(**params: float) -> ArduCopterAutopilot:
    ap = ArduCopterAutopilot(1, ArduOptions(position_ready_s=0.0))
    for k, v in {"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 2.0, "MAV_GCS_SYSID": 1, **params}.items():
        assert ap.set_param(k, v) is not None
    ap.set_mode(0.0, CopterMode.GUIDED)
    ap._do_arm(0.0)
    ap.in_air = True
    return ap


def _run(ap: ArduCopterAutopilot, t0: float, t1: float, dt: float = 0.01) -> None:
    t = t0
    while t < t1:
        ap.update(t)
        t += dt


def test_arducopter_defaults_are_arducopters():
    ap = ArduCopterAutopilot(1, ArduOptions())
    assert [(p.name, p.value, p.is_int) for p in ap.params if p.name in
            ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "MAV_GCS_SYSID", "FS_OPTIONS")] == [
        ("FS_GCS_ENABLE", 0, True), ("FS_GCS_TIMEOUT", 5.0, False), ("MAV_GCS_SYSID", 255, True),
        ("FS_OPTIONS", 16, True)]  # fmt: skip


def test_gcs_failsafe_lands_after_the_timeout_with_the_pause():
    ap = _copter()
    ap.heard_heartbeat(0.0, 1)
    _run(ap, 0.0, 2.0)
    assert ap.mode == CopterMode.GUIDED  # not yet: the timeout is strict
    _run(ap, 2.0, 2.0 + CHECK_PERIOD_S + 0.02)
    assert ap.mode == CopterMode.LAND and (SEV_WARNING, "GCS Failsafe") in ap.statustext
    t_fs = ap.mode_changes[-1][0]
    assert 2.0 < t_fs <= 2.0 + CHECK_PERIOD_S + 0.02
    assert ap.flight_task().kind == "hold"  # LAND_WITH_DELAY_MS
    _run(ap, t_fs, t_fs + LAND_PAUSE_S + 0.02)
    assert ap.flight_task().kind == "descend"
    ap.heard_heartbeat(ap.now, 1)
    _run(ap, ap.now, ap.now + 0.5)
    assert (SEV_WARNING, "GCS Failsafe Cleared") in ap.statustext and ap.mode == CopterMode.LAND  # no way back


def test_gcs_failsafe_counts_only_the_gcs_sysid_and_never_before_the_first():
    ap = _copter()
    _run(ap, 0.0, 10.0)
    assert ap.mode == CopterMode.GUIDED  # never heard: GCS failsafe cannot trigger
    ap.heard_heartbeat(10.0, 255)  # a ground station that is not MAV_GCS_SYSID
    _run(ap, 10.0, 20.0)
    assert ap.mode == CopterMode.GUIDED
    ap.heard_heartbeat(20.0, 1)
    for k in range(10):  # heartbeats every 0.5 s keep it quiet
        _run(ap, 20.0 + 0.5 * k, 20.5 + 0.5 * k)
        ap.heard_heartbeat(20.5 + 0.5 * k, 1)
    assert ap.mode == CopterMode.GUIDED and ap.gcs.events == 0
    off = _copter(FS_GCS_ENABLE=0)
    off.heard_heartbeat(0.0, 1)
    _run(off, 0.0, 10.0)
    assert off.mode == CopterMode.GUIDED


def test_gcs_failsafe_on_the_ground_disarms_and_rtl_option():
    ap = _copter()
    ap.in_air = False
    ap.heard_heartbeat(0.0, 1)
    _run(ap, 0.0, 3.0)
    assert not ap.armed and (SEV_WARNING, "GCS Failsafe - Disarming") in ap.statustext
    rtl = _copter(FS_GCS_ENABLE=1)
    rtl.heard_heartbeat(0.0, 1)
    _run(rtl, 0.0, 3.0)
    assert rtl.mode == CopterMode.RTL


# --- end to end: SIGKILL a bridge ---------------------------------------------------------------
def bound_s(autopilot: str, alt_m: float) -> float:
    """docs/faults.md's bound for a dead companion's vehicle, hovering ``alt_m`` above the ground, to be
    disarmed on the ground (lockstep, the bundled personalities' defaults; 10 % + 1 s slack for the
    controller's vertical speed at the kill and the touchdown)."""
    if autopilot == "px4":  # COM_OF_LOSS_T 1 + failsafe delay 0.4, MPC_LAND_SPEED 0.7, COM_DISARM_LAND 2
        nominal = 1.0 + 0.4 + alt_m / 0.7 + 2.0
    else:  # heartbeat period 0.5 + FS_GCS_TIMEOUT 2 + check 0.3, LAND pause 4, LAND_SPEED 0.5, then the land
        # detector and the spool-down before the disarm (autopilot-facts §3.21)
        nominal = 0.5 + 2.0 + CHECK_PERIOD_S + LAND_PAUSE_S + alt_m / 0.5 + LAND_DETECTOR_TRIGGER_S + MOT_SPOOL_TIME_DEFAULT_S
    return nominal * 1.1 + 1.0


def kill_scenario(autopilot: str) -> dict:
    raw = study.scenario_raw(3, study.CASES[3]["mixed"], 20.0)
    raw["sitl"]["autopilot"] = autopilot
    raw["sitl"]["ground"] = {"enabled": True}
    raw["sitl"]["thrust"]["drag_N_per_mps"] = 0.0  # the SITL's descent task has no integrator: drag would slow it
    for v in raw["vehicles"]:
        v["position_m"][2] = -ALT_M
    raw["controller"]["anchor"]["target_ned_m"] = [0.0, 0.0, -ALT_M]
    raw["bridge"]["geofence"]["enabled"] = False
    raw["bridge"]["offboard_loss"] = {"timeout_s": 1.0}
    raw["bridge"]["companion_loss"] = {"action": "land", "timeout_s": 2.0}
    return raw


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_sigkilled_bridge_its_vehicle_lands_and_disarms_within_the_bound(autopilot, tmp_path):
    bound = bound_s(autopilot, ALT_M)
    duration = KILL_AT_S + bound + 1.0
    study.run_swarm(kill_scenario(autopilot), tmp_path, duration,
                           extra=("--kill-bridge", f"2@{KILL_AT_S}:never"))  # fmt: skip
    run = tmp_path / "run"
    sitl = json.loads((run / "sitl" / "summary.json").read_text())
    t0 = sitl["release_time_s"]  # scenario time 0 on the SITL's clock (the lockstep release)
    v2 = sitl["vehicles"][1]
    disarms = [e for e in v2["arming_events"] if not e["armed"]]
    assert not v2["armed"] and not v2["crashed"] and len(disarms) == 1, (v2["mode_changes"], v2["arming_events"])
    assert disarms[0]["why"] == "landing", disarms
    modes = [m["mode"] for m in v2["mode_changes"]]
    assert modes[-1] in ("LAND", "AUTO.LAND"), v2["mode_changes"]
    # the bound from the last setpoint the dead bridge sent (its death, as the autopilot sees it)
    last_sp = v2["mode_changes"][-1]["last_setpoint_t_s"]
    took = disarms[0]["t_s"] - last_sp
    assert 0 < took <= bound, (took, bound, v2["mode_changes"])
    assert abs(last_sp - t0 - KILL_AT_S) < 1.0, (last_sp, t0)
    b1 = json.loads((run / "bridge1" / "summary.json").read_text())
    want = {"COM_OBL_RC_ACT": 4.0} if autopilot == "px4" else {"MAV_GCS_SYSID": 1.0, "FS_GCS_ENABLE": 5.0,
                                                                "FS_GCS_TIMEOUT": 2.0}  # fmt: skip
    assert want.items() <= b1["autopilot_params"]["confirmed"].items()
    for v in (sitl["vehicles"][0], sitl["vehicles"][2]):  # the live bridges' vehicles fly on
        assert v["armed"] and v["mode"] in ("OFFBOARD", "GUIDED"), v["mode_changes"]
