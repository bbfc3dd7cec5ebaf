"""Answers to a client's requests (:class:`Commands`): COMMAND_LONG/COMMAND_INT with their
COMMAND_ACK, the parameter protocol and TIMESYNC, as :class:`~sim.slot.Reply` values on the link
the request came from.

Owns the command table of the server's own commands (message intervals, message requests,
capabilities) beside the personality's (arming, modes, take-off, landing: ``Autopilot.command``),
and the parameter wire format (names, bytewise integers). Hands the autopilot its commands and
parameter writes and the stream schedule its interval changes; never sends, never signs, never
releases a vehicle (the server does, after a command).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

from sim import autopilot as ap_mod
from sim.failures import CMD_INJECT_FAILURE, px4_inject
from sim.inbox import RequestIn
from sim.slot import Msg, Reply, Slot
from sim.streams import STREAM_BY_ID, Streams, statustext

COMMANDS = frozenset({"COMMAND_LONG", "COMMAND_INT"})
_ONE_SHOT = {148: "AUTOPILOT_VERSION", 242: "HOME_POSITION", 49: "GPS_GLOBAL_ORIGIN"}  # MAV_CMD_REQUEST_MESSAGE only


class Commands:
    def __init__(self, streams: Streams, log: Callable[[str], None]) -> None:
        self.streams = streams
        self.log = log

    def answer(self, slot: Slot, req: RequestIn, t: float, t_scn: float) -> list[Reply]:
        """The replies to ``req`` at simulated time ``t`` (``t_scn``: scenario time, for a requested
        sensor stream), in the order they are sent."""
        link, m = req.link, req.m
        if req.kind in COMMANDS:
            return self._command(slot, link, m, t, t_scn)
        if req.kind == "TIMESYNC":
            return [Reply(link, slot.tels[link].timesync(int(t * 1e9), m.ts1), "TIMESYNC")] if m.tc1 == 0 else []
        if req.kind == "PARAM_REQUEST_LIST":
            return [_param_value(slot, link, k) for k in range(len(slot.ap.params))]
        if req.kind == "PARAM_REQUEST_READ":
            return _param_read(slot, link, m)
        if req.kind == "HEARTBEAT":  # a client's: no answer; ArduCopter's GCS failsafe counts it
            slot.ap.heard_heartbeat(t, m.get_srcSystem())
            return []
        assert req.kind == "PARAM_SET", req.kind  # the inbox routes nothing else here
        return _param_set(slot, link, m)

    def _command(self, slot: Slot, link: str, m: Msg, t: float, t_scn: float) -> list[Reply]:
        c = slot.counters
        c.commands += 1
        cmd = m.command
        p = (m.param1, m.param2, m.param3, m.param4, float(m.param5 if hasattr(m, "param5") else m.x),
             float(m.param6 if hasattr(m, "param6") else m.y), m.param7 if hasattr(m, "param7") else m.z)  # fmt: skip
        after = None
        result = slot.ap.command(t, cmd, p)  # the personality's commands (arming, modes, take-off, landing)
        if result is not None:
            pass
        elif cmd == CMD_INJECT_FAILURE and slot.ap.param("SYS_FAILURE_EN") is not None:  # PX4 (ArduPilot: UNSUPPORTED)
            v = slot.vehicle
            result = px4_inject(slot.ap.pval("SYS_FAILURE_EN") == 1, v.fail, p, t, v.state, lambda: v.gyro(t_scn),
                                lambda: v.sensors(t_scn).accel)  # fmt: skip
        elif cmd == ap_mod.CMD_SET_MESSAGE_INTERVAL:
            result = self.streams.set_interval(slot, link, p[0], p[1], t)
        elif cmd in (ap_mod.CMD_REQUEST_MESSAGE, ap_mod.CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            want = 148 if cmd == ap_mod.CMD_REQUEST_AUTOPILOT_CAPABILITIES else (int(p[0]) if math.isfinite(p[0]) else -1)
            if want in _ONE_SHOT or want in STREAM_BY_ID:
                result = ap_mod.ACCEPTED
                after = want
            else:
                result = ap_mod.UNSUPPORTED
        else:
            result = ap_mod.UNSUPPORTED
        if result == ap_mod.UNSUPPORTED:
            c.commands_unsupported += 1
        tel = slot.tels[link]
        out = [Reply(link, tel.command_ack(cmd, result, m.get_srcSystem(), m.get_srcComponent()), "COMMAND_ACK")]
        if slot.ap.statustext:
            out += statustext(slot, self.log)
        if after is not None:
            out.append(self._requested(slot, link, after, t, t_scn))
        return out

    def _requested(self, slot: Slot, link: str, msgid: int, t: float, t_scn: float) -> Reply:
        """The one message MAV_CMD_REQUEST_MESSAGE (or the capabilities request) asked for."""
        tel = slot.tels[link]
        if msgid == 148:
            return Reply(link, tel.autopilot_version(slot.ap.param_bytewise), "AUTOPILOT_VERSION")
        if msgid == 242:
            return Reply(link, tel.home_position(int(t * 1e6)), "HOME_POSITION")
        if msgid == 49:
            return Reply(link, tel.gps_global_origin(int(t * 1e6)), "GPS_GLOBAL_ORIGIN")
        name = STREAM_BY_ID[msgid]
        return Reply(link, self.streams.emit(slot, link, name, t, t_scn), name)


def _param_value(slot: Slot, link: str, k: int, index: int | None = None) -> Reply:
    ps = slot.ap.params
    p = ps[k]
    return Reply(link, slot.tels[link].param_value(p.name, p.value, p.is_int, k if index is None else index, len(ps),
                                                   slot.ap.param_bytewise, p.wire_type), "PARAM_VALUE")  # fmt: skip


def _param_name(m: Msg) -> str:
    return m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode(errors="replace").rstrip("\x00")


def _param_read(slot: Slot, link: str, m: Msg) -> list[Reply]:
    name = _param_name(m)
    idx = m.param_index
    for k, p in enumerate(slot.ap.params):
        if (idx >= 0 and k == idx) or (idx < 0 and p.name == name):
            return [_param_value(slot, link, k)]
    return []


def _param_set(slot: Slot, link: str, m: Msg) -> list[Reply]:
    name = _param_name(m)
    p = slot.ap.param(name)
    if p is None:
        return []
    value = m.param_value
    if p.is_int and slot.ap.param_bytewise:
        value = struct.unpack("<i", struct.pack("<f", value))[0]
    p = slot.ap.set_param(name, value)
    assert p is not None  # the parameter exists (looked up above)
    k = slot.ap.params.index(p)
    if slot.ap.param_echo_all_links:
        # ArduPilot: the saved value goes to every active link, param_index -1 (uint16 65535) (§3.19)
        return [_param_value(slot, ln, k, 0xFFFF) for ln in slot.tels]
    return [_param_value(slot, link, k)]
