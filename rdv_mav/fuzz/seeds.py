"""Seed inputs: valid frames of every message each handler handles, in plausible sequences, for
every harness set-up worth starting from. ``python -m rdv_mav.fuzz seeds`` writes them to
tests/fuzz_corpus/<entry>/seed-*.bin (committed; the suite replays them)."""

from __future__ import annotations

import math

from rdv_mav.fuzz import common as C
from rdv_mav.fuzz.sequence import Chunk, Sequence, encode
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.lockstep import LOCKSTEP_EPOCH_US
from rdv_mav.mavlink.signing import Signer


class Sender:
    """Packs (and with a key, signs) frames as one system/component would."""

    def __init__(self, sysid: int, compid: int, key: bytes | None, clock_us) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signer = Signer(key, 0, clock_us) if key is not None else None

    def __call__(self, msg) -> bytes:
        data = msg.pack(self.mav)
        return self.signer.sign(data) if self.signer is not None else data


def _meta(addr: int = 0, tick: bool = False, advance_4ms: int = 0) -> int:
    return (addr & 3) | (4 if tick else 0) | (min(advance_4ms, 31) << 3)


# --- the bridge's autopilot link (what a SITL / PX4 / ArduPilot sends it) -----------------------
def autopilot_frames(snd: Sender, t_ms: int, ardu: bool) -> list[bytes]:
    m = mavlink
    custom = 4 if ardu else 6 << 16
    ap = 3 if ardu else 12
    return [
        snd(m.MAVLink_heartbeat_message(2, ap, 129 | 128, custom, 4, 3)),
        snd(m.MAVLink_system_time_message(1_767_225_600_000_000 + t_ms * 1000, t_ms)),
        snd(m.MAVLink_attitude_quaternion_message(t_ms, 0.99, 0.01, -0.02, 0.1, 0.01, 0.02, -0.01, [0.0] * 4)),
        snd(m.MAVLink_local_position_ned_message(t_ms, 0.5, 9.5, -5.0, 0.1, -0.2, 0.0)),
        snd(m.MAVLink_command_ack_message(511, 0, 0, 0, 2, 191)),
        snd(m.MAVLink_command_ack_message(400, 0, 0, 0, 2, 191)),
        snd(m.MAVLink_command_ack_message(176, 4, 0, 0, 2, 191)),
        snd(m.MAVLink_command_ack_message(512, 0, 0, 0, 2, 191)),
        snd(m.MAVLink_statustext_message(2, b"Arming denied: offboard signal lost", 0, 0)),
        snd(m.MAVLink_timesync_message(0, 123456789)),
        snd(m.MAVLink_timesync_message(987654321, 123456789)),
        snd(m.MAVLink_gps_global_origin_message(436629000, -793957000, 150000, 0)),
        snd(m.MAVLink_param_value_message(b"MPC_THR_HOVER", 0.49, 9, 100, 3)),
        snd(m.MAVLink_highres_imu_message(t_ms * 1000, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1013.0, 0.0, 100.0, 20.0, 0x1FFF)),
        snd(m.MAVLink_heartbeat_message(2, ap, 129, 4 << 16 | 3 << 24 if not ardu else 5, 4, 3)),  # HOLD / LOITER
        snd(m.MAVLink_heartbeat_message(2, ap, 129 | 128, custom, 5, 3)),  # CRITICAL: the autopilot's failsafe
        snd(m.MAVLink_heartbeat_message(2, ap, 0, custom, 8, 3)),  # POWEROFF
        snd(m.MAVLink_radio_status_message(200, 190, 100, 50, 40, 0, 0)),
    ]


def neighbour_frame(snd: Sender, vid: int, t_us: int, seq: int, pos, u: float = 19.6) -> bytes:
    return snd(mavlink.MAVLink_rdv_neighbour_state_message(t_us, seq, pos[0], pos[1], pos[2], 0.1, 0.0, 0.0,
                                                           [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, u, 0.0, vid, 1))  # fmt: skip


def bridge_seeds(neighbour_path: bool) -> dict[str, bytes]:
    out = {}
    variants = [0, 1, 16, 17, 20, 21, 24, 25, 48, 49, 18, 19, 23, 31] if not neighbour_path else [1, 3, 5, 7, 21, 23]
    for flags in variants:
        realtime = bool(flags & 1) or neighbour_path
        signed = bool(flags & 2)
        ardu = bool(flags & 8)
        clock = {"t": 0}
        base = C.T0_US if realtime else LOCKSTEP_EPOCH_US + 1_000_000
        ck = lambda base=base, clock=clock: base + clock["t"]  # noqa: E731
        ap = Sender(2, 1, C.autopilot_key(2) if signed else None, ck)
        n1 = Sender(1, 1, C.neighbour_key(1) if signed else None, ck)
        n3 = Sender(3, 1, C.neighbour_key(3) if signed else None, ck)
        s = Sequence(flags)
        for k in range(6):
            clock["t"] = 4000 * 5 * k
            t_ms = 1000 + 20 * k
            stamp = (C.T0_US + clock["t"]) if realtime else 1000 * t_ms
            nb = [neighbour_frame(n1, 1, stamp, k, (10.0, 0.0, -5.0)), neighbour_frame(n3, 3, stamp, k, (0.0, 0.0, -5.0))]
            if neighbour_path:
                s.chunks += [Chunk(_meta(2, False, 5), nb[0]), Chunk(_meta(3, True, 0), nb[1])]
                continue
            frames = autopilot_frames(ap, t_ms, ardu)
            pick = frames[:4] if k < 4 else frames[4 + (k - 4) * 7 : 11 + (k - 4) * 7]
            if not realtime:
                pick = pick + nb  # lockstep: the SITL's radio relays the neighbours on the autopilot link
            s.chunks.append(Chunk(_meta(0, True, 5), b"".join(pick) if not realtime else pick[0]))
            s.chunks += [Chunk(_meta(0, k % 2 == 0, 0), f) for f in pick[1:]] if realtime else []
        out[f"seed-flags{flags:02x}"] = encode(s)
    # every handled message once, unsigned, from the autopilot's address, lockstep and realtime
    for flags in (16, 17):
        ap = Sender(2, 1, None, lambda: 0)
        s = Sequence(flags, [Chunk(_meta(0, True, 1), f) for f in autopilot_frames(ap, 1100, False)])
        out[f"seed-all-{flags:02x}"] = encode(s)
    # the attacks of issue 12's table, as the starting point for their variants
    hostile = Sender(2, 1, None, lambda: 0)
    att = [
        hostile(mavlink.MAVLink_heartbeat_message(2, 12, 129 | 128, 4 << 16 | 3 << 24, 4, 3)),  # HOLD from elsewhere
        hostile(mavlink.MAVLink_attitude_quaternion_message(1500, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4)),
        neighbour_frame(Sender(1, 1, None, lambda: 0), 1, C.T0_US + 3_600_000_000, 2**32 - 1, (1e300, 0, 0), 3e38),
        b"\xfe\x09\x00\x02\x01\x00" + bytes(9) + b"\x00\x00",  # MAVLink 1 heartbeat, CRC wrong
        bytes(range(256)) * 8,  # 2 kB of garbage
    ]
    addr = 2 if neighbour_path else 1
    out["seed-table-attacks"] = encode(Sequence(17 if not neighbour_path else 1, [Chunk(_meta(addr, True, 2), a) for a in att]))
    return out


# --- the SITL (what a bridge / ground station sends it) ---------------------------------------
class _Raw(bytes):
    """Already a frame (packed by another sender): passed through as is."""


class _Lazy(dict):
    """name -> frame, each packed (and signed: one signing timestamp) only when asked for."""

    def __missing__(self, name):
        return self.make[name]()


def sitl_frames(snd: Sender, t_ms: int, ardu: bool, thrust: float = 0.5) -> dict[str, bytes]:
    """What a bridge (``snd``) sends a SITL, by name; each frame packed when first asked for."""
    out = _Lazy()
    out.make = {k: (lambda v=v: (lambda x: bytes(x) if isinstance(x, _Raw) else snd(x))(v()))
                for k, v in _sitl_messages(snd, t_ms, ardu, thrust).items()}
    return out


def _sitl_messages(snd: Sender, t_ms: int, ardu: bool, thrust: float) -> dict:
    m = mavlink
    return {
        "setpoint": lambda: m.MAVLink_set_attitude_target_message(t_ms, 2, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust),
        "actuator": lambda: m.MAVLink_set_actuator_control_target_message(t_ms * 1000, 0, 2, 1, [0.1, -0.1, 0.0, thrust, 0, 0, 0, 0]),
        "interval": lambda: m.MAVLink_command_long_message(2, 1, 511, 0, 31, 4000, 0, 0, 0, 0, 0),
        "request": lambda: m.MAVLink_command_long_message(2, 1, 512, 0, 49, 0, 0, 0, 0, 0, 0),
        "caps": lambda: m.MAVLink_command_long_message(2, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0),
        "mode": lambda: m.MAVLink_command_long_message(2, 1, 176, 0, 1, 4 if ardu else 6, 0, 0, 0, 0, 0),
        "arm": lambda: m.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        "disarm": lambda: m.MAVLink_command_long_message(2, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
        "land": lambda: m.MAVLink_command_long_message(2, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0),
        "takeoff": lambda: m.MAVLink_command_int_message(2, 1, 0, 22, 0, 0, 0, 0, 0, 0, 0, 0, 5.0),
        "param_list": lambda: m.MAVLink_param_request_list_message(2, 1),
        "param_read": lambda: m.MAVLink_param_request_read_message(2, 1, b"MPC_THR_HOVER", -1),
        "param_set": lambda: m.MAVLink_param_set_message(2, 1, b"MPC_THR_HOVER", 0.45, 9),
        "timesync": lambda: m.MAVLink_timesync_message(0, 5555),
        "heartbeat": lambda: m.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
        "neighbour": lambda: _Raw(neighbour_frame(Sender(snd.mav.srcSystem, 191, None, lambda: 0), 2, t_ms * 1000, t_ms, (0.0, 10.0, -5.0))),
    }


def sitl_seeds() -> dict[str, bytes]:
    out = {}
    for flags in (0, 1, 2, 3, 4, 5, 6, 7):
        signed, ardu = bool(flags & 1), bool(flags & 2)
        clock = {"t": 0}
        snd = Sender(2, 191, C.autopilot_key(2) if signed else None, lambda clock=clock: LOCKSTEP_EPOCH_US + clock["t"])
        s = Sequence(flags)
        names = ["interval", "setpoint", "setpoint", "mode", "setpoint", "arm", "setpoint", "actuator", "param_list",
                 "param_read", "param_set", "timesync", "heartbeat", "request", "caps", "neighbour", "takeoff",
                 "setpoint", "land", "disarm"]  # fmt: skip
        for k, name in enumerate(names):
            clock["t"] = 4000 * k
            s.chunks.append(Chunk(_meta(0, False, 1), sitl_frames(snd, 4 * k, ardu)[name]))
        out[f"seed-flags{flags:02x}"] = encode(s)
    snd = Sender(200, 1, None, lambda: 0)  # the table's hostile ground station
    f = sitl_frames(snd, 100, False)
    out["seed-table-attacks"] = encode(Sequence(4, [Chunk(_meta(2, False, 2), f[n]) for n in ("disarm", "land", "setpoint")]))
    return out


# --- the link proxy, the tlog reader, the config reader --------------------------------------
def proxy_seeds() -> dict[str, bytes]:
    snd = Sender(2, 1, None, lambda: 0)
    frames = list(autopilot_frames(snd, 1000, False))
    out = {}
    for flags in (0, 0x11, 0x22, 0x44, 0x88, 0xFF, 0x5A):
        s = Sequence(flags, [Chunk((k * 37) & 0xFF, frames[k % len(frames)]) for k in range(20)])
        out[f"seed-flags{flags:02x}"] = encode(s)
    return out


def tlog_seeds() -> dict[str, bytes]:
    snd = Sender(2, 1, None, lambda: 0)
    ap = autopilot_frames(snd, 1000, False)
    sig = Sender(2, 1, C.autopilot_key(2), lambda: LOCKSTEP_EPOCH_US)
    recs = ap + autopilot_frames(sig, 1020, False)[:4] + [b"\xfe\x09\x00\x02\x01\x00" + bytes(11)]
    out = {"seed-records": encode(Sequence(0, [Chunk(k & 0xFF, r) for k, r in enumerate(recs)]))}
    out["seed-truncated"] = encode(Sequence(1, [Chunk(3, r) for r in recs[:5]] + [Chunk(9, recs[5][:7])]))
    return out


def stream_seeds() -> dict[str, bytes]:
    """What a serial or TCP autopilot link carries: the autopilot's frames, signed and unsigned, a
    MAVLink 1 frame; clean, cut at odd places, and with line noise between frames."""
    ap = autopilot_frames(Sender(2, 1, None, lambda: 0), 1000, False)
    sig = autopilot_frames(Sender(2, 1, C.autopilot_key(2), lambda: LOCKSTEP_EPOCH_US), 1020, True)[:6]
    v1 = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    hb1 = mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(v1)
    frames = ap + sig + [hb1]
    out = {"seed-clean": encode(Sequence(0, [Chunk(0, f) for f in frames[:16]]))}
    blob = b"".join(frames)
    cuts = [blob[k : k + 37] for k in range(0, min(len(blob), 37 * 16), 37)]  # reads that cut frames anywhere
    out["seed-cut"] = encode(Sequence(0, [Chunk(0, c) for c in cuts]))
    noisy = [Chunk(m, f) for m, f in zip((1, 2, 4, 0, 8, 3, 5, 0, 6, 0, 1, 4), frames)]
    out["seed-noise"] = encode(Sequence(0, noisy))
    out["seed-bytewise-small-buffer"] = encode(Sequence(4 | 2, [Chunk(0, f) for f in frames[:8]]))
    return out


def config_seeds() -> dict[str, bytes]:
    import glob

    root = C.PAPER.parent
    out = {}
    for p in sorted(glob.glob(str(root / "*.toml"))):
        text = open(p, "rb").read()
        name = p.rsplit("/", 1)[-1][:-5]
        out[f"seed-{name}"] = encode(Sequence(0, [Chunk(0, text)]))
    text = C.PAPER.read_bytes()
    sets = [b"controller.output_mode=\"rate\"", b"bridge.max_rate_radps=1e309", b"sitl.autopilot=\"ardupilot\"",
            b"scenario.seed=3", b"vehicles.2.system_id=9"]  # fmt: skip
    out["seed-paper-overrides"] = encode(Sequence(1, [Chunk(0, text)] + [Chunk(1, s) for s in sets]))
    out["seed-small"] = encode(Sequence(0, [Chunk(0, _small_config())]))
    return out


def _small_config() -> bytes:
    from rdv_mav.scenarios.toml_out import dumps

    raw = C.base_raw()
    raw["bridge"] = {"max_rate_radps": 4.0, "signing_key_dir": "keys", "autopilot": "px4"}
    raw["sitl"] = {"autopilot": "px4", "physics_rate_hz": 1000.0}
    raw["controller"]["k_q_Nm"] = math.pi
    return dumps(raw).encode()


def all_seeds() -> dict[str, dict[str, bytes]]:
    return {
        "sitl": sitl_seeds(),
        "bridge_autopilot": bridge_seeds(False),
        "bridge_neighbour": bridge_seeds(True),
        "link_proxy": proxy_seeds(),
        "tlog_reader": tlog_seeds(),
        "config_reader": config_seeds(),
        "stream_parser": stream_seeds(),
    }

