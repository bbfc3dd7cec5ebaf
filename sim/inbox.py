"""What a vehicle receives, sorted (:class:`Inbox`): one datagram in, typed items out (a radio
packet to relay, a setpoint, a request to answer), each tagged with the link it came on.

Owns the checks before anything is acted on: framing and parsing (pymavlink, or the fast decoder
for setpoints), signature verification, addressing (:func:`~sim.slot.for_me`) and which message
type goes where. Touches the slot's receive counters, its parser and verifier, and its peer lists
(anyone who sent a valid message is remembered on that link). Acts on nothing: it never sends,
never changes the vehicle or the autopilot, never reads the simulated clock.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import NamedTuple, TypeAlias

from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.mavlink.fastcodec import msgid_v2, split_frames
from rdv_mav.mavlink.parse import parse_datagram
from sim.fastpath import ActuatorTarget, decode_setpoint
from sim.slot import MAX_PEERS, Msg, Slot, for_me
from sim.transport import Addr


class RadioPacket(NamedTuple):
    """A frame for the radio to relay as is (``sitl.radio.relay_msgids``)."""

    packet: bytes


class SetpointIn(NamedTuple):
    """SET_ATTITUDE_TARGET (``torque`` False) or SET_ACTUATOR_CONTROL_TARGET, addressed to this
    vehicle: a :class:`~sim.fastpath.AttitudeTarget`/``ActuatorTarget`` or a pymavlink message."""

    link: str
    m: Msg
    torque: bool


class RequestIn(NamedTuple):
    """A message to answer on ``link``: ``kind`` is its type (COMMAND_LONG, PARAM_SET, TIMESYNC, ...)."""

    link: str
    kind: str
    m: Msg


Item: TypeAlias = RadioPacket | SetpointIn | RequestIn

# message type -> (is a setpoint, is addressed: target_system/target_component checked); HEARTBEAT:
# a client's, remembered as a peer and handed to the autopilot (a GCS failsafe counts them); any other
# type is counted as ignored
_ROUTES: dict[str, tuple[bool, bool]] = {
    "COMMAND_LONG": (False, True),
    "COMMAND_INT": (False, True),
    "SET_ATTITUDE_TARGET": (True, True),
    "SET_ACTUATOR_CONTROL_TARGET": (True, True),
    "PARAM_REQUEST_LIST": (False, True),
    "PARAM_REQUEST_READ": (False, True),
    "PARAM_SET": (False, True),
    "TIMESYNC": (False, False),
    "HEARTBEAT": (False, False),
}


class Inbox:
    """``relay_msgids``: the message ids the radio relays; ``clock_us``: the signing clock (the
    verifier's receive time)."""

    def __init__(self, relay_msgids: tuple[int, ...], clock_us: Callable[[], int]) -> None:
        self.relay = relay_msgids
        self.clock_us = clock_us

    def read(self, slot: Slot, data: bytes, addr: Addr) -> Iterator[Item]:
        """The items of one datagram from ``addr``, lazily: the caller acts on each before the next
        frame is read, as if the frames had come one by one."""
        slot.counters.rx_datagrams += 1
        frames = split_frames(data)
        if frames is None or len(frames) == 1:
            yield from self._frame(slot, data, addr)  # one frame, or anything else for the full parser
        else:
            for f in frames:  # a client may pack several frames in one datagram (the bridge does)
                yield from self._frame(slot, f, addr)

    def _frame(self, slot: Slot, data: bytes, addr: Addr) -> Iterator[Item]:
        c = slot.counters
        relay = self.relay
        if relay and len(data) > 12 and data[0] == 0xFD and msgid_v2(data) in relay:
            c.rx_packets += 1  # relayed as is: the SITL does not know the dialect, its receiver checks the CRC
            yield RadioPacket(bytes(data))
            return
        if slot.verifier is not None and not slot.verifier.check(data, self.clock_us()):
            c.rx_signing_rejected += 1  # the reason is in the verifier's counts (summary: "signing")
            return
        fast = decode_setpoint(data)
        if fast is not None:
            c.rx_packets += 1
            link = _heard(slot, addr)
            if _addressed(slot, fast):
                yield SetpointIn(link, fast, isinstance(fast, ActuatorTarget))
            return
        for m in self._parse(slot, data):
            item = self._message(slot, m, addr)
            if item is not None:
                yield item

    def _message(self, slot: Slot, m: Msg, addr: Addr) -> Item | None:
        c = slot.counters
        if isinstance(m, mavlink.MAVLink_unknown):
            buf = m.get_msgbuf()  # pymavlink reports unknown ids as -2: read the id off the header
            real_id = msgid_v2(buf) if len(buf) > 10 and buf[0] == 0xFD else -1
            if real_id in self.relay:
                c.rx_packets += 1
                return RadioPacket(m.get_msgbuf())  # e.g. the bridge's RDV_NEIGHBOUR_STATE
            c.rx_unknown_msgid += 1  # well-framed, but no dialect here defines it
            return None
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            if "unknown MAVLink message ID" in str(getattr(m, "reason", "")):
                c.rx_unknown_msgid += 1
            else:
                c.rx_bad_data += 1
            return None
        c.rx_packets += 1
        link = _heard(slot, addr)
        if m.get_msgId() in self.relay:
            return RadioPacket(m.get_msgbuf())
        if mtype not in _ROUTES:
            c.rx_ignored += 1
            return None
        setpoint, addressed = _ROUTES[mtype]
        if addressed and not _addressed(slot, m):
            return None
        if setpoint:
            return SetpointIn(link, m, mtype == "SET_ACTUATOR_CONTROL_TARGET")
        return RequestIn(link, mtype, m)

    def _parse(self, slot: Slot, data: bytes) -> list:
        r = parse_datagram(slot.parser, data)
        if r.error is not None:  # pymavlink raises on some malformed input even with robust_parsing
            slot.counters.rx_bad_data += 1
        elif r.truncated:
            slot.counters.rx_truncated += 1
        return r.messages


def _heard(slot: Slot, addr: Addr) -> str:
    """The link ``addr`` talks on; a new address becomes one of its peers (up to MAX_PEERS)."""
    link = slot.link_of(addr)
    peers = slot.links[link]
    if addr not in peers and len(peers) < MAX_PEERS:
        peers.append(addr)
    return link


def _addressed(slot: Slot, m: Msg) -> bool:
    if for_me(slot.sysid, m):
        return True
    slot.counters.rx_other_target += 1
    return False
