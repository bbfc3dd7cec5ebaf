"""Bad input never stops the SITL: garbage, bad CRCs, unknown ids, wrong targets, NaN/inf/huge
setpoint fields at every port, while a well-behaved client keeps flying vehicle 1."""

from __future__ import annotations

import math
import random
import socket
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from tests.sitl_harness import client, command, drain, sitl, stream_setpoints, wait

HOVER = 2.0 * 9.80665 / 40.0


def _crc(buf: bytes, extra: int) -> int:
    crc = mavlink.x25crc(buf[1:])
    crc.accumulate(bytes([extra]))
    return crc.crc


def unknown_id_packet(seq: int) -> bytes:
    """A well-formed MAVLink 2 frame with a message id no dialect here defines."""
    payload = b"\x01\x02\x03\x04"
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, 200, 1, 42424 & 0xFFFF, 42424 >> 16)
    body = hdr + payload
    return body + struct.pack("<H", _crc(body, 0))


def bad_packets(rng: random.Random, sysid: int) -> list[bytes]:
    m = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    nan, inf = float("nan"), float("inf")
    out = []
    for v in (nan, inf, -inf, 1e30):
        out.append(m.set_attitude_target_encode(0, sysid, 1, 128, [0, 0, 0, 0], v, 0, 0, 0.5).pack(m))
        out.append(m.set_attitude_target_encode(0, sysid, 1, 128, [0, 0, 0, 0], 0, 0, 0, v).pack(m))
        out.append(m.set_actuator_control_target_encode(0, 0, sysid, 1, [v, 0, 0, 0.5, 0, 0, 0, 0]).pack(m))
        out.append(m.command_long_encode(sysid, 1, 400, 0, v, v, v, v, v, v, v).pack(m))
        out.append(m.command_long_encode(sysid, 1, 176, 0, 1, v, v, 0, 0, 0, 0).pack(m))
        out.append(m.command_long_encode(sysid, 1, 511, 0, v, v, 0, 0, 0, 0, 0).pack(m))
        out.append(m.param_set_encode(sysid, 1, b"COM_OF_LOSS_T", v, 9).pack(m))
    out.append(m.set_attitude_target_encode(0, sysid, 1, 128, [0, 0, 0, 0], 0, 0, 0, 1.5).pack(m))  # thrust > 1
    out.append(m.set_attitude_target_encode(0, sysid, 1, 0, [0, 0, 0, 0], 0, 0, 0, 0.5).pack(m))  # attitude mode
    out.append(m.set_attitude_target_encode(0, 77, 1, 128, [0, 0, 0, 0], 0, 0, 0, 0.0).pack(m))  # wrong target
    out.append(m.command_long_encode(77, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(m))  # force-disarm, other system
    out.append(m.set_actuator_control_target_encode(0, 3, sysid, 1, [0] * 8).pack(m))  # unsupported group
    good = m.set_attitude_target_encode(0, sysid, 1, 128, [0, 0, 0, 0], 0, 0, 0, 0.0).pack(m)
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF  # bad CRC
    out.append(bytes(corrupt))
    out.append(good[: len(good) // 2])  # truncated
    out.append(unknown_id_packet(rng.randrange(256)))
    for _ in range(40):
        out.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))  # garbage
        b = bytearray(good)
        b[rng.randrange(len(b))] = rng.randrange(256)  # one byte flipped
        out.append(bytes(b))
    return out


def test_fuzz_every_port_while_a_client_flies(tmp_path):
    rng = random.Random(1234)
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        c = client(sp.offboard)
        fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            assert wait(c, "HEARTBEAT", 3.0)
            assert command(c, 1, 400, 1) == 0
            stream_setpoints(c, 1, HOVER, 1.2)
            assert command(c, 1, 176, 1, 6, 0) == 0
            # vehicle 1 keeps flying offboard while every port takes bad input
            for _round in range(3):
                for i in range(sp.n):
                    for pkt in bad_packets(rng, i + 1):
                        fuzz.sendto(pkt, ("127.0.0.1", sp.bind + i))
                stream_setpoints(c, 1, HOVER, 0.3)
            hb = wait(c, "HEARTBEAT", 2.0)
            assert hb is not None and hb.custom_mode == 393216 and hb.base_mode & 128  # still armed, OFFBOARD
            assert command(c, 1, 512, 148) == 0  # still serving commands
            assert wait(c, "LOCAL_POSITION_NED", 1.0) is not None
        finally:
            fuzz.close()
            c.close()
        assert sp.stop() == 0
    s = sp.summary()
    for v in s["vehicles"]:
        cnt = v["counters"]
        assert cnt["rx_bad_data"] > 0 and cnt["rx_unknown_msgid"] > 0 and cnt["rx_other_target"] >= 6
        assert cnt["setpoints_nonfinite"] >= 12 and cnt["setpoints_out_of_range"] >= 3
        assert cnt["setpoints_unsupported"] >= 3
        assert v["nan_steps_rejected"] == 0
        assert all(math.isfinite(x) for part in v["final_state"].values() for x in part)
        if v["vehicle"] == 1:
            assert v["failsafe_events"] == 0  # NaN PARAM_SETs did not break COM_OF_LOSS_T
        assert v["armed"] is (v["vehicle"] == 1)  # the fuzzed force-disarm for system 77 did nothing
    assert s["vehicles"][0]["mode"] == "OFFBOARD"


def test_lockstep_over_udp_waits_for_the_client_and_counts_lost_ticks(tmp_path):
    """One real client answers lockstep ticks over UDP; when it stops answering, the world goes on."""
    with sitl(tmp_path, "disturbances.enabled=false", "vehicles=[{position_m=[0,0,0], quaternion_wxyz=[1,0,0,0]}, "
              "{position_m=[1,0,0], quaternion_wxyz=[1,0,0,0]}]", "graph.edges=[[1,2]]", "graph.weights=[1.0]",
              "sitl.lockstep_timeout_s=0.3", clock="lockstep", n=2, extra=("--duration", "3.6")) as sp:  # fmt: skip
        cs = [client(sp.offboard + i) for i in range(2)]
        try:
            for i, c in enumerate(cs):
                assert wait(c, "HEARTBEAT", 3.0)
                assert command(c, i + 1, 400, 1) == 0
            t_end = time.monotonic() + 1.3
            while time.monotonic() < t_end:
                for i, c in enumerate(cs):
                    c.mav.set_attitude_target_send(0, i + 1, 1, 128, [0, 0, 0, 0], 0, 0, 0, HOVER)
                time.sleep(0.02)
            for i, c in enumerate(cs):
                drain(c)  # PX4's default streams piled up while only sending
                c.mav.set_attitude_target_send(0, i + 1, 1, 128, [0, 0, 0, 0], 0, 0, 0, HOVER)
                assert command(c, i + 1, 176, 1, 6, 0) == 0
            # answer 2 s of ticks from both, then only from vehicle 1
            answered = 0
            reads = []  # when vehicle 1's client read each tick
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and sp.proc.poll() is None:
                for i, c in enumerate(cs):
                    m = c.recv_match(type="SYSTEM_TIME", blocking=True, timeout=0.2)
                    if m is None:
                        continue
                    if i == 0:
                        reads.append(time.monotonic())
                    if i == 1 and answered > 500:
                        continue  # vehicle 2's controller went silent
                    c.mav.set_attitude_target_send(m.time_boot_ms, i + 1, 1, 128, [0, 0, 0, 0], 0, 0, 0, HOVER)
                    if i == 0:
                        answered += 1
            assert sp.proc.wait(30) == 0
        finally:
            for c in cs:
                c.close()
    s = sp.summary()
    assert s["exit_reason"] == "duration reached" and s["scenario_time_s"] >= 3.6 - 1e-6
    v1, v2 = s["vehicles"]
    # the answering client loses a tick only if this test process stalls for a whole lockstep_timeout_s
    # (0.3 s; it was 0.05 s, which a loaded machine's scheduler does not promise)
    assert v1["counters"]["lockstep_lost_setpoints"] <= 5
    # the SITL waited for the silent client: MISSES_BEFORE_GIVING_UP (3) ticks of lockstep_timeout_s
    # each, so some 4 consecutive reads of vehicle 1's client span >= 0.9 s (a lower bound: holds
    # under load; vehicle 1 reads tick k - 1 before the SITL sends tick k). A SITL that did not
    # wait passed the counts above whenever this client kept up
    spans = [b - a for a, b in zip(reads, reads[4:])]
    assert spans and max(spans) >= 3 * 0.3 - 0.01, max(spans, default=None)
    assert v2["counters"]["lockstep_lost_setpoints"] > 200  # ~250 ticks after it stopped answering
    assert v2["failsafe_events"] == 1  # its autopilot's own failsafe took over (PX4: 1.4 s of silence)
