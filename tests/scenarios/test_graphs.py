"""Graph and initial-condition generators: structure, connectivity, the gain condition, seeded
distributions (uniform on SO(3), near upside down), and their use from scenario files."""

from __future__ import annotations

import copy
import math
import re
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from rdv_mav.config import ConfigError
from rdv_mav.scenarios import initial_conditions as ic
from rdv_mav.scenarios.generate import expand
from rdv_mav.scenarios.graphs import (
    GraphError,
    assign_weights,
    complete_edges,
    components,
    erdos_renyi_edges,
    grid_edges,
    is_connected,
    path_edges,
    random_geometric_edges,
    ring_edges,
    star_edges,
    weighted_graph,
)
from rdv_mav.scenarios.load import expand_and_parse
from rdv_mav.scenarios.toml_out import dumps
from tests.conftest import paper, paper_raw

ALPHA = 2.0 * 9.80665


def _degrees(n, edges):
    d = [0] * n
    for i, j in edges:
        d[i] += 1
        d[j] += 1
    return d


# ---- deterministic graphs ----------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 5, 12])
def test_deterministic_graphs_have_the_textbook_structure(n):
    assert path_edges(n) == tuple((i, i + 1) for i in range(n - 1))
    assert _degrees(n, star_edges(n)) == [n - 1] + [1] * (n - 1)
    assert len(complete_edges(n)) == n * (n - 1) // 2 and set(_degrees(n, complete_edges(n))) == {n - 1}
    if n >= 3:
        assert len(ring_edges(n)) == n and set(_degrees(n, ring_edges(n))) == {2}
    for edges in (path_edges(n), star_edges(n), complete_edges(n), grid_edges(n)):
        assert is_connected(n, edges)
        assert all(i < j for i, j in edges) and list(edges) == sorted(set(edges))


def test_grid_is_four_neighbour_and_a_partial_last_row_stays_connected():
    e = grid_edges(12, rows=3)  # 3 x 4
    assert len(e) == 3 * 3 + 2 * 4  # horizontal + vertical
    assert max(_degrees(12, e)) == 4
    e7 = grid_edges(7, rows=2)  # 4 + 3
    assert is_connected(7, e7) and (3, 4) not in e7  # no wrap from the end of row 1 to row 2
    with pytest.raises(GraphError, match="rows = 9: must be 1..7"):
        grid_edges(7, rows=9)


def test_too_few_vehicles_are_refused_with_the_minimum():
    with pytest.raises(GraphError, match="ring graph needs at least 3 vehicles, got 2"):
        ring_edges(2)
    with pytest.raises(GraphError, match="at least 2 vehicles, got 1"):
        path_edges(1)


# ---- random graphs -----------------------------------------------------------------------------


def test_erdos_renyi_is_seeded_and_has_edge_probability_p():
    a = erdos_renyi_edges(40, 0.2, np.random.default_rng(3))
    assert a == erdos_renyi_edges(40, 0.2, np.random.default_rng(3))
    assert a != erdos_renyi_edges(40, 0.2, np.random.default_rng(4))
    counts = [len(erdos_renyi_edges(40, 0.2, np.random.default_rng(s))) for s in range(40)]
    pairs = 40 * 39 // 2
    # mean edge count 0.2·780 = 156, sd of the mean over 40 draws ≈ 1.8
    assert abs(np.mean(counts) - 0.2 * pairs) < 6.0
    with pytest.raises(GraphError, match=r"p = 1.5: must be in \(0, 1\]"):
        erdos_renyi_edges(5, 1.5, np.random.default_rng(0))


def test_random_geometric_connects_exactly_the_pairs_within_the_radius():
    x = np.random.default_rng(1).uniform(-5, 5, (30, 3))
    e = set(random_geometric_edges(x, 3.0))
    brute = {(i, j) for i in range(30) for j in range(i + 1, 30) if np.linalg.norm(x[i] - x[j]) <= 3.0}
    assert e == brute and len(e) > 10


def test_components_and_a_disconnected_graph_is_refused_naming_the_unreachable():
    assert components(5, [(0, 1), (3, 4)]) == [[0, 1], [2], [3, 4]]
    with pytest.raises(GraphError, match=r"not connected: 3 components, vehicle\(s\) \[3, 4, 5\] cannot be reached"):
        weighted_graph("erdos_renyi", 5, [(0, 1), (3, 4)], rule="fixed", weight_N=1.0, alpha_N=ALPHA)


# ---- weights and the gain condition ------------------------------------------------------------


def test_fixed_weights_that_break_the_gain_condition_are_rejected_with_the_reason():
    e = complete_edges(12)
    with pytest.raises(GraphError) as err:
        assign_weights(12, e, rule="fixed", weight_N=1.0, alpha_N=ALPHA)
    msg = str(err.value)
    assert "vehicle 1 has 11 neighbours" in msg and "2·Σ_j a_1j = 22" in msg and "violates the gain condition" in msg
    assert 'weight_rule = "fit_uniform"' in msg and "weight_N < 0.8915" in msg
    # just below the limit passes
    assert assign_weights(12, e, rule="fixed", weight_N=0.89, alpha_N=ALPHA) == (0.89,) * len(e)
    with pytest.raises(GraphError, match="leaves no room for any edge weight"):
        assign_weights(3, path_edges(3), rule="fit_uniform", weight_N=1.0, alpha_N=1.0, drift_gain_N=1.0)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 40),
    p=st.floats(0.05, 1.0),
    seed=st.integers(0, 2**32 - 1),
    alpha=st.floats(0.5, 100.0),
    a0=st.floats(0.0, 0.4),
    w=st.floats(0.01, 10.0),
    margin=st.floats(0.05, 0.99),
)
def test_fit_rules_always_satisfy_the_gain_condition(n, p, seed, alpha, a0, w, margin):
    edges = erdos_renyi_edges(n, p, np.random.default_rng(seed))
    drift = a0 * alpha
    sums = {}
    for rule in ("fit_uniform", "fit_local"):
        a = assign_weights(n, edges, rule=rule, weight_N=w, alpha_N=alpha, drift_gain_N=drift, margin=margin)
        s = [0.0] * n
        for (i, j), aij in zip(edges, a):
            s[i] += aij
            s[j] += aij
            assert 0 < aij <= w
        assert all(2.0 * si + drift < alpha for si in s)
        sums[rule] = a
    # the local rule never gives an edge less than the uniform one
    assert all(b >= u for b, u in zip(sums["fit_local"], sums["fit_uniform"]))


# ---- attitudes ---------------------------------------------------------------------------------


def _rot(q):
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def test_uniform_so3_is_the_haar_measure():
    q = ic.uniform_so3(np.random.default_rng(11), 20000)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0) and (q[:, 0] >= 0).all()
    R = _rot(q)
    # E[R] = 0 under the Haar measure (any fixed direction is mapped uniformly onto the sphere)
    assert np.abs(R.mean(axis=0)).max() < 0.02
    # the thrust axis R e3 is uniform on S²: its z component is uniform on [-1, 1] (Archimedes)
    cz = np.cos(ic.tilt_rad(q))
    assert stats.kstest(cz, "uniform", args=(-1, 2)).pvalue > 0.01
    # rotation angle θ has density (1 - cos θ)/π on [0, π]: CDF (θ - sin θ)/π
    theta = 2 * np.arccos(np.clip(q[:, 0], -1, 1))
    assert stats.kstest(theta, lambda t: (t - np.sin(t)) / np.pi).pvalue > 0.01
    # seeded
    assert np.array_equal(q[:5], ic.uniform_so3(np.random.default_rng(11), 5))


def test_a_bad_sampler_fails_the_haar_check():
    """The same check rejects the classic mistake (uniform Euler angles)."""
    rng = np.random.default_rng(11)
    from rdv_mav.geometry import euler_to_quat

    q = np.array([euler_to_quat(*rng.uniform(-np.pi, np.pi, 3)) for _ in range(20000)])
    assert stats.kstest(np.cos(ic.tilt_rad(q)), "uniform", args=(-1, 2)).pvalue < 1e-6


def test_near_upside_down_fills_the_cap_around_world_up_uniformly():
    cap = math.radians(20.0)
    q = ic.near_upside_down(np.random.default_rng(5), 20000, cap)
    a = ic.thrust_axis_ned(q)
    ang_from_up = np.arccos(np.clip(-a[:, 2], -1, 1))
    assert ang_from_up.max() <= cap + 1e-12
    # uniform by area on the cap: cos(angle) uniform on [cos cap, 1]
    assert stats.kstest(np.cos(ang_from_up), "uniform", args=(math.cos(cap), 1 - math.cos(cap))).pvalue > 0.01
    az = np.arctan2(a[:, 1], a[:, 0])
    assert stats.kstest(az, "uniform", args=(-np.pi, 2 * np.pi)).pvalue > 0.01
    # yaw about the thrust axis is free: body x points everywhere around it
    bx = _rot(q)[:, :, 0]
    assert np.abs(bx.mean(axis=0)).max() < 0.03
    exact = ic.near_upside_down(np.random.default_rng(5), 3, 0.0)
    assert np.allclose(ic.tilt_rad(exact), np.pi)


def test_uniform_ball_and_box():
    rng = np.random.default_rng(2)
    b = ic.uniform_ball(rng, 20000, 3.0)
    r = np.linalg.norm(b, axis=1)
    assert r.max() <= 3.0 and stats.kstest((r / 3.0) ** 3, "uniform").pvalue > 0.01
    x = ic.uniform_box(rng, 1000, 2.0)
    assert np.abs(x).max() <= 2.0 and np.abs(x).max() > 1.9


# ---- from scenario files -----------------------------------------------------------------------


def _generated_raw(**ic_keys):
    raw = paper_raw()
    del raw["vehicles"], raw["bridge"]
    raw["initial_conditions"] = {"vehicles": [10, 30], "attitudes": "uniform_so3", "velocities": "uniform_ball", **ic_keys}
    raw["graph"] = {"generator": "erdos_renyi", "p": 0.3, "weight_rule": "fit_local"}
    return raw


def test_a_path_generator_gives_the_papers_graph():
    raw = paper_raw()
    raw["graph"] = {"generator": "path"}
    sc = expand_and_parse(raw, "gen")
    assert sc.weights == paper().weights
    assert sc.raw["graph"] == {"edges": [[1, 2], [2, 3], [3, 4], [4, 5]], "weights": [1.0, 1.0, 1.0, 1.0]}


def test_generated_scenarios_are_seeded_valid_and_round_trip_as_explicit_configs():
    raw = _generated_raw(upside_down_fraction=0.5)
    a = expand(raw, "gen", seed=3)
    assert a.raw == expand(raw, "gen", seed=3).raw and a.raw != expand(raw, "gen", seed=4).raw
    assert "initial_conditions" not in a.raw and "generator" not in a.raw["graph"]
    sc = expand_and_parse(raw | {"scenario": {"seed": 3}}, "gen")
    assert 10 <= sc.n <= 30 and sc.n == a.n
    assert [v.position_m for v in sc.vehicles] == [tuple(v["position_m"]) for v in a.raw["vehicles"]]
    for i in range(sc.n):  # the gain condition holds for every vehicle (parse_scenario checks it too)
        assert 2.0 * sum(sc.weights[i]) < sc.controller.alpha_w_N
    assert "upside_down" in a.attitude_kinds and "uniform_so3" in a.attitude_kinds
    # the materialised table written as TOML reads back to the same scenario
    text = dumps(sc.raw, "generated\nby a test")
    back = expand_and_parse(tomllib.loads(text), "back")
    assert back.vehicles == sc.vehicles and back.weights == sc.weights
    assert text.startswith("# generated\n# by a test\n")


def test_given_vehicles_keep_what_is_not_drawn():
    raw = paper_raw()
    raw["initial_conditions"] = {"attitudes": "uniform_so3"}
    sc = expand_and_parse(raw, "gen")
    ref = paper()
    assert [v.position_m for v in sc.vehicles] == [v.position_m for v in ref.vehicles]
    assert [v.velocity_mps for v in sc.vehicles] == [v.velocity_mps for v in ref.vehicles]
    assert [v.name for v in sc.vehicles] == [v.name for v in ref.vehicles]
    assert [v.quaternion_wxyz for v in sc.vehicles] != [v.quaternion_wxyz for v in ref.vehicles]
    assert sc.weights == ref.weights


def test_random_geometric_redraws_positions_until_connected_and_counts_the_draws():
    raw = _generated_raw(vehicles=[20, 30])
    raw["graph"] = {"generator": "random_geometric", "radius_m": 9.0, "weight_rule": "fit_uniform", "max_draws": 200}
    draws = [expand(raw, "g", seed=s).draws for s in range(6)]
    assert max(draws) > 1  # at 9 m in a 20 m cube about half the first draws are disconnected
    for s in range(6):
        g = expand(raw, "g", seed=s)
        assert is_connected(g.n, g.graph.edges)


def test_several_generator_kinds_are_drawn_per_seed():
    raw = _generated_raw()
    raw["graph"] = {"generator": ["erdos_renyi", "ring", "star"], "p": 0.3, "weight_rule": "fit_local"}
    kinds = {expand(raw, "g", seed=s).graph.kind for s in range(30)}
    assert kinds == {"erdos_renyi", "ring", "star"}


@pytest.mark.parametrize(
    "mutate, pattern",
    [
        (lambda r: r.update(graph={"generator": "complete", "weight_rule": "fixed"}),
         r"graph\.generator = 'complete': vehicle 1 has \d+ neighbours: .* violates the gain condition .*weight_rule"),
        (lambda r: r["graph"].update(p=0.001, max_draws=3),
         r"graph\.generator = 'erdos_renyi': each of 3 draws \(graph\.max_draws\) was disconnected .*raise graph\.p"),
        (lambda r: r["graph"].update(p=1.5), r"graph\.p = 1\.5: is an edge probability: must be <= 1"),
        (lambda r: r["graph"].pop("p"), r"graph\.p: required key is missing"),
        (lambda r: r["graph"].update(generator="hypercube"), r"graph\.generator = 'hypercube': expected one of 'path'"),
        (lambda r: r["graph"].update(edges=[[1, 2]]), r"graph\.edges = \[\[1, 2\]\]: give either graph\.generator or"),
        (lambda r: r["graph"].update(wieght_rule="fixed"), r"graph\.wieght_rule: unknown key \(did you mean 'graph\.weight_rule'\?\)"),
        (lambda r: r.update(graph={"generator": "ring", "p": 0.5}), r"graph\.p: unknown key"),
        (lambda r: r["initial_conditions"].update(attitude="level"), r"initial_conditions\.attitude: unknown key \(did you mean"),
        (lambda r: r["initial_conditions"].update(upside_down_fraction=2), r"upside_down_fraction = 2\.0: is a probability"),
        (lambda r: r["initial_conditions"].update(vehicles=[5, 2]), r"initial_conditions\.vehicles = \[5, 2\]: needs 2 <= min <= max"),
        (lambda r: r["initial_conditions"].update(positions="given"), r"initial_conditions\.positions = 'given': there are no \[\[vehicles\]\]"),
        (lambda r: r["initial_conditions"].pop("vehicles"), r"initial_conditions\.vehicles: required when there are no \[\[vehicles\]\]"),
        (lambda r: r.update(vehicles=paper_raw()["vehicles"]), r"give either initial_conditions\.vehicles or \[\[vehicles\]\]"),
    ],
)  # fmt: skip
def test_bad_generator_configs_are_rejected_naming_the_key(mutate, pattern):
    raw = copy.deepcopy(_generated_raw())
    mutate(raw)
    with pytest.raises(ConfigError) as e:
        expand_and_parse(raw, "gen.toml")
    msg = str(e.value)
    assert msg.startswith("gen.toml: ") and "\n" not in msg
    assert re.search(pattern, msg), msg


def test_toml_writer_round_trips_the_paper_config():
    raw = paper_raw()
    assert tomllib.loads(dumps(raw)) == raw
    with pytest.raises(ValueError, match="cannot be written"):
        dumps({"a": float("nan")})


def test_the_explicit_reader_refuses_a_generated_table_it_would_have_to_expand():
    """D80: expansion is the loader's (rdv_mav/scenarios/load.py); rdv_mav.config never imports the generators."""
    from rdv_mav.config import parse_scenario

    raw = paper_raw()
    raw["graph"] = {"generator": "path"}
    with pytest.raises(ConfigError, match=r"^gen: \[initial_conditions\] or graph\.generator: .*load_scenario"):
        parse_scenario(raw, "gen")
    assert expand_and_parse(raw, "gen").weights == parse_scenario(expand(raw, "gen").raw, "gen").weights
