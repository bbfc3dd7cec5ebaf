"""The SITL's fast setpoint decoder and packet framer agree with pymavlink byte for byte."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from sim.fastpath import decode_setpoint, pack_set_attitude_target, pack_system_time


def test_framing_matches_pymavlink():
    a = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    b = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    for k, (unix, boot) in enumerate([(0, 0), (1767225600000000, 4000), (2**63, 2**32 - 1), (5, 256)]):
        want = a.system_time_encode(unix, boot).pack(a)
        a.seq += 1
        assert pack_system_time(b, unix, boot) == want, k
    for vals in [(4000, 1, 1, 128, (0, 0, 0, 0), 0.1, -0.2, 0.0, 0.49), (0, 0, 0, 0, (1, 0, 0, 0), 0, 0, 0, 0)]:
        want = a.set_attitude_target_encode(vals[0], vals[1], vals[2], vals[3], list(vals[4]), *vals[5:]).pack(a)
        a.seq += 1
        assert pack_set_attitude_target(b, *vals) == want


def test_decoder_matches_pymavlink_and_rejects_what_it_cannot_verify():
    m = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    pkt = m.set_attitude_target_encode(1234, 2, 1, 128, [0, 0, 0, 0], 0.5, -0.25, 0.125, 0.6).pack(m)
    d = decode_setpoint(pkt)
    assert d is not None and (d.time_boot_ms, d.target_system, d.type_mask, d.src_system) == (1234, 2, 128, 245)
    assert (d.body_roll_rate, d.body_pitch_rate, d.body_yaw_rate) == (0.5, -0.25, 0.125)
    assert math.isclose(d.thrust, 0.6, rel_tol=1e-7)
    act = m.set_actuator_control_target_encode(4_000_000, 0, 2, 1, [0.1, 0.2, 0.3, 0.5, 0, 0, 0, 0]).pack(m)
    a = decode_setpoint(act)
    assert a is not None and a.time_usec == 4_000_000 and a.group_mlx == 0 and a.controls[3] == 0.5
    bad = bytearray(pkt)
    bad[-1] ^= 1
    assert decode_setpoint(bytes(bad)) is None  # bad CRC: left to pymavlink, which counts it
    assert decode_setpoint(pkt + pkt) is None  # two packets in one datagram: full parser
    assert decode_setpoint(pkt[:-3]) is None
    hb = m.heartbeat_encode(2, 12, 0, 0, 0, 3).pack(m)
    assert decode_setpoint(hb) is None


def test_bridge_encoders_match_pymavlink():
    from rdv_mav.mavlink import dialect as d
    from rdv_mav.mavlink.fastcodec import FastEncoder

    a, b = d.MAVLink(None, 3, 191), d.MAVLink(None, 3, 191)
    cases = [
        (d.MAVLink_rdv_neighbour_state_message, a.rdv_neighbour_state_encode,
         (10_004_000, 7, 1.5, -2.25, 1000.125, 0.5, 0.25, -1.0, [1, 0, 0, 0], 0.1, 0.2, 0.3, 19.6, -0.5, 3, 1),
         (10_004_000, 1.5, -2.25, 1000.125, 7, 0.5, 0.25, -1.0, 1, 0, 0, 0, 0.1, 0.2, 0.3, 19.6, -0.5, 3, 1)),
        (d.MAVLink_set_actuator_control_target_message, a.set_actuator_control_target_encode,
         (4_000_000, 0, 3, 1, [0.5, -0.25, 0.125, 0.49, 0, 0, 0, 0]),
         (4_000_000, 0.5, -0.25, 0.125, 0.49, 0.0, 0.0, 0.0, 0.0, 0, 3, 1)),
        (d.MAVLink_set_attitude_target_message, a.set_attitude_target_encode,
         (4000, 3, 1, 128, [1, 0, 0, 0], 0.1, -0.2, 0.0, 0.49), (4000, 1, 0, 0, 0, 0.1, -0.2, 0.0, 0.49, 3, 1, 128)),
        (d.MAVLink_rdv_bridge_tick_message, a.rdv_bridge_tick_encode,
         (5, 6, 7, 8, [1, 2, 0, 0, 0, 0, 0, 0], [9, 10, 0, 0, 0, 0, 0, 0], [1.0, 0.5, 0, 0, 0, 0, 0, 0], [0.1, 0.2, 0.3],
          [0.0, 0.0, 0.0], 0.49, 19.6, 0.1, 120, 9, 70_000, 4_123),
         (5, 6, 7, 8, 9, 10, 0, 0, 0, 0, 0, 0, 1.0, 0.5, 0, 0, 0, 0, 0, 0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.49, 19.6, 0.1,
          120, 1, 2, 0, 0, 0, 0, 0, 0, 9, 70_000, 4_123)),  # the last two: the compute_us32, wall_interval_us extensions
    ]  # fmt: skip
    for cls, enc, args, wire in cases:
        want = enc(*args).pack(a)
        a.seq += 1
        assert FastEncoder(cls).pack(b, *wire) == want, cls.msgname


def test_sitl_telemetry_encoders_match_pymavlink():
    """The SITL's per-tick ATTITUDE_QUATERNION and LOCAL_POSITION_NED (struct encoders) are the
    bytes pymavlink would send, sequence numbers included."""
    import random

    from pymavlink.dialects.v20 import common

    from rdv_mav.dynamics import DisturbanceModel
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl
    from sim.telemetry import Telemetry
    from sim.vehicle import Sensors, SimVehicle
    from tests.conftest import PAPER

    sc = load_scenario(PAPER)
    cfg = parse_sitl(sc)
    v = SimVehicle(2, sc.vehicles[2], sc, cfg, DisturbanceModel(sc.disturbances, sc.n, 1))
    tel = Telemetry(common.MAVLink(None, srcSystem=3, srcComponent=1), cfg, v)
    ref = common.MAVLink(None, srcSystem=3, srcComponent=1)
    rng = random.Random(5)
    for k in range(200):
        q = tuple(rng.uniform(-1, 1) for _ in range(4))
        w = tuple(rng.uniform(-9, 9) for _ in range(3))
        v.state = tuple(rng.uniform(-500, 500) for _ in range(13))
        t_ms = rng.randrange(0, 2**32)
        a = tel.attitude_quaternion(t_ms, Sensors(q, w, (0.0, 0.0, 0.0)))
        b = ref.attitude_quaternion_encode(t_ms, *q, *w).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert a == b, k
        st, o = v.state, v.spec.local_origin_ned_m
        a = tel.local_position_ned(t_ms)
        b = ref.local_position_ned_encode(t_ms, st[0] - o[0], st[1] - o[1], st[2] - o[2], *st[3:6]).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert a == b, k


def test_framing_and_decoding_match_pymavlink_on_random_payloads_with_and_without_fastcrc(monkeypatch):
    """pack_v2 (one CRC call per frame, D124) against pymavlink for random field values, payloads
    that end in zeros or are all zeros, and every sequence wrap; the decoder reads them back. The
    same with the pure-Python CRC (no fastcrc installed)."""
    import random

    from rdv_mav.mavlink import dialect as d
    from rdv_mav.mavlink import fastcodec

    rng = random.Random(21)
    for fast in (True, False):
        if not fast:
            monkeypatch.setattr(fastcodec, "_mcrf4xx", None)
        a, b = d.MAVLink(None, 7, 191), d.MAVLink(None, 7, 191)
        dec = fastcodec.FastDecoder([d.MAVLink_set_attitude_target_message, d.MAVLink_system_time_message])
        for k in range(600):
            zeros = k % 5 == 0
            q = [0.0] * 4 if zeros else [rng.uniform(-1, 1) for _ in range(4)]
            args = (0 if zeros else rng.randrange(2**32), 0 if zeros else rng.randrange(256), 0 if k % 3 else 1,
                    0 if zeros else rng.randrange(256), q, *([0.0] * 4 if zeros else [rng.uniform(-5, 5) for _ in range(4)]))  # fmt: skip
            want = a.set_attitude_target_encode(*args).pack(a)
            a.seq = (a.seq + 1) % 256
            got = fastcodec.FastEncoder(d.MAVLink_set_attitude_target_message).pack(
                b, args[0], *args[4], *args[5:], args[1], args[2], args[3])
            assert got == want, (fast, k)
            r = dec.decode(got)
            assert r is not None and r[0] == "SET_ATTITUDE_TARGET" and r[1][0] == args[0] and r[2:] == (7, 191)
            unix, boot = (0, 0) if zeros else (rng.randrange(2**64), rng.randrange(2**32))
            want = a.system_time_encode(unix, boot).pack(a)
            a.seq = (a.seq + 1) % 256
            assert pack_system_time(b, unix, boot) == want, (fast, k)
            assert dec.decode(want) is not None and dec.decode(want)[1] == (unix, boot)  # type: ignore[index]
            bad = bytearray(want)
            bad[-2] ^= 0x40
            assert dec.decode(bytes(bad)) is None
