"""The tick's parts for one vehicle, built from the scenario and ``[bridge]`` (:func:`build_tick`): the
measurement layer, the controller and its anchor, the thrust map, the guard's statistics, the control
tick that joins them, and the tick's timing records.

Owns nothing after start-up (the parts own their state); no I/O.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from rdv_mav.bridge.config import BridgeConfig
from rdv_mav.bridge.guard import GuardStats
from rdv_mav.bridge.measurement import BridgeMeasurement, NeighbourLimits, SafetyModel
from rdv_mav.bridge.tick.control import ControlTick
from rdv_mav.bridge.tick.control_time import ControlClock
from rdv_mav.bridge.tick.record import TickStats
from rdv_mav.bridge.tick.thrust import ThrustMap
from rdv_mav.config import ConfigError
from rdv_mav.config.controller import build_anchor, build_controller
from rdv_mav.config.scenario import Scenario


class TickParts(NamedTuple):
    nbr_ids: list[int]  # the vehicles whose states this bridge takes in (see build_tick)
    ctrl: Any  # the rendezvous controller (rdv_mav.config.controller.build_controller)
    anchor: Any  # the ABSOLUTE group anchor (controller.anchor), or None
    meas: BridgeMeasurement
    thrust: ThrustMap
    gstats: GuardStats
    control: ControlTick
    stats: TickStats  # the tick's timing samples and count (tick/record.py)
    control_clock: ControlClock  # time_in_offboard_s: our own control time


def build_tick(sc: Scenario, cfg: BridgeConfig, index: int, counters: dict[str, int], *, lockstep: bool) -> TickParts:
    """Vehicle ``index`` (0-based)'s tick; ``counters``: the bridge's shared counts (non-finite outputs)."""
    vid = index + 1
    ctrl = build_controller(sc, index)
    _guard_speed_envelope(sc, cfg, ctrl)
    anchor = build_anchor(sc, index)
    # graph neighbours, or every vehicle with the separation guard (safety data all-to-all; the
    # consensus still weighs only its graph neighbours: docs/separation.md)
    nbr_ids = [j + 1 for j in sc.link_neighbours(index)]
    sep = sc.separation
    meas = BridgeMeasurement(
        vid, nbr_ids, mass_kg=sc.vehicle.mass_kg, gravity_mps2=sc.gravity_mps2,
        fade_start_s=cfg.fade_start_s, fade_end_s=cfg.fade_end_s, max_extrapolation_s=cfg.max_extrapolation_s,
        with_own_velocity=sc.controller.drift_removal,
        limits=NeighbourLimits.from_config(cfg, sc.controller.control_rate_hz),
        safety=None if sep is None else SafetyModel(sep.max_speed_mps, sep.max_accel_mps2, sep.stale_after_s),
        heading=sc.formation, lost=cfg.lost_member,
    )  # fmt: skip
    thrust = ThrustMap(sc.vehicle.mass_kg, sc.gravity_mps2, sc.vehicle.max_thrust_N, max_rate_radps=cfg.max_rate_radps,
                       thrust_min=cfg.thrust_min, thrust_max=cfg.thrust_max, max_torque_Nm=cfg.max_torque_Nm,
                       estimate=cfg.hover_estimate)  # fmt: skip
    gstats = GuardStats.for_scenario(sc, vid)
    control = ControlTick(meas, ctrl, anchor, thrust, gstats, torque_mode=sc.controller.output_mode == "torque",
                          counters=counters)  # fmt: skip
    return TickParts(nbr_ids, ctrl, anchor, meas, thrust, gstats, control, TickStats(lockstep),
                     ControlClock(1000.0 * sc.controller.period_s))  # fmt: skip


def _guard_speed_envelope(sc: Scenario, cfg: BridgeConfig, ctrl: Any) -> None:
    """With the separation guard and the bridge's geofence both on, the guard keeps the own speed
    below the fence's maximum less ``separation.speed_margin_mps`` (D145), so that its avoidance
    never trips the fence's speed check."""
    sep, fence = sc.separation, cfg.geofence
    if sep is None or ctrl.separation is None or fence is None or not fence.enabled:
        return
    limit = fence.max_speed_mps - sep.speed_margin_mps
    if not limit > 0.0:
        raise ConfigError(f"{sc.source}: separation.speed_margin_mps: {sep.speed_margin_mps:g} must be below "
                          f"bridge.geofence.max_speed_mps = {fence.max_speed_mps:g} (the guard's speed envelope)")  # fmt: skip
    ctrl.separation = ctrl.separation._replace(speed_limit_mps=limit)
