"""The autopilot watch (:class:`AutopilotWatch`): what our own autopilot's messages mean for the bridge.

Takes each message the inbox hands up as ``ApMessage`` (HEARTBEAT, COMMAND_ACK, STATUSTEXT, TIMESYNC,
GPS_GLOBAL_ORIGIN, PARAM_VALUE, HIGHRES_IMU and the plans' FACT_TYPES) plus heartbeats of other
autopilots on our port, and returns :class:`~rdv_mav.bridge.supervisor.actions.Action` s: commands,
parameter writes and reads, TIMESYNC answers, events and log lines. It never sends anything itself
(the daemon hands the actions to the outbox) and decides no phase: heartbeats and refusals go to
the entry plan, which decides.

Owns: the facts the plans read (:class:`~rdv_mav.bridge.supervisor.facts.Facts`), whether the
autopilot announced its power-off, and the count of foreign autopilots' heartbeats. Feeds (as their
single writer): the parameter sync, the STATUSTEXT log (``AutopilotVoice``), the frame origin, the
TIMESYNC estimate, the advertised and IMU-estimated hover thrust. Must not touch the sockets, the
tick, or the flight plan's timeline.
"""

from __future__ import annotations

from typing import Any

from rdv_mav.bridge.autopilot.base import AutopilotAdapter, Command
from rdv_mav.bridge.autopilot.origin import FrameOrigin
from rdv_mav.bridge.autopilot.params import ParamSet, ParamSync
from rdv_mav.bridge.geofence import GeofenceMonitor
from rdv_mav.bridge.link.clock import BridgeClock
from rdv_mav.bridge.links import CommandAcks
from rdv_mav.bridge.measurement import BridgeMeasurement
from rdv_mav.bridge.statustext import AutopilotVoice, Refusal
from rdv_mav.bridge.supervisor.actions import Action, Do, event, note
from rdv_mav.bridge.supervisor.agreement import FlightPhase
from rdv_mav.bridge.supervisor.entry import EntryPlan, Phase
from rdv_mav.bridge.supervisor.facts import Facts
from rdv_mav.bridge.supervisor.flight import FlightPlan
from rdv_mav.bridge.tick.thrust import ThrustMap
from rdv_mav.bridge.timesync import TimeSync

CMD_REQUEST_MESSAGE, MSG_GPS_GLOBAL_ORIGIN = 512, 49
AUTOPILOT_NAMES = {12: "PX4", 3: "ArduPilot"}  # HEARTBEAT.autopilot (MAV_AUTOPILOT)
REQUEST_ORIGIN = Command(CMD_REQUEST_MESSAGE, (float(MSG_GPS_GLOBAL_ORIGIN),))


class AutopilotWatch:
    """One vehicle's autopilot, as its messages tell it (:meth:`message`; the daemon carries out what it returns)."""

    def __init__(self, ap: AutopilotAdapter, sysid: int, vid: int, *, acks: CommandAcks, entry: EntryPlan,
                 facts: Facts, voice: AutopilotVoice, params: ParamSync, thrust: ThrustMap, origin: FrameOrigin,
                 timesync: TimeSync, fence: GeofenceMonitor | None, clock: BridgeClock, meas: BridgeMeasurement,
                 counters: dict[str, int]) -> None:  # fmt: skip
        self.ap, self.sysid, self.vid = ap, sysid, vid
        self.acks, self.entry, self.facts, self.voice = acks, entry, facts, voice
        self.params, self.thrust, self.origin, self.timesync, self.fence = params, thrust, origin, timesync, fence
        self.clock, self.meas, self.counters = clock, meas, counters
        self.powered_off = False  # it sent MAV_STATE_POWEROFF: no ticks until it is back
        self.foreign_sysids: dict[int, int] = {}  # heartbeats from other autopilots on our port: sysid -> count
        self.flight: FlightPlan | None = None  # bridge.phases: the flight plan, which may wait on an ACK too

    def message(self, name: str, m: Any, now: float) -> list[Action]:
        """One message from our own autopilot (link/inbox.py AP_MESSAGES, FACT_TYPES) at monotonic ``now`` (s)."""
        if name == "HEARTBEAT":
            return self.heartbeat(m, now)
        if name == "COMMAND_ACK":
            return self.ack(m.command, m.result, m.target_system, m.target_component, now)
        if name == "STATUSTEXT":
            return self.statustext(m.text, m.severity, self.clock.ap_time_ms, now)
        if name == "TIMESYNC":
            now_ns = self.clock.timesync_ns()
            if m.tc1 == 0:  # the autopilot asks (PX4 does, at 10 Hz): answer with our time
                return [Action(Do.TIMESYNC, timesync=(now_ns, m.ts1))]
            self.timesync.reply(m.tc1, m.ts1, now_ns)
            return []
        if name == "GPS_GLOBAL_ORIGIN":
            # division, not * 1e-7: correctly rounded, so a datum given to 7 decimals comes back exactly
            return self.origin_heard(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
        if name == "PARAM_VALUE":
            return self.param_value(m.param_id, m.param_type, m.param_value)
        if name == "HIGHRES_IMU":
            own = self.meas.own
            self.thrust.imu(m.time_usec * 1e-6, (m.xacc, m.yacc, m.zacc), own.q, own.velocity_mps)
            return []
        self.facts.heard(name, m)  # FACT_TYPES (bridge.phases)
        return []

    # --- heartbeats ----------------------------------------------------------------------------
    def heartbeat(self, m: Any, now: float) -> list[Action]:
        """Our autopilot's HEARTBEAT: the facts first, then what the entry plan makes of it."""
        hb = self.ap.heartbeat(m.custom_mode, m.base_mode, m.system_status)
        if hb.powered_off:
            if not self.powered_off:
                self.powered_off = True
                return [event("the autopilot announced its power-off: control loop stopped")]
            return []
        self.powered_off = False
        f = self.facts
        f.custom_mode, f.in_control_mode, f.system_status = hb.custom_mode, hb.in_control_mode, hb.system_status
        f.mode_name = self.ap.mode_name(hb.custom_mode)
        if not (hb.armed is False and self.entry.arm_grace(now)):
            f.armed = hb.armed
        out: list[Action] = []
        if self.entry.phase == Phase.WAIT_HEARTBEAT:
            out += [note(f"autopilot sysid {self.sysid} found ({AUTOPILOT_NAMES.get(m.autopilot, m.autopilot)})"),
                    Action(Do.FOUND)]  # fmt: skip
        # the plan reads no phase CONFIGURE sets (FOUND enters it): deciding before FOUND is carried out is the same
        return out + self.entry.heartbeat(hb, now, self.fence is not None and self.fence.breached)

    def foreign_heartbeat(self, src: int) -> list[Action]:
        """An autopilot with another system id talks to our port: say exactly what to change."""
        n = self.foreign_sysids.get(src, 0)
        self.foreign_sysids[src] = n + 1
        if n == 0 and self.entry.phase == Phase.WAIT_HEARTBEAT:
            return [note(f"an autopilot with system id {src} is on this port, but vehicle {self.vid} is configured as "
                         f"system id {self.sysid}: {self.ap.sysid_advice(self.sysid, src)}")]  # fmt: skip
        return []

    def silence(self, host_port: str) -> str:
        """The line for a heartbeat that does not come, naming the system id that talks instead, if any."""
        other = ""
        if self.foreign_sysids:
            seen = max(self.foreign_sysids, key=self.foreign_sysids.__getitem__)
            other = f"; heartbeats from system id {seen} arrive instead: {self.ap.sysid_advice(self.sysid, seen)}"
        return f"no heartbeat from sysid {self.sysid} on {host_port} yet{other}"

    # --- commands and their refusals ------------------------------------------------------------
    def ack(self, cmd: int, result: int, target_system: int, target_component: int, now: float) -> list[Action]:
        """COMMAND_ACK from our autopilot: ours only if addressed to us (a ground station's is not)."""
        ours = self.acks.offer(cmd, result, target_system, target_component)
        self.counters["acks_not_for_us"], self.counters["acks_unsolicited"] = self.acks.not_for_us, self.acks.unsolicited
        if not ours:
            return []
        fl = self.flight
        if fl is not None:
            fl.on_ack(cmd, result)
        arming, moding = fl is not None and fl.phase == FlightPhase.ARM, fl is not None and fl.phase == FlightPhase.MODE
        if self.entry.ack(cmd, result, now, arming, moding):
            # the reason (STATUSTEXT) may come just before or just after the ACK: report when it is in
            return self.refusal(self.voice.refused(cmd, result, now), now)
        return []

    def refusal(self, r: Refusal | None, now: float) -> list[Action]:
        """Report a refusal (statustext.py); an arming refusal becomes a fact the plans' give-up reads."""
        if r is None:
            return []
        self.counters["arm_refusals"], self.counters["mode_refusals"] = self.voice.arm_refusals, self.voice.mode_refusals
        if r.arm_detail is not None:
            self.facts.arm_refusals, self.facts.arm_refusal = self.voice.arm_refusals, r.arm_detail
        return [event(r.event)] if r.event else []

    def due(self, now: float) -> list[Action]:
        """A refusal whose STATUSTEXT did not come within its wait: reported without a reason."""
        return self.refusal(self.voice.due(now), now)

    def statustext(self, text: str | bytes, severity: int, ap_time_ms: int, now: float) -> list[Action]:
        line, r = self.voice.heard(text, severity, ap_time_ms, now)
        out = [note(line)] if line else []
        out += self.refusal(r, now)
        said = self.voice.messages[-1]["text"]  # decoded and stripped by heard()
        if self.fence is not None and self.fence.on_statustext(ap_time_ms, said):
            out.append(event(f"the autopilot reports its geofence breached ('{said}'): the bridge will not re-enter "
                             f"{self.ap.control_mode_name}"))  # fmt: skip
        return out

    # --- parameters -----------------------------------------------------------------------------
    def param_value(self, param_id: str | bytes, ptype: int, value: float) -> list[Action]:
        name = param_id.rstrip("\x00") if isinstance(param_id, str) else param_id.decode(errors="replace").rstrip("\x00")
        r = self.params.on_value(name, ptype, value)
        out = []
        if name in self.params.values and self.thrust.advert is None:
            out.append(note(self.thrust.advertised(name, self.params.values[name])))
        if isinstance(r, ParamSet):
            out.append(Action(Do.PARAM, param=r))
        elif r is not None:
            out.append(note(f"autopilot parameter {name} = {r:g} confirmed"))
        return out

    def param_requests(self) -> list[Action]:
        """The parameter sets and reads still unconfirmed (the link set-up's PARAMS)."""
        out = [Action(Do.PARAM, param=req) for req in self.params.requests()]
        stalled = self.params.stalled()
        return [*out, note(stalled)] if stalled else out

    # --- the frame origin -----------------------------------------------------------------------
    def origin_heard(self, lat: float, lon: float, alt: float) -> list[Action]:
        """GPS_GLOBAL_ORIGIN (autopilot/origin.py): the vehicle's offset in the shared frame."""
        news = self.origin.heard(lat, lon, alt)
        if news.malformed:
            self.counters["rx_malformed"] += 1
            return []
        out = [event(news.event)] if news.event else []
        return out + [note(line) for line in news.logs]  # "warning: ..." lines go out as warnings

    def origin_request(self) -> list[Action]:
        """REQUEST_MESSAGE GPS_GLOBAL_ORIGIN, while the origin is wanted (the link set-up's ORIGIN)."""
        ask, lines = self.origin.request(bool(self.acks.refusals(CMD_REQUEST_MESSAGE)))
        out = [note(line) for line in lines]
        if ask:
            out.append(Action(Do.COMMAND, command=REQUEST_ORIGIN))
        return out
