"""One control tick's I/O (rdv_mav/bridge/tick/io.py) without sockets: what a tick sends, in which order,
and what it withholds (a stale setpoint after a stall, a second answer to one lockstep tick)."""

from __future__ import annotations

from rdv_mav.bridge.config import parse_bridge
from rdv_mav.bridge.daemon import Bridge
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.scenarios.load import load_scenario
from tests.conftest import ROOT


class _Capture:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, addr) -> None:
        self.sent.append(bytes(data))

    def messages(self) -> list:
        mav = mavlink.MAVLink(None)
        out = []
        for d in self.sent:
            out += mav.parse_buffer(d) or []
        return out

    def types(self) -> list[str]:
        return [m.get_type() for m in self.messages()]


class _NoTlog:
    records, segments = 0, 1

    def write(self, t_us: int, frame: bytes) -> None:
        pass


def _commanding(clock: str) -> tuple[Bridge, _Capture]:
    """Vehicle 1 of the small mission (rate mode), commanding from the next tick, no own telemetry yet."""
    sc = load_scenario(ROOT / "configs" / "small_quad_mission.toml")
    b = Bridge(sc, parse_bridge(sc), 0, clock=clock, out_dir="/nonexistent", log=lambda m: None)
    cap = _Capture()
    b.attach(cap, _Capture(), _NoTlog())
    b.authority.fix(("127.0.0.1", 14540))  # the autopilot's address, as its first heartbeat would lock it
    b.assume_running("test")
    cap.sent.clear()
    return b, cap


def test_a_tick_after_a_stall_withholds_its_setpoint_until_the_loop_has_heard_the_autopilot():
    b, cap = _commanding("realtime")
    b.stall.heard_at -= 3 * b.cfg.link_loss_s  # the process stopped after the loop's last read
    b.timer_tick(1_000_000, 1000)
    assert "SET_ATTITUDE_TARGET" not in cap.types()
    assert b.counters["setpoints_withheld_after_stall"] == 1
    assert b.stall.pending > b.cfg.link_loss_s  # the loop catches up before the next tick
    assert b.stall.take(0.0) > b.cfg.link_loss_s and b.stall.pending == 0.0
    b.tick(1_020_000, 1020)  # a harness's tick: it has fed what there was to hear
    assert cap.types().count("SET_ATTITUDE_TARGET") == 1
    assert b.counters["ticks"] == 2 and b.counters["ticks_without_telemetry"] == 2


def test_the_setpoint_without_own_telemetry_is_the_safe_hover():
    b, cap = _commanding("realtime")
    b.tick(1_000_000, 1000)
    (sp,) = [m for m in cap.messages() if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert (sp.body_roll_rate, sp.body_pitch_rate, sp.body_yaw_rate) == (0.0, 0.0, 0.0)
    assert abs(sp.thrust - b.thrust.hover) < 1e-6 and sp.time_boot_ms == 1000


def test_one_lockstep_tick_is_answered_once():
    b, cap = _commanding("lockstep")
    b.tick(4_000, 4)
    b.tick(4_000, 4)  # the same SYSTEM_TIME marker again (a duplicate datagram)
    assert b.counters["ticks"] == 1 and cap.types().count("SET_ATTITUDE_TARGET") == 1
    b.tick(8_000, 8)
    assert b.counters["ticks"] == 2 and cap.types().count("SET_ATTITUDE_TARGET") == 2


def test_the_pre_controller_hover_is_stamped_0_in_lockstep_and_with_the_autopilot_time_in_realtime():
    for clock, want in (("lockstep", 0), ("realtime", 5000)):
        b, cap = _commanding(clock)
        b.tick_io.hover(5000)
        (sp,) = [m for m in cap.messages() if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert sp.time_boot_ms == want, clock


def test_a_paused_bridge_ticks_without_sending_a_setpoint():
    b, cap = _commanding("lockstep")
    b.tick(4_000, 4)
    b._do(b.entry.stay_out(0.0, "test"), 0.0)  # PAUSED: someone else has the vehicle
    b.tick(8_000, 8)
    assert cap.types().count("SET_ATTITUDE_TARGET") == 1


def _telemetry(t_ms: int, position: bool) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = mav.attitude_quaternion_encode(t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
    if position:
        out += mav.local_position_ned_encode(t_ms, 8.0, 0.0, -10.0, 0.0, 0.0, 0.0).pack(mav)
    return out


def test_a_stale_own_position_stops_setpoints_and_neighbour_state_until_it_is_back():
    """GPS lost or the position stream off (docs/faults.md): with bridge.own_position_timeout_s = 0.5 the
    bridge does not fly the consensus on a position older than that; it sends nothing, so the
    autopilot's offboard-loss failsafe decides, and resumes on the first fresh position (D242)."""
    b, cap = _commanding("lockstep")
    b.tick_io.position_timeout_us = 500_000  # bridge.own_position_timeout_s = 0.5 (opt-in; the default 0 is off)

    def tick(t_ms: int, position: bool) -> list[str]:
        cap.sent.clear()
        b.feed(_telemetry(t_ms, position), ("127.0.0.1", 14540), "ap", t_ms * 1000, step=False)
        b.tick(t_ms * 1000, t_ms)
        return cap.types()

    assert "SET_ATTITUDE_TARGET" in tick(4, True) and "RDV_NEIGHBOUR_STATE" in tick(8, True)
    sent = [tick(t, False) for t in range(12, 516, 4)]  # the last, at 512 ms, is 504 ms after the last position
    assert all("SET_ATTITUDE_TARGET" in s for s in sent[:-1]), "still fresh: 500 ms is the limit"
    assert "SET_ATTITUDE_TARGET" not in sent[-1] and "RDV_NEIGHBOUR_STATE" not in sent[-1]
    assert b.counters["setpoints_withheld_position_stale"] == b.counters["ticks_own_position_stale"] >= 1
    assert any("own position stale" in e["event"] for e in b.mode_events)
    assert "SET_ATTITUDE_TARGET" in tick(520, True)
    assert b.mode_events[-1]["event"] == "own position back: commanding again"
    b.tick_io.position_timeout_us = 0  # bridge.own_position_timeout_s = 0: off
    assert all("SET_ATTITUDE_TARGET" in tick(t, False) for t in range(524, 1200, 4))
