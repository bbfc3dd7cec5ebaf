"""Generated scenarios: ``[initial_conditions]`` and ``[graph] generator = ...`` expanded into the
explicit ``[[vehicles]]`` and ``graph.edges``/``graph.weights`` every component reads.

:func:`expand` is pure: the same raw table and seed give the same scenario, so a run is
reproducible from the config alone, and the materialised table (``Generated.raw``) can be
written back as an explicit config (rdv_mav/scenarios/toml_out.py) that no longer depends on the
generators. Keys are documented in docs/config.md ("Generated scenarios").
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.limits import MAX_VEHICLES  # the MAVLink limit is checked where MAVLink is used
from rdv_mav.config.reader import Table
from rdv_mav.scenarios import initial_conditions as ic
from rdv_mav.scenarios.graphs import GRAPH_KINDS, WEIGHT_RULES, Graph, GraphError, make_graph, weighted_graph

POSITION_MODES = ("given", "uniform_box", "uniform_ball")
VELOCITY_MODES = ("given", "zero", "uniform_ball")
ATTITUDE_MODES = ("given", "level", "uniform_so3")
RATE_MODES = ("given", "zero", "uniform_ball")

# Tags that keep the initial-condition and graph random streams apart for the same seed.
_TAG_IC = 0x1C
_TAG_GRAPH = 0x6A
_TAG_KIND = 0x4B


@dataclass(frozen=True)
class Generated:
    """A materialised scenario table and what the generators drew."""

    raw: dict[str, Any]
    n: int
    graph: Graph | None  # None: the graph was given explicitly
    draws: int  # draws needed for a connected graph (1 = first)
    attitude_kinds: tuple[str, ...]  # per vehicle: "given", "level", "uniform_so3", "upside_down"
    seed: int


@dataclass(frozen=True)
class _ICSpec:
    seed: int
    count: tuple[int, int] | None  # inclusive range; None: the given [[vehicles]]
    positions: str
    position_scale_m: float
    velocities: str
    speed_max_mps: float
    attitudes: str
    upside_down_fraction: float
    upside_down_max_rad: float
    body_rates: str
    rate_max_radps: float


def _ic_spec(t: Table, given: bool, default_seed: int) -> _ICSpec:
    seed = t.integer("seed", default_seed, ge=0)
    count: tuple[int, int] | None = None
    if t.has("vehicles"):
        if given:
            raise t.fail("vehicles", t.raw("vehicles"), "give either initial_conditions.vehicles or [[vehicles]] tables, not both")
        v = t.raw("vehicles")
        if isinstance(v, int) and not isinstance(v, bool):
            count = (v, v)
        elif isinstance(v, list) and len(v) == 2 and all(isinstance(c, int) and not isinstance(c, bool) for c in v):
            count = (v[0], v[1])
        else:
            raise t.fail("vehicles", v, "expected a vehicle count or [min, max] (drawn uniformly, inclusive)")
        if not 2 <= count[0] <= count[1]:
            raise t.fail("vehicles", v, "needs 2 <= min <= max")
        if count[1] > MAX_VEHICLES:
            raise t.fail("vehicles", v, f"at most {MAX_VEHICLES} vehicles in-process (sitl, bridge and swarm: 255)")
    elif not given:
        raise ConfigError(f"{t.origin}: initial_conditions.vehicles: required when there are no [[vehicles]] tables")
    dflt = "given" if given else None
    spec = _ICSpec(
        seed=seed,
        count=count,
        positions=t.string("positions", dflt or "uniform_box", choices=POSITION_MODES),
        position_scale_m=t.number("position_scale_m", 10.0, gt=0.0, lt=1e7),  # < 10,000 km: 1e308 overflowed the draw (D70)
        velocities=t.string("velocities", dflt or "zero", choices=VELOCITY_MODES),
        speed_max_mps=t.number("speed_max_mps", 1.0, ge=0.0),
        attitudes=t.string("attitudes", dflt or "level", choices=ATTITUDE_MODES),
        upside_down_fraction=t.number("upside_down_fraction", 0.0, ge=0.0),
        upside_down_max_rad=math.radians(t.number("upside_down_max_deg", 20.0, ge=0.0)),
        body_rates=t.string("body_rates", dflt or "zero", choices=RATE_MODES),
        rate_max_radps=t.number("rate_max_radps", 1.0, ge=0.0),
    )
    if spec.upside_down_fraction > 1.0:
        raise t.fail("upside_down_fraction", spec.upside_down_fraction, "is a probability per vehicle: must be <= 1")
    if spec.upside_down_max_rad > math.pi:
        raise t.fail("upside_down_max_deg", math.degrees(spec.upside_down_max_rad), "must be <= 180")
    if not given:
        for key in ("positions", "velocities", "attitudes", "body_rates"):
            if getattr(spec, key) == "given":
                raise t.fail(key, "given", "there are no [[vehicles]] tables to take it from")
    t.done()
    return spec


def _given_vectors(origin: str, vehicles: list[Any], key: str, n: int, default: tuple[float, ...] | None) -> np.ndarray:
    out = []
    for k, v in enumerate(vehicles):
        t = Table(v, f"vehicles.{k + 1}", origin)
        out.append(t.vector(key, n, default) if default is not None else t.vector(key, n))
    return np.asarray(out, dtype=float)


def _draw_vehicles(spec: _ICSpec, given: list[Any], origin: str, draw: int) -> tuple[list[dict[str, Any]], tuple[str, ...]]:
    ss = np.random.SeedSequence([spec.seed, _TAG_IC, draw])
    r_n, r_x, r_v, r_q, r_u, r_w = (np.random.default_rng(s) for s in ss.spawn(6))
    if spec.count is None:
        n = len(given)
    else:
        n = int(r_n.integers(spec.count[0], spec.count[1] + 1))
    x = (
        _given_vectors(origin, given, "position_m", 3, None)
        if spec.positions == "given"
        else ic.uniform_box(r_x, n, spec.position_scale_m)
        if spec.positions == "uniform_box"
        else ic.uniform_ball(r_x, n, spec.position_scale_m)
    )
    v = (
        _given_vectors(origin, given, "velocity_mps", 3, (0.0, 0.0, 0.0))
        if spec.velocities == "given"
        else np.zeros((n, 3))
        if spec.velocities == "zero"
        else ic.uniform_ball(r_v, n, spec.speed_max_mps)
    )
    kinds: list[str]
    if spec.attitudes == "given":
        q = _given_vectors(origin, given, "quaternion_wxyz", 4, None)
        nq = np.linalg.norm(q, axis=1)
        if not np.all(nq > 1e-9):
            raise ConfigError(f"{origin}: vehicles.{int(np.argmin(nq)) + 1}.quaternion_wxyz: must be a non-zero quaternion")
        q = q / nq[:, None]
        kinds = ["given"] * n
    elif spec.attitudes == "level":
        q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        kinds = ["level"] * n
    else:
        q = ic.uniform_so3(r_q, n)
        kinds = ["uniform_so3"] * n
    flip = r_u.random(n) < spec.upside_down_fraction
    q_flip = ic.near_upside_down(r_u, n, spec.upside_down_max_rad)
    q = np.where(flip[:, None], q_flip, q)
    kinds = ["upside_down" if f else k for f, k in zip(flip, kinds)]
    w = (
        _given_vectors(origin, given, "omega_radps", 3, (0.0, 0.0, 0.0))
        if spec.body_rates == "given"
        else np.zeros((n, 3))
        if spec.body_rates == "zero"
        else ic.uniform_ball(r_w, n, spec.rate_max_radps)
    )
    out = []
    for k in range(n):
        base = dict(given[k]) if k < len(given) and isinstance(given[k], dict) else {"name": f"uav{k + 1}"}
        base.update(
            position_m=[float(c) for c in x[k]],
            velocity_mps=[float(c) for c in v[k]],
            quaternion_wxyz=[float(c) for c in q[k]],
            omega_radps=[float(c) for c in w[k]],
        )
        out.append(base)
    return out, tuple(kinds)


def _generator_choices(gt: Table) -> list[str]:
    v = gt.raw("generator")
    kinds = v if isinstance(v, list) else [v]
    if not kinds or not all(isinstance(k, str) and k in GRAPH_KINDS for k in kinds):
        raise gt.fail("generator", v, f"expected one of {', '.join(repr(k) for k in GRAPH_KINDS)}, or an array of them "
                      "(one drawn per seed)")  # fmt: skip
    if len(set(kinds)) != len(kinds):
        raise gt.fail("generator", v, "lists a kind twice")
    return list(kinds)


def _controller_gains(raw: dict[str, Any], origin: str) -> tuple[float, float]:
    """``(‖α w‖, a_0)`` from the raw controller table (validated fully later by parse_scenario)."""
    ct = Table(raw.get("controller", {}), "controller", origin)
    alpha = ct.number("alpha_w_N", gt=0.0)
    dr = ct.table("drift_removal")
    a0 = dr.number("gain_N", 1.0, gt=0.0) if dr.boolean("enabled", False) else 0.0
    return alpha, a0


def expand(raw: dict[str, Any], origin: str = "<config>", overridden: set[str] | None = None, *, seed: int | None = None) -> Generated:
    """Materialise ``[initial_conditions]`` and ``graph.generator`` (when present) into explicit tables.

    Args:
        raw: the scenario table as read from TOML (not modified).
        seed: overrides ``initial_conditions.seed`` and ``graph.seed`` (Monte Carlo trials);
            both default to ``scenario.seed``.

    Raises:
        ConfigError: one line naming the key and the fix (unknown key, disconnected graph after
            ``graph.max_draws`` draws, gain condition violated under ``weight_rule = "fixed"``).
    """
    out = copy.deepcopy(raw)
    top = Table(out, "", origin, overridden)
    sc_seed = Table(out.get("scenario", {}), "scenario", origin, overridden).integer("seed", 0, ge=0)
    default_seed = sc_seed if seed is None else int(seed)
    given = out.get("vehicles", [])
    if not isinstance(given, list) or not all(isinstance(v, dict) for v in given):
        raise top.fail("vehicles", given, "expected an array of tables ([[vehicles]])")
    spec = None
    if "initial_conditions" in out:
        spec = _ic_spec(top.table("initial_conditions"), bool(given), default_seed)
        if seed is not None:
            spec = _ICSpec(**{**spec.__dict__, "seed": int(seed)})
    gt = top.table("graph")
    kind: str | None = None
    if gt.has("generator"):
        choices = _generator_choices(gt)
        g_seed = gt.integer("seed", default_seed, ge=0) if seed is None else int(seed)
        # one of several kinds: drawn per seed from its own stream, so adding draws elsewhere does not change it
        pick = np.random.default_rng(np.random.SeedSequence([g_seed, _TAG_GRAPH, _TAG_KIND]))
        kind = choices[int(pick.integers(len(choices)))] if len(choices) > 1 else choices[0]
    if kind is not None:
        for k in ("edges", "weights", "adjacency"):
            if gt.has(k):
                raise gt.fail(k, gt.raw(k), "give either graph.generator or an explicit graph, not both")
        if seed is not None and gt.has("seed"):
            gt.raw("seed")
        # parameters of every listed kind are read (and checked), whichever kind this draw is
        p = gt.number("p", gt=0.0) if "erdos_renyi" in choices else None
        radius = gt.number("radius_m", gt=0.0) if "random_geometric" in choices else None
        rows = gt.integer("rows", ge=1) if ("grid" in choices and gt.has("rows")) else None
        if p is not None and p > 1.0:
            raise gt.fail("p", p, "is an edge probability: must be <= 1")
        weight_N = gt.number("weight_N", 1.0, gt=0.0)
        rule = gt.string("weight_rule", "fixed", choices=WEIGHT_RULES)
        margin = gt.number("gain_margin", 0.9, gt=0.0, lt=1.0)
        max_draws = gt.integer("max_draws", 100, ge=1)
        gt.done()
        alpha, a0 = _controller_gains(out, origin)
    else:
        gt = None  # type: ignore[assignment]

    positions_random = spec is not None and spec.positions != "given"
    redraw_ic = kind == "random_geometric" and positions_random
    randomised_graph = kind == "erdos_renyi" or redraw_ic
    attempts = max_draws if (kind is not None and randomised_graph) else 1
    vehicles: list[dict[str, Any]] = given
    kinds = tuple("given" for _ in given)
    graph: Graph | None = None
    last: GraphError | None = None
    for draw in range(attempts):
        if spec is not None and (draw == 0 or redraw_ic):
            vehicles, kinds = _draw_vehicles(spec, given, origin, draw)
        if kind is None:
            break
        n = len(vehicles)
        pos = np.asarray([Table(v, f"vehicles.{k + 1}", origin).vector("position_m") for k, v in enumerate(vehicles)])
        rng = np.random.default_rng(np.random.SeedSequence([g_seed, _TAG_GRAPH, draw]))
        try:
            edges = make_graph(kind, n, rng=rng, positions_m=pos, p=p, radius_m=radius, rows=rows)
            graph = weighted_graph(kind, n, edges, rule=rule, weight_N=weight_N, alpha_N=alpha, drift_gain_N=a0, margin=margin)
            break
        except GraphError as e:
            if "not connected" not in str(e):
                raise ConfigError(f"{origin}: graph.generator = {kind!r}: {e}") from None
            last = e
    else:
        how = "a draw" if attempts == 1 else f"each of {attempts} draws (graph.max_draws)"
        fix = {
            "erdos_renyi": "raise graph.p (G(n, p) is connected w.h.p. above ln(n)/n)",
            "random_geometric": "raise graph.radius_m or lower initial_conditions.position_scale_m",
        }.get(kind or "", "change the graph")
        raise ConfigError(f"{origin}: graph.generator = {kind!r}: {how} was disconnected ({last}); {fix}")

    if spec is not None:
        out.pop("initial_conditions", None)
        out["vehicles"] = vehicles
    if graph is not None:
        out["graph"] = {
            "edges": [[i + 1, j + 1] for i, j in graph.edges],
            "weights": [float(a) for a in graph.weights],
        }
    return Generated(out, len(vehicles), graph, (draw + 1) if kind is not None else 1, kinds, default_seed)
