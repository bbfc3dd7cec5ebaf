"""What the harnesses share: the fuzz scenario, fixed signing keys, checked decoding of what a
handler sends, and :class:`Violation` (a property broke: the fuzzer reports it as a crash)."""

from __future__ import annotations

import atexit
import hashlib
import math
import os
import shutil
import struct
import tempfile
from functools import lru_cache
from pathlib import Path

from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import msgid_v2, split_frames
from rdv_mav.mavlink.signing import IFLAG_SIGNED, SIGNATURE_LEN, crc_x25

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper_table1.toml"
N_VEHICLES = 3  # vehicles 1-2-3 of the paper's path graph: the bridge under test is vehicle 2 (two neighbours)
MAX_FRAME = 280  # the longest MAVLink 2 frame (signed, 255-byte payload)
T0_US = 1_767_230_000_000_000  # the realtime harness's virtual Unix clock starts here (µs)

MSG_SET_ATTITUDE_TARGET = mavlink.MAVLink_set_attitude_target_message.id
MSG_SET_ACTUATOR_CONTROL_TARGET = mavlink.MAVLink_set_actuator_control_target_message.id
MSG_RDV_NEIGHBOUR_STATE = mavlink.MAVLink_rdv_neighbour_state_message.id


class Violation(AssertionError):
    """A property the harness checks did not hold (the fuzzer reports it like a crash)."""


def neighbour_key(vehicle_id: int) -> bytes:
    """The fuzz harness's fixed key of vehicle ``vehicle_id``'s neighbour messages to the bridge under
    test, vehicle 2 (``linkJ-2.key``; for vehicle 2 itself, its links to 1 and 3), known to the mutator
    so that it can re-sign what it edits; never a real key."""
    return hashlib.sha256(b"rdv-mav fuzz neighbour %d" % vehicle_id).digest()


def autopilot_key(vehicle_id: int) -> bytes:
    return hashlib.sha256(b"rdv-mav fuzz autopilot %d" % vehicle_id).digest()


@lru_cache(maxsize=1)
def key_dir() -> str:
    """A private folder with the fixed keys (mode 0600), made once per process."""
    d = Path(tempfile.mkdtemp(prefix="rdv-fuzz-keys-"))
    atexit.register(shutil.rmtree, d, True)
    files = [(f"autopilot{j}.key", autopilot_key(j)) for j in range(1, N_VEHICLES + 1)]
    files += [(f"link{j}-2.key", neighbour_key(j)) for j in (1, 3)] + [(f"link2-{j}.key", neighbour_key(2)) for j in (1, 3)]
    for name, key in files:
        fd = os.open(d / name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.write(fd, key)
        os.close(fd)
    return str(d)


def base_raw() -> dict:
    """The paper's scenario cut to vehicles 1-2-3 (path graph), as a raw TOML table."""
    from rdv_mav.config import read_toml_file

    raw = read_toml_file(PAPER)
    raw["vehicles"] = raw["vehicles"][:N_VEHICLES]
    raw["graph"] = {"edges": [[1, 2], [2, 3]], "weights": [1.0, 1.0]}
    for table, key in (("bridge", "peer_hosts"),):
        if isinstance(raw.get(table, {}).get(key), list):
            raw[table][key] = raw[table][key][:N_VEHICLES]
    return raw


def key_for_frame(frame) -> bytes | None:
    """The key a genuine sender would sign ``frame`` (rdv_mav.fuzz.frames.Frame) with."""
    if not 1 <= frame.sysid <= N_VEHICLES:
        return None
    if frame.msgid == MSG_RDV_NEIGHBOUR_STATE:
        return neighbour_key(frame.sysid)
    return autopilot_key(frame.sysid)


def decode_sent(data: bytes) -> list[tuple[int, tuple, int, int]]:
    """Every frame of a datagram a handler sent, as ``(msgid, values, sysid, compid)``; a handler
    must only ever send whole, CRC-valid frames of messages it knows."""
    frames = split_frames(data)
    if not frames:
        raise Violation(f"sent a datagram that is not whole MAVLink 2 frames: {data[:24].hex()} ({len(data)} bytes)")
    out = []
    for f in frames:
        plen = f[1]
        msgid = msgid_v2(f)
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None:
            raise Violation(f"sent a frame of unknown message id {msgid}")
        n = 10 + plen
        if len(f) != n + 2 + (SIGNATURE_LEN if f[2] & IFLAG_SIGNED else 0):
            raise Violation(f"sent a frame of the wrong length ({cls.msgname})")
        crc = crc_x25(bytes(f[1:n]) + bytes((cls.crc_extra,)))
        if crc != f[n] | (f[n + 1] << 8):
            raise Violation(f"sent {cls.msgname} with a bad CRC")
        s = struct.Struct(cls.unpacker.format)
        out.append((msgid, s.unpack(bytes(f[10:n]).ljust(s.size, b"\0")[: s.size]), f[5], f[6]))
    return out


def all_finite(values) -> bool:
    return all(math.isfinite(v) for v in values if isinstance(v, float))


def check_setpoint(msgid: int, v: tuple, *, max_rate: float, thrust_min: float, thrust_max: float,
                   max_torque: float, what: str) -> None:  # fmt: skip
    """A SET_ATTITUDE_TARGET or SET_ACTUATOR_CONTROL_TARGET within the configured limits (float32
    on the wire: compared with a relative margin of 1e-6)."""
    if not all_finite(v):
        raise Violation(f"{what}: non-finite value in a sent setpoint: {v}")
    tol = 1e-6
    if msgid == MSG_SET_ATTITUDE_TARGET:  # time_boot_ms, q[4], roll, pitch, yaw, thrust, tsys, tcomp, type_mask
        rates, thrust = v[5:8], v[8]
        if max(abs(r) for r in rates) > max_rate * (1 + tol):
            raise Violation(f"{what}: body rate {rates} above the configured {max_rate} rad/s")
    elif msgid == MSG_SET_ACTUATOR_CONTROL_TARGET:  # time_usec, controls[8], group, tsys, tcomp
        torque, thrust = v[1:4], v[4]
        if max(abs(t) for t in torque) > max_torque * (1 + tol):
            raise Violation(f"{what}: torque {torque} above the configured {max_torque} N m")
    else:
        return
    if not thrust_min * (1 - tol) - tol <= thrust <= thrust_max * (1 + tol):
        raise Violation(f"{what}: thrust {thrust} outside [{thrust_min}, {thrust_max}]")
