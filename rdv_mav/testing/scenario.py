"""The scenario a kit test flies: a built-in one from a few keyword arguments, or the user's TOML.

Owns the built-in table (PX4 SIH's 1 kg quadrotor of ``configs/small_quad.toml``, which a wheel does
not ship, so it is written out here), the keyword arguments that shape it, the ports the kit
assigns (``sitl.bind_port_base``, ``sitl.offboard_port_base``; no ground-station output, no TCP
listener), and writing a scenario back as TOML for processes that read one (rdv-mav bridges).
Nothing here opens a socket.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rdv_mav.config.scenario import Scenario, apply_overrides, read_toml_file
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.scenarios import toml_out
from rdv_mav.scenarios.load import expand_and_parse
from sim.config import SitlConfig, parse_sitl

PERSONALITIES = ("px4", "ardupilot")
SPACING_M = 8.0  # built-in vehicles start on a line this far apart (east), 15 m up, level, at rest

_BASE: dict[str, Any] = {
    "scenario": {"name": "rdv-mav-testing", "seed": 1},
    "world": {"gravity_mps2": 9.80665},
    "vehicle": {"mass_kg": 1.0, "inertia_kgm2": [0.025, 0.025, 0.030], "max_thrust_N": 19.6133},  # PX4 SIH (SIH_MASS, SIH_I*)
    "controller": {  # the bridge's law; a kit test with its own client never runs it
        "b": 1.1, "alpha_w_N": 9.80665, "k_q_Nm": 2.0, "K_omega_Nms": [0.5, 0.5, 0.5], "output_mode": "rate",
        "rate_gain_per_s": 4.0, "control_rate_hz": 250.0,  # the kit's tick: 4 ms of simulated time
    },
    "disturbances": {"enabled": False},
    "sitl": {
        "autopilot": "px4", "hover_thrust_param": 0.5, "ekf_position_ready_s": 0.0, "motor_time_constant_s": 0.05,
        "max_torque_Nm": 2.0, "gcs_port": 0, "tcp_port_base": -1,
        "thrust": {"hover_true": 0.4845},  # PX4's own hover estimate in SIH, not the advertised 0.5 (D44)
        # lockstep bridges reach their neighbours through the SITL's radio (as ``rdv-mav swarm --clock lockstep``)
        "radio": {"relay_msgids": [mavlink.MAVLINK_MSG_ID_RDV_NEIGHBOUR_STATE, mavlink.MAVLINK_MSG_ID_RDV_PHASE]},
    },
}  # fmt: skip


@dataclass(frozen=True)
class Built:
    """A validated scenario and its SITL config, on the ports the kit chose."""

    scenario: Scenario
    sitl: SitlConfig
    raw: dict[str, Any]  # the table that was validated (ports included): what a bridge reads


def builtin_table(vehicles: int) -> dict[str, Any]:
    """The built-in scenario for ``vehicles`` vehicles (complete graph)."""
    if isinstance(vehicles, bool) or not isinstance(vehicles, int) or not 1 <= vehicles <= 32:
        raise ValueError(f"vehicles = {vehicles!r}: expected an integer 1..32")
    raw = copy.deepcopy(_BASE)
    raw["vehicles"] = [
        {"name": f"uav{i + 1}", "position_m": [0.0, SPACING_M * i, -15.0], "velocity_mps": [0.0, 0.0, 0.0],
         "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0], "omega_radps": [0.0, 0.0, 0.0]}
        for i in range(vehicles)
    ]  # fmt: skip
    edges = [[i + 1, j + 1] for i in range(vehicles) for j in range(i + 1, vehicles)]
    raw["graph"] = {"edges": edges, "weights": [1.0] * len(edges)}
    raw["bridge"] = {"peer_hosts": ["127.0.0.1"] * vehicles}
    return raw


def build(*, personality: str | None, vehicles: int | None, scenario: str | Path | None, sets: list[str],
          seed: int | None, bind_port_base: int, offboard_port_base: int) -> Built:  # fmt: skip
    """The scenario of a kit run: ``scenario`` (a TOML path) or the built-in table for ``vehicles``
    (default 1), then ``personality``, the kit's ports, then ``sets`` (``"key.path=value"``, as
    ``--set``) last, so a user's override always wins."""
    if personality is not None and personality not in PERSONALITIES:
        raise ValueError(f"personality = {personality!r}: expected one of {', '.join(PERSONALITIES)}")
    if scenario is not None:
        origin = str(scenario)
        raw = read_toml_file(Path(scenario))
        if vehicles is not None and len(raw.get("vehicles", [])) != vehicles:
            raise ValueError(f"vehicles = {vehicles} but {origin} has {len(raw.get('vehicles', []))}: pass one or the other")
    else:
        origin = "<rdv_mav.testing built-in scenario>"
        n = 1 if vehicles is None else vehicles
        raw = builtin_table(max(2, n))  # the scenario reader wants a graph of >= 2 (rendezvous): cut to 1 below
    kit_sets = [f"sitl.bind_port_base={bind_port_base}", f"sitl.offboard_port_base={offboard_port_base}",
                "sitl.gcs_port=0", "sitl.tcp_port_base=-1"]  # fmt: skip
    if personality is not None:
        kit_sets.append(f'sitl.autopilot="{personality}"')
    if seed is not None:
        kit_sets.append(f"scenario.seed={int(seed)}")
    raw, keys = apply_overrides(raw, kit_sets + list(sets))
    sc = expand_and_parse(raw, origin, keys)
    if scenario is None and vehicles in (None, 1):
        sc = dataclasses.replace(sc, vehicles=sc.vehicles[:1], weights=((0.0,),))  # one vehicle, no neighbours
        raw = {**raw, "vehicles": raw["vehicles"][:1]}
    return Built(sc, parse_sitl(sc), raw)


def to_toml(raw: dict[str, Any]) -> str:
    """A scenario table as TOML text (rdv_mav/scenarios/toml_out.py, the project's one writer)."""
    return toml_out.dumps(raw)
