"""The shared-frame offset as pure logic (rdv_mav/bridge/autopilot/origin.py, bridge.frame_origin)."""

from __future__ import annotations

import math

import pytest

from rdv_mav.bridge.autopilot.origin import AUTO_TRIES, FrameOrigin
from rdv_mav.geometry.geodetic import ned_from_geodetic

DATUM = (47.397742, 8.545594, 488.0)


def test_the_autopilots_origin_is_placed_against_the_datum_and_its_move_is_an_event():
    fo = FrameOrigin("autopilot", DATUM, (0.0, 0.0, 0.0), 1)
    n = fo.heard(47.3978, 8.5457, 490.0)
    assert not n.malformed and n.event is None and "shared frame" in n.logs[-1]
    assert fo.offset_ned_m == pytest.approx(ned_from_geodetic(47.3978, 8.5457, 490.0, *DATUM))
    assert fo.source == "autopilot" and not fo.wanted
    assert fo.heard(47.3978, 8.5457, 490.0).event is None  # the same origin again: nothing
    n = fo.heard(47.3979, 8.5457, 490.0)
    assert n.event is not None and "moved by 11.1" in n.event  # 1e-4 deg of latitude is 11.1 m
    assert fo.report()["ekf_origin_lat_lon_alt"] == [47.3979, 8.5457, 490.0]


def test_a_config_offset_that_disagrees_is_warned_about():
    fo = FrameOrigin("auto", DATUM, (5.0, 0.0, 0.0), 2)
    n = fo.heard(*DATUM)
    assert n.logs[0].startswith("warning: vehicles.2.local_origin_ned_m = [5.0, 0.0, 0.0]") and fo.offset_ned_m == (0, 0, 0)


@pytest.mark.parametrize("bad", [(math.nan, 8.0, 0.0), (91.0, 8.0, 0.0), (47.0, 181.0, 0.0), (47.0, 8.0, math.inf)])
def test_a_malformed_origin_changes_nothing(bad):
    fo = FrameOrigin("autopilot", DATUM, (1.0, 2.0, 3.0), 1)
    assert fo.heard(*bad).malformed and fo.offset_ned_m == (1.0, 2.0, 3.0) and fo.wanted


def test_config_mode_never_asks_and_ignores_the_autopilot():
    fo = FrameOrigin("config", DATUM, (1.0, 2.0, 3.0), 1)
    assert not fo.wanted
    assert fo.heard(47.3978, 8.5457, 490.0).logs == [] and fo.offset_ned_m == (1.0, 2.0, 3.0)


def test_auto_falls_back_to_the_config_after_its_tries_or_a_refusal_autopilot_keeps_asking():
    fo = FrameOrigin("auto", DATUM, (1.0, 2.0, 3.0), 1)
    asks = [fo.request(False)[0] for _ in range(AUTO_TRIES)]
    assert asks == [True] * AUTO_TRIES and fo.wanted
    ask, lines = fo.request(False)
    assert not ask and not fo.wanted and "did not send it after 5 requests" in lines[0]
    fo = FrameOrigin("auto", DATUM, (1.0, 2.0, 3.0), 1)
    ask, lines = fo.request(True)
    assert not ask and "refused it" in lines[0]
    fo = FrameOrigin("autopilot", DATUM, (0.0, 0.0, 0.0), 1)
    out = [fo.request(True) for _ in range(11)]
    assert all(a for a, _ in out) and fo.wanted  # the shared frame is wrong without it: keep asking
    assert sum(1 for _, lines in out if lines) == 2  # a reminder every 5 requests
