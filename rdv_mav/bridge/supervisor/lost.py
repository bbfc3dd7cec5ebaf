"""The swarm's policy for a lost member (``[bridge.lost_member]``, docs/faults.md, D200-D204): its
settings (:class:`LostMemberConfig`), the bound on where a lost vehicle lands (:func:`landing_radius`),
the remaining graph's connectivity (:func:`components`) and what the bridge does when its measurement
layer declares a vehicle lost (:class:`LostPolicy`).

A vehicle whose neighbour data has been silent for ``timeout_s`` of control time (counted from this
bridge's first control tick, i.e. after the hand-over) is *lost*: its companion is taken to be dead
and its autopilot to be landing it by itself (``[bridge.companion_loss]`` is required). What a bridge
knows locally is only its own neighbour table (graph neighbours; every vehicle with ``[separation]``)
and the static graph from the config; each bridge decides alone, from what it hears, and nothing is
said about a third vehicle. ``continue``: the lost vehicle leaves the consensus (its weight is 0 from
then on) and the separation guard keeps out of the bounded ball it lands in; if the static graph
without the lost vehicles falls apart, the bridge lands (no rendezvous of the whole group is possible
any more). ``land``: the bridge lands its vehicle (the flight plan's LAND), naming the lost vehicle.

Pure logic: no I/O, no clock. The detection itself is in the measurement layer
(``rdv_mav/bridge/measurement.py``), so that ``rdv-mav replay`` re-executes it tick by tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rdv_mav.bridge.supervisor.actions import Action, event
from rdv_mav.config import ConfigError

POLICIES = ("", "continue", "land")
PX4_FAILSAFE_DELAY_S = 0.5  # COM_OF_LOSS_T + 0.37-0.47 s measured (docs/autopilot-facts.md §2.14), rounded up
ARDU_GCS_CHECK_S = 0.3  # ArduCopter checks the GCS failsafe at ~3.3 Hz (docs/faults.md, §3.24)
PX4_COM_OF_LOSS_T_DEFAULT_S = 1.0  # the PX4 default (docs/faults.md)
ARDU_GUID_TIMEOUT_DEFAULT_S = 3.0  # the ArduCopter default (docs/autopilot-facts.md §3.11)


@dataclass(frozen=True)
class LostMemberConfig:
    """``[bridge.lost_member]`` (docs/config.md, docs/faults.md)."""

    policy: str = ""  # "" (off: a silent vehicle stays a growing ball for ever), "continue" or "land"
    timeout_s: float = 1.0  # silence (control time after the hand-over) that declares a vehicle lost
    accel_mps2: float = 0.0  # the lost vehicle's acceleration while its last command acts (0: separation.turn_accel_mps2)
    brake_accel_mps2: float = 2.5  # its autopilot's braking once the failsafe flies it (ArduCopter LOIT_BRK_ACCEL)
    # filled by the bridge config from the autopilot settings (seconds after the vehicle's last sample)
    command_s: float = 1.0  # how long the dead bridge's last setpoint can still drive the vehicle
    failsafe_s: float = 1.5  # by when the autopilot's own failsafe flies (lands) it


def parse_lost_member(t: Any) -> LostMemberConfig | None:
    """``[bridge.lost_member]`` from its :class:`~rdv_mav.config.reader.Table`; None when it sets no policy."""
    d = LostMemberConfig()
    cfg = LostMemberConfig(policy=t.string("policy", d.policy, choices=POLICIES),
                           timeout_s=t.number("timeout_s", d.timeout_s, gt=0.0),
                           accel_mps2=t.number("accel_mps2", d.accel_mps2, ge=0.0),
                           brake_accel_mps2=t.number("brake_accel_mps2", d.brake_accel_mps2, gt=0.0))  # fmt: skip
    t.done()
    return cfg if cfg.policy else None


def complete(cfg: LostMemberConfig | None, *, source: str, autopilot: str, companion_loss: Any, phases: bool,
             fade_end_s: float, offboard_loss_timeout_s: float, turn_accel_mps2: float | None) -> LostMemberConfig | None:  # fmt: skip
    """The checks across keys, and the autopilot's timeline (docs/faults.md, "The bound") filled in."""
    if cfg is None:
        return None
    key = "bridge.lost_member"
    if companion_loss is None or companion_loss.action != "land":
        raise ConfigError(f"{source}: {key}.policy = {cfg.policy!r} needs [bridge.companion_loss] action = \"land\": "
                          "a lost vehicle is taken to be landing where it is, which only the autopilot's landing "
                          "failsafe makes true (\"rtl\" flies it home, through the group)")  # fmt: skip
    if cfg.policy == "land" and not phases:
        raise ConfigError(f"{source}: {key}.policy = \"land\" needs bridge.phases.enabled = true (the group's landing "
                          "is a flight phase); without phases use policy = \"continue\"")  # fmt: skip
    if cfg.timeout_s < fade_end_s:
        raise ConfigError(f"{source}: {key}.timeout_s = {cfg.timeout_s:g}: must be >= bridge.fade_end_s = "
                          f"{fade_end_s:g} (a vehicle is declared lost only once it has faded out of the consensus)")  # fmt: skip
    if autopilot == "px4":
        command = offboard_loss_timeout_s or PX4_COM_OF_LOSS_T_DEFAULT_S
        failsafe = command + PX4_FAILSAFE_DELAY_S
        command = failsafe  # until the failsafe, PX4 may still hold the last setpoint (not known otherwise)
    else:
        failsafe = companion_loss.timeout_s + ARDU_GCS_CHECK_S  # from the last heartbeat, which precedes the last sample
        command = min(offboard_loss_timeout_s or ARDU_GUID_TIMEOUT_DEFAULT_S, failsafe)  # GUID_TIMEOUT: then level
    accel = cfg.accel_mps2 or (turn_accel_mps2 if turn_accel_mps2 is not None else 0.0)
    return LostMemberConfig(cfg.policy, cfg.timeout_s, accel, cfg.brake_accel_mps2, command, failsafe)


def landing_radius(speed_mps: float, cfg: LostMemberConfig) -> float:
    """How far (m) from its last reported position a lost vehicle can get before it stops, having
    reported ``speed_mps``: accelerating at ``accel_mps2`` while its last command acts (``command_s``),
    then coasting level (ArduCopter after GUID_TIMEOUT: no horizontal thrust) until the failsafe
    (``failsafe_s``), then braking at ``brake_accel_mps2`` into the autopilot's landing, which holds its
    horizontal position (docs/faults.md, "A lost member")."""
    a, tc, tf = cfg.accel_mps2, cfg.command_s, cfg.failsafe_s
    v1 = speed_mps + a * tc
    return speed_mps * tc + 0.5 * a * tc * tc + v1 * max(tf - tc, 0.0) + v1 * v1 / (2.0 * cfg.brake_accel_mps2)


def components(n: int, edges: list[tuple[int, int]], gone: set[int]) -> list[list[int]]:
    """The connected components (1-based vehicle ids, sorted) of the static graph without ``gone``."""
    alive = [v for v in range(1, n + 1) if v not in gone]
    adj: dict[int, set[int]] = {v: set() for v in alive}
    for i, j in edges:
        if i in adj and j in adj:
            adj[i].add(j)
            adj[j].add(i)
    seen: set[int] = set()
    out = []
    for v in alive:
        if v in seen:
            continue
        comp, stack = [], [v]
        seen.add(v)
        while stack:
            u = stack.pop()
            comp.append(u)
            for w in adj[u] - seen:
                seen.add(w)
                stack.append(w)
        out.append(sorted(comp))
    return out


@dataclass
class LostPolicy:
    """What the bridge does with the measurement layer's declarations (``(kind, vehicle, t_us, text)``:
    ``lost`` or ``rejoined``). Owns the record the summary reports; returns Actions."""

    cfg: LostMemberConfig
    vid: int
    n: int
    edges: list[tuple[int, int]]
    lost: dict[int, dict] = field(default_factory=dict)  # vehicle -> its record (t_s, silence, radius, rejoined)
    landing: str | None = None  # why this bridge landed for a lost member (None: it did not)

    def declared(self, items: list[tuple[str, int, int, str]], flight: Any) -> list[Action]:
        """The new declarations; ``flight``: the flight plan (None without bridge.phases)."""
        out: list[Action] = []
        for kind, j, t_us, text in items:
            t_s = t_us / 1e6
            if flight is not None:
                flight.record(t_s, text)
            out.append(event(text))
            if kind == "rejoined":
                self.lost.get(j, {}).setdefault("rejoined_t_s", []).append(t_s)
                continue
            self.lost[j] = {"t_s": t_s, "why": text}
            gone = {k for k, r in self.lost.items() if len(r.get("rejoined_t_s", [])) == 0}
            parts = components(self.n, self.edges, gone)
            why = None
            if self.cfg.policy == "land":
                why = f"{text}: the group lands"
            elif len(parts) > 1:
                why = f"{text}; the graph without {sorted(gone)} falls apart into {parts}: no rendezvous of the group, landing"
            if why is not None:
                if flight is not None:
                    acts = flight.lost_member(t_s, why)
                    if acts and self.landing is None:
                        self.landing = why
                    out.extend(acts)
                else:
                    out.append(event(f"warning: {why} (no bridge.phases: this bridge cannot land, it continues)"))
        return out

    def report(self) -> dict:
        return {"policy": self.cfg.policy, "timeout_s": self.cfg.timeout_s, "landing_radius_model": {
                "accel_mps2": self.cfg.accel_mps2, "brake_accel_mps2": self.cfg.brake_accel_mps2,
                "command_s": self.cfg.command_s, "failsafe_s": self.cfg.failsafe_s},
                "lost": {str(j): r for j, r in sorted(self.lost.items())}, "landed_for": self.landing,
                "graph_components": components(self.n, self.edges, {k for k, r in self.lost.items()
                                                                     if not r.get("rejoined_t_s")})}  # fmt: skip


def finite_speed(v: tuple[float, float, float]) -> float:
    s = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return s if math.isfinite(s) else 0.0
