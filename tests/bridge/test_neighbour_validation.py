"""Neighbour data that cannot lie its way in (issue 12, item 2): the attacks of the issue's table
on the neighbour link each fail to do what they did, a single packet never keeps the genuine
sender out for more than 1 s (of its own stamps), a quarantined or restarted neighbour rejoins,
the paper scenario's genuine data is never rejected; and the same over real UDP sockets with
pymavlink-built frames."""

from __future__ import annotations

import dataclasses
import math
import random
import socket

import pytest

from rdv_mav.bridge.config import parse_bridge
from rdv_mav.bridge.measurement import BridgeMeasurement, NeighbourLimits, NeighbourSample, NeighbourTable
from rdv_mav.bridge.neighbour_link import NeighbourLink, peer_addresses
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import split_frames
from rdv_mav.scenarios.load import load_scenario

PAPER = "configs/paper_table1.toml"
T = 4000  # µs: one message per 250 Hz tick
G = 9.80665


@pytest.fixture(scope="module")
def limits() -> NeighbourLimits:
    sc = load_scenario(PAPER, [])
    return NeighbourLimits.from_config(parse_bridge(sc), sc.controller.control_rate_hz)


def genuine(k: int, seq0: int = 100, t0: int = 20_000_000) -> NeighbourSample:
    """Vehicle 2 hovering near (0, 10, -5), moving east at 1 m/s: sample k of its stream."""
    t = t0 + k * T
    return NeighbourSample(2, t, seq0 + k, (0.0, 10.0 + 1e-6 * (t - t0), -5.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                           (0.0, 0.0, 0.01), 19.6, 0.0)  # fmt: skip


def hostile(base: NeighbourSample, **kw) -> NeighbourSample:
    f = {k: getattr(base, k) for k in NeighbourSample.__slots__}
    f.update(kw)
    return NeighbourSample(**f)


def first_accepted_after(table: NeighbourTable, k0: int, rx_lag_us: int = 1000, n: int = 400) -> int | None:
    """Feed genuine samples k0, k0+1, ...; the number of the sender's own ticks until one is accepted."""
    for k in range(k0, k0 + n):
        s = genuine(k)
        if table.offer(s, s.t_us + rx_lag_us):
            return k - k0
    return None


def primed(limits: NeighbourLimits, n: int = 50) -> NeighbourTable:
    t = NeighbourTable([2], limits)
    for k in range(n):
        assert t.offer(genuine(k), genuine(k).t_us + 1000)
    return t


# --- the table, row by row ---------------------------------------------------------------
def test_one_packet_stamped_an_hour_ahead_is_dropped_and_locks_nobody_out(limits):
    t = primed(limits)
    g = genuine(50)
    assert not t.offer(hostile(g, t_us=g.t_us + 3600 * 10**6), g.t_us)
    assert t.stats[2].future == 1 and t.latest[2].t_us == genuine(49).t_us
    assert first_accepted_after(t, 50) == 0  # the genuine sender's very next message is taken
    assert t.stats[2].out_of_order == 0 and not t.quarantined(2)


def test_thrust_3e38_quarantines_instead_of_steering_and_the_sender_rejoins(limits):
    bm = BridgeMeasurement(1, [2], mass_kg=2.0, gravity_mps2=G, fade_start_s=0.1, fade_end_s=0.5,
                           max_extrapolation_s=0.2, with_own_velocity=False, limits=limits)  # fmt: skip
    bm.own.t_att_us = bm.own.t_pos_us = 0
    t = bm.table
    for k in range(50):
        t.offer(genuine(k), genuine(k).t_us + 1000)
    g = genuine(50)
    assert not t.offer(hostile(g, u=3e38), g.t_us + 1000)
    assert t.quarantined(2) and t.stats[2].rejected == {"thrust": 1} and t.stats[2].quarantines == 1
    inp, used = bm.build(g.t_us + 2000)
    assert inp.neighbours[0].u == pytest.approx(19.6)  # steered by the last good sample, not by 3e38
    assert all(math.isfinite(x) for x in inp.neighbours[0].x_rel_body)
    k = first_accepted_after(t, 51)
    assert k == limits.quarantine_samples - 1  # N consistent samples, the N-th is accepted
    assert not t.quarantined(2) and t.stats[2].rejoins == 1 and t.latest[2].u == pytest.approx(19.6)
    assert t.stats[2].quarantined_ticks == 1


def test_a_current_stamped_sequence_jump_does_not_make_lost_absurd(limits):
    t = primed(limits)
    g = genuine(50)
    assert t.offer(hostile(g, seq=g.seq + 1_294_967_798), g.t_us + 1000)  # plausible values: taken, once
    assert first_accepted_after(t, 51) == 0
    st = t.stats[2]
    assert st.lost < 10 and st.sequence_resets + st.sender_restarts == 2, st  # not 1,294,967,798 losses


def test_seq_2_32_minus_1_locks_nobody_out_and_counts_no_losses(limits):
    t = primed(limits)
    g = genuine(50)
    t.offer(hostile(g, seq=2**32 - 1), g.t_us + 1000)
    assert first_accepted_after(t, 51) == 0
    assert t.stats[2].lost == 0


@pytest.mark.parametrize("stamp", ["future", "current"])
def test_position_1e300_never_reaches_the_controller(limits, stamp):
    bm = BridgeMeasurement(1, [2], mass_kg=2.0, gravity_mps2=G, fade_start_s=0.1, fade_end_s=0.5,
                           max_extrapolation_s=0.2, with_own_velocity=False, limits=limits)  # fmt: skip
    bm.own.t_att_us = bm.own.t_pos_us = 0
    for k in range(50):
        bm.table.offer(genuine(k), genuine(k).t_us + 1000)
    g = genuine(50)
    dt = 3600 * 10**6 if stamp == "future" else 0
    assert not bm.table.offer(hostile(g, t_us=g.t_us + dt, position_m=(1e300, 0.0, 0.0)), g.t_us + 1000)
    inp, _ = bm.build(g.t_us + 1000)
    assert max(abs(c) for c in inp.neighbours[0].x_rel_body) < 100.0
    st = bm.table.stats[2]
    assert (st.future, st.rejected) == ((1, {}) if stamp == "future" else (0, {"position": 1}))
    assert first_accepted_after(bm.table, 51) <= limits.quarantine_samples
    fresh = NeighbourTable([2], limits)  # as the very first sample, with nothing to compare it with
    assert not fresh.offer(hostile(g, position_m=(1e300, 0.0, 0.0)), g.t_us) and fresh.stats[2].rejected == {"position": 1}


@pytest.mark.parametrize("field,value,reason", [
    ("velocity_mps", (0.0, 80.0, 0.0), "velocity"), ("u", -1.0, "thrust"), ("u_dot", 5000.0, "thrust_rate"),
    ("omega_body", (0.0, 0.0, 40.0), "body_rate"), ("q", (0.9, 0.0, 0.0, 0.0), "quaternion"),
    ("position_m", (0.0, 60.0, -5.0), "position_jump"), ("velocity_mps", (0.0, 30.0, 0.0), "velocity_jump"),
    ("u", float("nan"), "nonfinite"),
])  # fmt: skip
def test_every_bound_is_checked_and_reported_by_reason(limits, field, value, reason):
    t = primed(limits)
    g = genuine(50)
    assert not t.offer(hostile(g, **{field: value}), g.t_us + 1000)
    assert t.stats[2].rejected == {reason: 1} and t.stats[2].last_reject == reason
    assert t.stats[2].malformed == (reason == "nonfinite")
    assert t.quarantined(2) and first_accepted_after(t, 51) <= limits.quarantine_samples


def test_no_single_packet_keeps_the_genuine_sender_out_for_a_second(limits):
    """Seeded random single packets: any stamp within the tolerance, any sequence number, any
    values (in or out of bounds), sent before or in the middle of the genuine stream."""
    rng = random.Random(12)
    worst = 0
    for case in range(600):
        t = NeighbourTable([2], limits)
        k0 = rng.choice([0, 50])
        for k in range(k0):
            t.offer(genuine(k), genuine(k).t_us + 1000)
        g = genuine(k0)
        rx = g.t_us + 1000
        def r(scale):  # noqa: E306
            return rng.choice([0.0, rng.uniform(-scale, scale), rng.choice([1e300, -3e38, 1e-300, math.inf])])
        bad = NeighbourSample(2, rx + rng.randint(-10**7, limits.future_tolerance_us), rng.randint(0, 2**32 - 1),
                              (r(100), 10.0 + r(100), -5.0 + r(10)), (r(60), r(60), r(60)),
                              rng.choice([(1.0, 0.0, 0.0, 0.0), (r(2), r(2), r(2), r(2))]), (r(50), r(50), r(50)),
                              rng.choice([19.6, r(100)]), r(2000))  # fmt: skip
        t.offer(bad, rx)
        k = first_accepted_after(t, k0 + 1)
        assert k is not None and (k + 1) * T < 1_000_000, (case, bad, k)
        worst = max(worst, k + 1)
        assert t.stats[2].lost <= k + 1, (case, bad, t.stats[2])
    # the bound is the future tolerance (a plausible sample stamped ahead) or N + 1 samples
    assert worst * T <= limits.future_tolerance_us + (limits.quarantine_samples + 1) * T


def test_the_worst_single_packet_plausible_stamped_ahead_and_off_track(limits):
    """Accepted (in bounds, reachable), it holds the genuine sender off until its stamps pass it,
    then the genuine sample fails the jump check and N of them end the quarantine."""
    t = primed(limits)
    g = genuine(50)
    assert t.offer(hostile(g, t_us=g.t_us + 1000 + limits.future_tolerance_us, position_m=(3.0, 10.0, -5.0)), g.t_us + 1000)
    k = first_accepted_after(t, 51) + 1
    assert k * T <= limits.future_tolerance_us + (limits.quarantine_samples + 1) * T and k * T < 100_000
    assert t.latest[2].position_m[0] == 0.0 and t.stats[2].rejoins == 1


def test_a_hostile_first_sample_does_not_anchor_the_track(limits):
    t = NeighbourTable([2], limits)
    g = genuine(0)
    assert t.offer(hostile(g, position_m=(500.0, 500.0, -5.0)), g.t_us + 1000)  # nothing to compare with yet
    assert first_accepted_after(t, 1) == limits.quarantine_samples - 1  # the first genuine one starts the streak
    assert t.latest[2].position_m[0] == 0.0 and t.stats[2].rejected == {"position_jump": 1}


def test_only_mutually_consistent_samples_end_a_quarantine(limits):
    lim = dataclasses.replace(limits, quarantine_samples=2)
    t = NeighbourTable([2], lim)
    for k in range(20):
        assert t.offer(genuine(k), genuine(k).t_us + 1000)
    far = (300.0, 10.0, -5.0)
    g = genuine(20)
    assert not t.offer(hostile(g, position_m=far), g.t_us + 1000)  # starts the streak
    g = genuine(21)
    assert not t.offer(g, g.t_us + 1000)  # does not agree with the far sample: a new streak
    for k in (22, 24, 26):  # a liar alternating with the genuine sender never completes a streak
        h, g = genuine(k), genuine(k + 1)
        assert not t.offer(hostile(h, position_m=far), h.t_us + 1000)
        assert not t.offer(g, g.t_us + 1000)
    g = genuine(28)
    assert t.offer(g, g.t_us + 1000) and t.latest[2].position_m[0] == 0.0  # two genuine in a row


def test_a_restarted_neighbour_rejoins_at_once_and_duplicates_are_not_attacks(limits):
    t = primed(limits)
    # its bridge died for 3 s and came back with seq 0; the vehicle moved meanwhile (1 m/s east)
    g = genuine(50 + 750)
    assert t.offer(hostile(g, seq=0), g.t_us + 1000)
    assert t.stats[2].sender_restarts == 1 and t.stats[2].quarantines == 0
    assert not t.offer(hostile(g, seq=0), g.t_us + 2000)  # the link duplicated it
    assert t.stats[2].duplicates == 1 and t.stats[2].quarantines == 0


def test_a_persistently_faulty_neighbour_fades_out_like_a_stale_one(limits):
    bm = BridgeMeasurement(1, [2], mass_kg=2.0, gravity_mps2=G, fade_start_s=0.1, fade_end_s=0.5,
                           max_extrapolation_s=0.2, with_own_velocity=False, limits=limits)  # fmt: skip
    bm.own.t_att_us = bm.own.t_pos_us = 0
    for k in range(50):
        bm.table.offer(genuine(k), genuine(k).t_us + 1000)
    fades = []
    for k in range(50, 250):  # 0.8 s of u = 1e6 N
        g = genuine(k)
        bm.table.offer(hostile(g, u=1e6), g.t_us + 1000)
        fades.append(bm.build(g.t_us + 1000)[1][0][2])
    assert fades[0] == 1.0 and fades[-1] == 0.0 and all(b <= a for a, b in zip(fades, fades[1:]))
    assert 0.0 < fades[75] < 1.0  # smooth (1 - smoothstep), not an abrupt drop
    assert bm.table.stats[2].quarantines == 1 and bm.table.stats[2].rejected == {"thrust": 200}


def test_without_limits_the_table_is_unchanged():
    t = NeighbourTable([2])
    g = genuine(0)
    assert t.offer(hostile(g, u=3e38), g.t_us)  # the old behaviour: only finiteness and order


def test_the_paper_scenario_genuine_data_is_never_rejected(limits):
    """20 s of the disturbed paper run (vehicle 3 starts upside down, 2 and 4 on their side), every
    vehicle's state at every 250 Hz tick offered as its neighbour message: nothing is refused."""
    from rdv_mav.simulation import FixedStepSimulator

    sc = load_scenario(PAPER, ["simulation.trajectory_rate_hz=250"])
    res = FixedStepSimulator(sc).run(20.0)
    ids = list(range(1, sc.n + 1))
    t = NeighbourTable(ids, limits)
    for k in range(len(res.t)):
        t_us = 10_000_000 + k * T
        for i in ids:
            u = float(res.u[k, i - 1])
            ud = (float(res.u[k + 1, i - 1]) - u) / (T * 1e-6) if k + 1 < len(res.t) else 0.0
            s = NeighbourSample(i, t_us, k, tuple(map(float, res.x[k, i - 1])), tuple(map(float, res.v[k, i - 1])),
                                tuple(map(float, res.q[k, i - 1])), tuple(map(float, res.omega[k, i - 1])), u, ud)  # fmt: skip
            assert t.offer(s, t_us + 4000), (k, i, t.stats[i])
    assert all(st.rejected == {} and st.quarantines == 0 and st.lost == 0 for st in t.stats.values())


# --- real UDP: pymavlink-built frames of the project's dialect, sockets on 127.0.0.1 ---------------
def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5.0)
    return s


def _frame(mav, s: NeighbourSample) -> bytes:
    return mav.rdv_neighbour_state_encode(s.t_us, s.seq, *s.position_m, *s.velocity_mps, list(s.q), *s.omega_body,
                                          s.u, s.u_dot, s.vehicle_id, 1).pack(mav)  # fmt: skip


@pytest.mark.parametrize("attack", ["future_1h", "u_3e38", "position_1e300", "seq_2_32_minus_1", "ahead_within_tolerance",
                                    "jump_50m"])  # fmt: skip
def test_over_udp_the_genuine_sender_is_back_within_a_second_after_one_hostile_packet(limits, attack):
    rx, peer, stranger = _udp(), _udp(), _udp()
    try:
        link = NeighbourLink(NeighbourTable([2, 4], limits), [1, 2, 3, 4, 5], peers={2: peer.getsockname()})
        mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
        dst = rx.getsockname()

        def deliver(sock, data, rx_us):
            """As the bridge's neighbour socket: the source address first, then each frame."""
            sock.sendto(data, dst)
            d, addr = rx.recvfrom(65536)
            j = link.source(addr)
            if j is None:
                return 0
            frames = split_frames(d)
            assert frames is not None
            return sum(link.frame(f, rx_us, j) for f in frames)

        for k in range(50):
            g = genuine(k)
            assert deliver(peer, _frame(mav, g), g.t_us + 1000) == 1
        g = genuine(50)
        bad = {"future_1h": hostile(g, t_us=g.t_us + 3600 * 10**6), "u_3e38": hostile(g, u=3e38),
               "position_1e300": hostile(g, position_m=(1e300, 0.0, 0.0)), "seq_2_32_minus_1": hostile(g, seq=2**32 - 1),
               "ahead_within_tolerance": hostile(g, t_us=g.t_us + 1000 + limits.future_tolerance_us),
               "jump_50m": hostile(g, position_m=(50.0, 10.0, -5.0))}[attack]  # fmt: skip
        deliver(peer, _frame(mav, bad), g.t_us + 1000)  # spoofed: from the genuine sender's own address
        back = None
        for k in range(51, 400):
            g = genuine(k)
            if deliver(peer, _frame(mav, g), g.t_us + 1000):
                back = (k - 50) * T
                break
        assert back is not None and back < 1_000_000, attack
        st = link.table.stats[2]
        assert st.lost < 10 and link.table.latest[2].u == pytest.approx(19.6) and abs(link.table.latest[2].position_m[0]) < 1
        # the neighbour socket takes only RDV_NEIGHBOUR_STATE, and only from the configured peer address
        assert deliver(peer, mav.attitude_quaternion_encode(1, 1, 0, 0, 0, 0, 0, 0).pack(mav), g.t_us) == 0
        assert deliver(stranger, _frame(mav, genuine(k + 1)), g.t_us) == 0
        assert link.drops["not_neighbour_message"] == 1 and link.drops["wrong_source"] == 1
        mav4 = mavlink.MAVLink(None, srcSystem=4, srcComponent=191)
        assert deliver(peer, _frame(mav4, hostile(genuine(k + 1), vehicle_id=4)), g.t_us) == 0  # 4 from 2's address
        assert link.drops["wrong_sender"] == 1
    finally:
        for s in (rx, peer, stranger):
            s.close()


def test_peer_addresses_resolve_and_name_the_key_when_they_cannot():
    assert peer_addresses(["127.0.0.1", "localhost"], 15540, [1, 2]) == {1: ("127.0.0.1", 15540), 2: ("127.0.0.1", 15541)}
    with pytest.raises(ValueError, match=r"bridge.peer_hosts\[0\]"):
        peer_addresses(["no-such-host.invalid"], 15540, [1])


def test_bridge_config_port_ranges_and_lockout_bound_are_checked():
    from rdv_mav.config import ConfigError

    with pytest.raises(ConfigError, match=r"bridge.neighbour_port_base = 65533: vehicle 5 would listen on port 65537"):
        parse_bridge(load_scenario(PAPER, ["bridge.neighbour_port_base=65533"]))
    with pytest.raises(ConfigError, match=r"bridge.autopilot_port_base = 65534"):
        parse_bridge(load_scenario(PAPER, ["bridge.autopilot_port_base=65534"]))
    with pytest.raises(ConfigError, match=r"bridge.neighbour_quarantine_samples = 250"):
        parse_bridge(load_scenario(PAPER, ["bridge.neighbour_quarantine_samples=250"]))
    parse_bridge(load_scenario(PAPER, ["bridge.neighbour_port_base=65531"]))
