"""The bridge's receive path without sockets (rdv_mav/bridge/link/inbox.py): what a datagram becomes,
in which order, and what is dropped before it is believed (end to end: tests/bridge/test_bridge_links.py,
tests/bridge/test_neighbour_validation.py)."""

from __future__ import annotations

from rdv_mav.bridge.config import parse_bridge
from rdv_mav.bridge.daemon import Bridge
from rdv_mav.bridge.link.inbox import ApMessage, LinkEvent, TickMarker
from rdv_mav.bridge.links import LOG_PREFIX
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.scenarios.load import load_scenario
from tests.conftest import PAPER

AP = ("127.0.0.1", 14580)


class Tlog:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, t_us: int, frame: bytes) -> None:
        self.frames.append(bytes(frame))


def _inbox(clock: str = "lockstep"):
    sc = load_scenario(PAPER)
    b = Bridge(sc, parse_bridge(sc), 1, clock=clock, out_dir="/nonexistent", log=lambda m: None)
    tlog = Tlog()
    b.inbox.tlog = tlog
    return b.inbox, b, tlog


def _ap(msg, sysid: int = 2) -> bytes:
    return msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1))


def _heartbeat() -> bytes:
    return _ap(mavlink.MAVLink_heartbeat_message(2, 12, 129 | 128, 6 << 16, 4, 3))


def _attitude(t_ms: int, q=(1.0, 0.0, 0.0, 0.0)) -> bytes:
    return _ap(mavlink.MAVLink_attitude_quaternion_message(t_ms, *q, 0.1, 0.0, 0.0, [0.0] * 4))


def _position(t_ms: int) -> bytes:
    return _ap(mavlink.MAVLink_local_position_ned_message(t_ms, 1.0, 2.0, -3.0, 0.5, 0.0, 0.0))


def _neighbour(t_ms: int, sysid: int = 1, vid: int = 1) -> bytes:
    m = mavlink.MAVLink_rdv_neighbour_state_message(t_ms * 1000, 7, 10.0, 0.0, -5.0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                    0.0, 0.0, 0.0, 15.0, 0.0, vid, 1)  # fmt: skip
    return m.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=191))


def _system_time(t_ms: int) -> bytes:
    return _ap(mavlink.MAVLink_system_time_message(0, t_ms))


def test_a_lockstep_burst_updates_the_own_state_and_the_neighbours_then_hands_up_the_tick_marker():
    inbox, b, tlog = _inbox()
    assert [type(i) for i in inbox.datagram(_heartbeat(), AP, "ap")] == [ApMessage]  # locks the address
    assert list(inbox.datagram(_system_time(1000), AP, "ap")) == [TickMarker(1000)]  # the tick before
    burst = _neighbour(1000) + _attitude(1000) + _position(1000) + _system_time(1004)
    items = list(inbox.datagram(burst, AP, "ap"))
    assert items == [TickMarker(1004)]  # after every frame before it was taken
    o = b.meas.own
    assert o.q == (1.0, 0.0, 0.0, 0.0) and o.t_att_us == 1_000_000 and o.att_time_boot_ms == 1000
    assert o.position_m[2] == -3.0 + b.origin.offset_ned_m[2] and o.t_pos_us == 1_000_000
    assert b.meas.table.stats[1].received == 1 and b.clock.ap_time_ms == 1004
    assert len(tlog.frames) == 6  # every frame received, each as itself


def test_a_datagram_from_another_address_is_dropped_before_it_is_parsed_or_logged():
    inbox, b, tlog = _inbox()
    list(inbox.datagram(_heartbeat(), AP, "ap"))
    n = len(tlog.frames)
    assert list(inbox.datagram(_attitude(2000) + _system_time(2004), ("127.0.0.1", 9999), "ap")) == []
    assert len(tlog.frames) == n and b.authority.wrong_source == 1 and b.meas.own.t_att_us is None


def test_own_telemetry_that_is_not_an_attitude_is_counted_and_never_used():
    inbox, b, _ = _inbox()
    list(inbox.datagram(_heartbeat(), AP, "ap"))
    list(inbox.datagram(_attitude(1000, q=(0.0, 0.0, 0.0, 0.0)), AP, "ap"))  # |q| = 0 (D70)
    assert b.counters["rx_malformed"] == 1 and b.meas.own.t_att_us is None


def test_realtime_neighbour_messages_are_taken_only_from_the_neighbour_socket():
    inbox, b, _ = _inbox("realtime")
    list(inbox.datagram(_heartbeat(), AP, "ap", rx_us=1))
    list(inbox.datagram(_neighbour(1000), AP, "ap", rx_us=1_000_100))
    assert b.counters["rx_neighbour_on_autopilot_link"] == 1 and b.meas.table.stats[1].received == 0
    peer = next(a for a, vid in b.nlink.peer_of.items() if vid == 1)  # vehicle 1's configured address
    list(inbox.datagram(_neighbour(1000), peer, "nb", rx_us=1_000_200))
    assert b.meas.table.stats[1].received == 1


def test_garbage_is_logged_truncated_never_whole():
    inbox, b, tlog = _inbox()
    list(inbox.datagram(bytes(range(256)) * 40, AP, "ap"))
    assert tlog.frames == [(bytes(range(256)) * 40)[:LOG_PREFIX]] and b.counters["rx_logged_truncated"] == 1


def test_the_autopilots_return_after_a_lost_link_is_an_event_before_its_message():
    inbox, b, _ = _inbox()
    list(inbox.datagram(_heartbeat(), AP, "ap"))
    last = inbox.health.last_rx
    assert inbox.health.lost(last + 1.0, 0.5) is not None and not inbox.health.fresh(last + 1.0)
    items = list(inbox.datagram(_heartbeat(), AP, "ap"))
    assert [type(i) for i in items] == [LinkEvent, ApMessage] and "autopilot link back after" in items[0].text
    assert inbox.health.lost_since is None
