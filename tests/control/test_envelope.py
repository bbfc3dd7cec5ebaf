"""The ABSOLUTE group anchor and the hover seed (issue 11 item 1(b), the rest of 1(a); docs/envelope.md).

Unit: the virtual leader is exactly a neighbour at rest at the target; its derivatives (Lemma 1)
hold along closed-loop trajectories; config errors name the key. In-process: with a 7 % thrust
error the anchor holds the group at the target, the pure law does not. Over MAVLink (SITL + 3
bridges, lockstep, rate mode, ground truth): the envelope holds altitude and stops the group;
the pure law climbs; the bridge's thrust normalisation follows the advertised MPC_THR_HOVER.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from rdv_mav.config import ConfigError
from rdv_mav.config.scenario import parse_scenario
from rdv_mav.control.envelope import ANCHOR_ID, AbsoluteAnchor
from rdv_mav.geometry import quat_to_rot
from rdv_mav.measurement import AbsoluteMeasurement, build_local_input
from rdv_mav.scenarios.load import load_scenario
from rdv_mav.simulation import FixedStepSimulator
from tests.conftest import paper, scenario_from
from tests.derivatives_check import check_derivatives, near_zero_raw
from tests.sitl_harness import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import envelope_study as study  # noqa: E402

ENV = ROOT / "configs" / "envelope_three.toml"
ANCHOR = ("controller.anchor.enabled=true", "controller.anchor.gain_N=1.5", "controller.anchor.target_ned_m=[1, -2, 0.5]")


def test_virtual_leader_is_a_neighbour_at_rest_at_the_target():
    """The leader a vehicle sees equals what the measurement layer makes of a real vehicle at the
    target, at rest, level, hovering (u = m g): same relative position, velocity and attitude."""
    q = (math.cos(0.3), 0.2, -0.4, math.sin(0.3))
    n = math.sqrt(sum(c * c for c in q))
    R = quat_to_rot(tuple(c / n for c in q))
    own = AbsoluteMeasurement((3.0, -1.0, -20.0), (0.4, -0.2, 0.7), R, (0.1, 0.2, -0.3), 20.0, 1.0)
    target = (4.0, 3.0, -25.0)
    leader = AbsoluteMeasurement(target, (0.0, 0.0, 0.0), quat_to_rot((1.0, 0.0, 0.0, 0.0)), (0.0, 0.0, 0.0), 2 * 9.80665, 0.0)
    ref = build_local_input(0, [own, leader], [1], ids=[ANCHOR_ID]).neighbours[0]
    got = AbsoluteAnchor(1, 2.0, target, mass_kg=2.0, gravity_mps2=9.80665).leader(own.position_m, own.velocity_mps, R)
    for a, b in zip(got, ref):
        assert np.allclose(a, b, rtol=0, atol=1e-12), (got, ref)


@pytest.mark.parametrize("sets", [ANCHOR, (*ANCHOR, "controller.drift_removal.enabled=true")])
def test_anchor_derivatives_are_exact_along_the_closed_loop(sets):
    """Lemma 1's derivatives with the leader as a neighbour, against finite differences of the
    continuous closed loop (tests/control/test_derivatives.py)."""
    check_derivatives(scenario_from(near_zero_raw(), *sets), 0.1)
    check_derivatives(paper("disturbances.enabled=false", *sets), 1.5)


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"anchor.gain_N.*gain condition|gain condition.*anchor.gain_N"):
        load_scenario(ENV, ["controller.anchor.gain_N=8.0"])
    with pytest.raises(ConfigError, match=r"controller.anchor.gain_N = 3.*thrust bound.*max_thrust_N"):
        load_scenario(ENV, ["controller.anchor.gain_N=3.0", "vehicle.max_thrust_N=25.0"])
    with pytest.raises(ConfigError, match=r"controller.anchor.target_ned_m"):
        load_scenario(ENV, ["controller.anchor.target_ned_m=[0, 0]"])
    with pytest.raises(ConfigError, match=r"controller.anchor.gain_N = 0"):
        load_scenario(ENV, ["controller.anchor.gain_N=0"])
    with pytest.raises(ConfigError, match=r"controller.anchor.gian_N.*unknown key"):
        load_scenario(ENV, ["controller.anchor.gian_N=1"])
    # default off: the paper's scenario has no anchor
    assert not paper().controller.anchor


def test_batched_engine_refuses_the_anchor():
    from rdv_mav.batched import BatchedSimulator
    from rdv_mav.control.errors import ClassConditionError

    with pytest.raises(ClassConditionError, match="batched engine does not implement the ABSOLUTE group anchor"):
        BatchedSimulator(load_scenario(ENV, mavlink=False))


def _inprocess(hover_true, *, envelope: bool, duration: float = 110.0, settle_s: float = 80.0):
    raw = study.scenario_raw(3, hover_true, duration, envelope)
    sc = parse_scenario(raw, str(ENV), mavlink=False)
    res = FixedStepSimulator(sc, thrust_scale=[study.ADVERTISED / h for h in hover_true]).run()
    return study.score(res.t, res.x[:, :, 2], res.v, study.target_altitude(raw), settle_s)


def test_inprocess_anchor_holds_a_seven_percent_thrust_error():
    """Every vehicle 7 % short of thrust (the centroid's worst case), no hover estimate: the anchor
    alone holds the centroid within 1 m and stops the group; the pure law sinks away. In-process
    runs apply the SITL's drag (D76), 3.6 N/(m/s) here: against the anchor's bounded pull the
    group creeps back slowly (1.5 m off at 60 s), hence 80 s to settle; the hover estimate, on over
    MAVLink below, removes the error itself and settles in ~20 s."""
    hov = study.CASES[3]["all_high"]
    on = _inprocess(hov, envelope=True)
    assert on["pass"], on
    off = _inprocess(hov, envelope=False, duration=45.0, settle_s=30.0)
    assert off["centroid_alt_err_max_after_settle_m"] > 5.0, off
    assert off["common_speed_mean_last10s_mps"] > 0.2, off


# --- over MAVLink: SITL + 3 bridges, lockstep, rate mode, scored on ground truth ---------------------
SUITE_DURATION_S = 40.0
SUITE_SETTLE_S = 28.0


def _mavlink(tmp_path, hover_true, duration, *, envelope=True, edit=None):
    raw = study.scenario_raw(3, hover_true, duration, envelope)
    if edit is not None:
        edit(raw)
    study.run_swarm(raw, tmp_path, duration, extra=("--no-plots",))
    t, z, v = study.ground_truth(tmp_path / "run" / "sitl" / "ground_truth.csv")
    return raw, t, z, v


def _climb(t, z, last_s=10.0):
    k = t >= t[-1] - last_s
    zc = z[k].mean(axis=1)
    return -(zc[-1] - zc[0]) / (t[k][-1] - t[k][0])


def test_mavlink_envelope_holds_altitude_and_stops_the_group(tmp_path):
    """Advertised hover 0.5, true 0.535 / 0.465 / 0.535, drag: with the envelope on the centroid is
    within ±1 m of the target's altitude and every vehicle within ±2 m from 28 s on, the common speed
    over the last 10 s is below 0.1 m/s, and each bridge read MPC_THR_HOVER and estimated its hover."""
    import json

    raw, t, z, v = _mavlink(tmp_path, study.CASES[3]["mixed"], SUITE_DURATION_S)
    s = study.score(t, z, v, study.target_altitude(raw), settle_s=SUITE_SETTLE_S)
    assert s["pass"], s
    assert t[-1] >= SUITE_DURATION_S - 0.1
    for k, h in enumerate(study.CASES[3]["mixed"], start=1):
        b = json.loads((tmp_path / "run" / f"bridge{k}" / "summary.json").read_text())
        assert b["hover_param"] == {"name": "MPC_THR_HOVER", "value": 0.5, "used": True, "config_hover": pytest.approx(0.5)}
        assert b["hover_estimate"]["hover"] == pytest.approx(h, rel=0.01)
        assert b["anchor"]["target_ned_m"] == [4.0, 3.0, -25.0]
        assert not b["autopilot_params"]["not_confirmed"]


def test_mavlink_pure_law_climbs_and_the_advertised_hover_fixes_the_normalisation(tmp_path):
    """Envelope off, every true hover 0.465 < 0.5 advertised: the pure law climbs (m g (0.5/0.465 - 1)
    / k = 0.41 m/s). Same vehicles, still the pure law, but the autopilot advertising the truth
    (MPC_THR_HOVER 0.465) and bridge.hover_from_autopilot on: the bridge normalises by it and the
    climb is gone."""
    hov = study.CASES[3]["all_low"]
    _, t, z, _ = _mavlink(tmp_path / "pure", hov, 20.0, envelope=False)
    climb = _climb(t, z)
    assert 0.25 < climb < 0.6, climb

    def truthful(raw):
        raw["sitl"]["hover_thrust_param"] = 0.465
        raw["bridge"]["hover_from_autopilot"] = True

    _, t, z, _ = _mavlink(tmp_path / "seeded", hov, 20.0, envelope=False, edit=truthful)
    climb = _climb(t, z)
    assert abs(climb) < 0.05, climb
