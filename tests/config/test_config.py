"""Bad configs and class-condition violations are rejected with the promised message."""

from __future__ import annotations

import re

import pytest

from rdv_mav.config import ConfigError
from rdv_mav.control import (
    ClassConditionError,
    NestedSaturationConsensus,
    PaperTDC,
    SaturatedDampingTDC,
    check_weights,
)
from rdv_mav.scenarios.load import load_scenario
from tests.conftest import PAPER, paper, paper_raw, scenario_from


def test_paper_config_loads_as_documented():
    sc = load_scenario(PAPER)
    assert sc.n == 5 and sc.controller.b == 1.1 and sc.controller.alpha_w_N == pytest.approx(2.0 * 9.80665)
    assert sc.neighbours(0) == [1] and sc.neighbours(2) == [1, 3]
    assert sc.disturbances.enabled and sc.controller.control_rate_hz == 250.0
    # the two "side" vehicles carry the same rotation (not mirror images)
    assert sc.vehicles[1].quaternion_wxyz == sc.vehicles[3].quaternion_wxyz


@pytest.mark.parametrize(
    "sets, pattern",
    [
        (["controller.b=1.0"], r"controller\.b = 1\.0 \(from --set\): class CC needs b > 1"),
        (["controller.bb=2"], r"controller\.bb \(from --set\): unknown key \(did you mean 'controller\.b'\?\)"),
        (["controller.k_q_Nm=-1"], r"controller\.k_q_Nm = -1\.0.*must be > 0"),
        (["controller.saturation='relu'"], r"controller\.saturation = 'relu'.*must be one of 'tanh', 'algebraic'"),
        (["controller.alpha_w_N=3.9"], r"vehicle 2 violates the gain condition 2·Σ_j a_2j = 4 < ‖α w‖"),
        (["graph.weights=[1, -1, 1, 1]"], r"graph\.weights\[2\] = -1: edge weights must be finite and > 0"),
        (["graph.edges=[[1,2],[2,3],[4,5]]", "graph.weights=[1,1,1]"], r"not connected: vehicle\(s\) \[4, 5\] cannot be reached from vehicle 1"),
        (["graph.edges=[[1,2],[2,3],[3,4],[4,9]]"], r"graph\.edges\[4\] = \[4, 9\]: vehicle ids must be 1\.\.5"),
        (["graph.edges=[[1,1]]", "graph.weights=[1]"], r"a vehicle is not its own neighbour"),
        (["vehicles.2.quaternion_wxyz=[1,1,0,0]"], r"vehicles\.2\.quaternion_wxyz = \[1\.0, 1\.0, 0\.0, 0\.0\].*norm 1\.41421"),
        (["vehicles.2.position_m=[0,0]"], r"vehicles\.2\.position_m.*expected an array of 3 numbers"),
        (["vehicles.7.position_m=[0,0,0]"], r"--set vehicles\.7\.position_m: 'vehicles\.7' must be an index 1\.\.5"),
        (["simulation.trajectory_rate_hz=33"], r"trajectory_rate_hz = 33: must divide controller\.control_rate_hz"),
        (["disturbances.force_max_N=-0.1"], r"disturbances\.force_max_N = -0\.1.*must be >= 0"),
        (["vehicle.inertia_kgm2=[[1,2,0],[0,1,0],[0,0,1]]"], r"vehicle\.inertia_kgm2.*symmetric"),
        (["vehicle.max_thrust_N=10"], r"vehicle\.max_thrust_N = 10: must exceed controller\.alpha_w_N"),
        (["controller.drift_removal.enabled=true", "controller.drift_removal.gain_N=16"],
         r"vehicle 2 violates the gain condition .*drift_removal\.gain_N = 20"),
        (["world.gravity=9.8"], r"world\.gravity \(from --set\): unknown key \(did you mean 'world\.gravity_mps2'\?\)"),
        (["controller"], r"expected dotted\.key=value"),
    ],
)  # fmt: skip
def test_bad_config_values_are_rejected_naming_the_key(sets, pattern):
    with pytest.raises(ConfigError) as e:
        paper(*sets)
    msg = str(e.value)
    assert "\n" not in msg
    assert re.search(pattern, msg), msg


def test_adjacency_must_be_symmetric():
    raw = paper_raw()
    adj = [[0, 1, 0, 0, 0], [1, 0, 1, 0, 0], [0, 2, 0, 1, 0], [0, 0, 1, 0, 1], [0, 0, 0, 1, 0]]
    raw["graph"] = {"adjacency": adj}
    with pytest.raises(ConfigError, match=r"a_2,3 = 1.0 but a_3,2 = 2.0: class CC needs symmetric weights"):
        scenario_from(raw)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read scenario file"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller\nb = 2")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_scenario(bad)
    noveh = tmp_path / "noveh.toml"
    noveh.write_text("[controller]\nb = 2\n")
    with pytest.raises(ConfigError, match=r"\[vehicle\]: required table is missing"):
        load_scenario(noveh)


# Class conditions at the controller core itself (no config layer involved).
def _cc(**kw):
    args = dict(alpha_N=19.6, b=1.1, mass_kg=2.0, gravity_mps2=9.81)
    args.update(kw)
    w = args.pop("weights", {2: 1.0})
    return NestedSaturationConsensus(3, w, **args)


@pytest.mark.parametrize(
    "kw, pattern",
    [
        ({"b": 0.9}, r"vehicle 3: b = 0.9: class CC needs b > 1"),
        ({"weights": {2: -1.0}}, r"vehicle 3: a_3,2 = -1.0: weights must be >= 0"),
        ({"weights": {2: 5.0, 4: 5.0}}, r"vehicle 3: gain condition violated: 2·Σ_j a_3j = 20 must be < ‖α w‖ = 19.6"),
        ({"weights": {3: 1.0}}, r"vehicle 3: a vehicle is not its own neighbour"),
    ],
)
def test_consensus_class_conditions(kw, pattern):
    with pytest.raises(ClassConditionError, match=pattern):
        _cc(**kw)


def test_graph_class_conditions():
    with pytest.raises(ClassConditionError, match=r"a_1,2 = 1.0 but a_2,1 = 0"):
        check_weights([[0, 1.0, 0], [0, 0, 1.0], [0, 1.0, 0]])
    with pytest.raises(ClassConditionError, match=r"vehicle\(s\) \[3\] cannot be reached"):
        check_weights([[0, 1.0, 0], [1.0, 0, 0], [0, 0, 0]])
    with pytest.raises(ClassConditionError, match="weights must be >= 0"):
        check_weights([[0, -1.0], [-1.0, 0]])


def test_tdc_class_conditions():
    with pytest.raises(ClassConditionError, match="class TDC needs k_q > 0"):
        PaperTDC(0.0, [1, 1, 1])
    with pytest.raises(ClassConditionError, match="positive definite"):
        PaperTDC(1.0, [1, -1, 1])
    with pytest.raises(ClassConditionError, match="symmetric"):
        PaperTDC(1.0, [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ClassConditionError, match="omega_sat_radps"):
        SaturatedDampingTDC(1.0, [1, 1, 1], 0.0)
