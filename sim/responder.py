"""A trivial in-process offboard client for the lockstep benchmark and determinism tests.

It streams a constant body-rate/thrust setpoint in answer to each ATTITUDE_QUATERNION while
waiting, arms and switches to OFFBOARD once it has streamed ``warmup`` setpoints, then answers
every lockstep tick marker (SYSTEM_TIME) with a setpoint stamped with the tick.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.mavlink.fastcodec import msgid_v2
from sim.fastpath import pack_set_attitude_target

MSG_SYSTEM_TIME = 2
MSG_ATTITUDE_QUATERNION = 31


class HoverResponder:
    def __init__(self, sysids: list[int], thrust: float, warmup: int = 60,
                 rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:  # fmt: skip
        self.sysids = sysids
        self.thrust = thrust
        self.rates = rates
        self.warmup = warmup
        self.mavs = [mavlink.MAVLink(None, srcSystem=245, srcComponent=190) for _ in sysids]
        self.sent = [0] * len(sysids)
        self.commanded = [False] * len(sysids)

    def _setpoint(self, i: int, t_ms: int) -> bytes:
        m = self.mavs[i]
        r = self.rates
        return pack_set_attitude_target(m, t_ms, self.sysids[i], 1, 128, (0.0, 0.0, 0.0, 0.0), r[0], r[1], r[2], self.thrust)

    def __call__(self, i: int, data: bytes) -> list[bytes]:
        out: list[bytes] = []
        k = 0
        while k + 12 <= len(data) and data[k] == 0xFD:  # one or more frames per datagram
            ln = 12 + data[k + 1] + (13 if data[k + 2] & 1 else 0)
            out.extend(self._one(i, data[k : k + ln]))
            k += ln
        return out

    def _one(self, i: int, data: bytes) -> list[bytes]:
        if len(data) < 14 or data[0] != 0xFD:
            return []
        msgid = msgid_v2(data)
        # MAVLink 2 truncates trailing zero bytes of a payload: pad it back before reading fields
        payload = bytes(data[10 : 10 + data[1]]).ljust(32, b"\0")
        if msgid == MSG_SYSTEM_TIME:
            t_ms = int.from_bytes(payload[8:12], "little")
            return [self._setpoint(i, t_ms)]
        if msgid == MSG_ATTITUDE_QUATERNION and not self.commanded[i]:
            t_ms = int.from_bytes(payload[0:4], "little")
            out = [self._setpoint(i, t_ms)]
            self.sent[i] += 1
            if self.sent[i] >= self.warmup:
                self.commanded[i] = True
                m = self.mavs[i]
                sid = self.sysids[i]
                out.append(m.command_long_encode(sid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m))
                out.append(m.command_long_encode(sid, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(m))
            return out
        return []
