"""The bridge sets (and confirms) autopilot parameters before it streams setpoints: ArduPilot's
GUID_OPTIONS/ATC_ANGLE_BOOST by default (docs/bridge.md), any table from the config. Against the
bundled SITL (PX4 conventions: integer parameters travel bytewise)."""

from __future__ import annotations

import json

import pytest

from rdv_mav.bridge.config import DEFAULT_PARAMS, parse_bridge
from rdv_mav.config import ConfigError
from rdv_mav.scenarios.load import load_scenario
from tests.bridge_harness import bridge
from tests.sitl_harness import PAPER, sitl


def test_defaults_per_autopilot_and_bad_tables():
    assert parse_bridge(load_scenario(PAPER)).autopilot_params == ()
    ap = parse_bridge(load_scenario(PAPER, ['bridge.autopilot="ardupilot"']))
    assert dict(ap.autopilot_params) == DEFAULT_PARAMS["ardupilot"] == {"GUID_OPTIONS": 8, "ATC_ANGLE_BOOST": 0}
    with pytest.raises(ConfigError, match="autopilot_params"):
        parse_bridge(load_scenario(PAPER, ['bridge.autopilot_params={GUID_OPTIONS="eight"}']))


def test_parameters_set_and_confirmed_before_streaming(tmp_path):
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        with bridge(tmp_path, sp, "bridge.autopilot_params={COM_OBL_RC_ACT = 1, COM_OF_LOSS_T = 1.5}") as (b, until, lines, out):
            assert until("OFFBOARD accepted"), "".join(lines)
            text = "".join(lines)
            assert "COM_OBL_RC_ACT = 1 confirmed" in text and "COM_OF_LOSS_T = 1.5 confirmed" in text, text
            b.send_signal(15)
            assert b.wait(10) == 0
        sp.stop()
    s = json.loads((out / "summary.json").read_text())
    assert s["autopilot_params"] == {"confirmed": {"COM_OBL_RC_ACT": 1.0, "COM_OF_LOSS_T": 1.5}, "not_confirmed": {}}


def test_an_unknown_parameter_keeps_the_bridge_from_flying(tmp_path):
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        with bridge(tmp_path, sp, "bridge.autopilot_params={NOT_A_PARAM = 3}", "bridge.retry_s=0.2") as (b, until, lines, out):
            assert until("has not confirmed NOT_A_PARAM = 3", 10), "".join(lines)
            b.send_signal(15)
            assert b.wait(10) == 0
        sp.stop()
        v = sp.summary()["vehicles"][0]
    assert v["mode_changes"] == [] and not v["armed"]  # never armed, never streamed
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "configure" and s["counters"]["setpoints_sent"] == 0
    assert s["autopilot_params"]["not_confirmed"] == {"NOT_A_PARAM": 3.0}
