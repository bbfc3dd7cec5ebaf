"""The receive side of the neighbour link: a datagram in, validated RDV_NEIGHBOUR_STATE samples
into the :class:`~rdv_mav.bridge.measurement.NeighbourTable`, every drop counted by reason.

Layers, cheapest first (docs/SECURITY.md): the source address (realtime: only the configured peer
address of each neighbour, ``bridge.peer_hosts[j-1]:neighbour_port_base + j - 1``), the signature
when a :class:`~rdv_mav.mavlink.signing.Verifier` is given, the message type (only
RDV_NEIGHBOUR_STATE), the CRC, the claimed sender (its vehicle id must carry its system id), and
last the table's own checks (stamp, bounds, jumps, quarantine). Pure logic on bytes: no socket, no
clock; the caller passes the receive time on the shared clock (Unix µs in realtime; lockstep:
simulated µs, the clock the neighbour stamps are on).
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Mapping, Sequence
from typing import cast

from rdv_mav.bridge.measurement import NeighbourSample, NeighbourTable
from rdv_mav.geometry import Quat, Vec3
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import msgid_v2, split_frames
from rdv_mav.mavlink.signing import IFLAG_SIGNED, LOCKSTEP_FUTURE_WINDOW, SIGNATURE_LEN, Verifier, crc_x25

_NB = mavlink.MAVLink_rdv_neighbour_state_message
_NB_ID = _NB.id
_NB_EXTRA = bytes((_NB.crc_extra,))
_NB_STRUCT = struct.Struct(_NB.unpacker.format)
_NB_SIZE = _NB_STRUCT.size
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
_Q_IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)
DROP_REASONS = ("wrong_source", "not_mavlink2", "not_neighbour_message", "bad_crc", "wrong_sender", "signature")


def peer_addresses(peer_hosts: Sequence[str], neighbour_port_base: int, vehicle_ids: Sequence[int]) -> dict[int, tuple[str, int]]:
    """Vehicle id -> the (IPv4 address, port) its bridge sends from (= where it listens):
    ``bridge.peer_hosts[j-1]``, resolved once, and ``neighbour_port_base + j - 1``."""
    out: dict[int, tuple[str, int]] = {}
    for j in vehicle_ids:
        host, port = peer_hosts[j - 1], neighbour_port_base + j - 1
        try:
            # an AF_INET sockaddr is (address, port)
            ip = cast(str, socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0])
        except OSError as e:
            raise ValueError(f"bridge.peer_hosts[{j - 1}] = {host!r}: cannot resolve it ({e}); give an IPv4 address "
                             "or a name this machine resolves") from None  # fmt: skip
        out[j] = (ip, port)
    return out


class NeighbourLink:
    """Validates neighbour datagrams for one bridge.

    Args:
        table: where accepted samples go (its ``limits`` do the value checks).
        system_ids: MAVLink system id of vehicle ``j`` at index ``j - 1`` (the scenario's vehicles).
        peers: vehicle id -> expected source address (realtime). ``None``: no address check
            (lockstep, where the SITL's radio is the only path and the autopilot link's address
            lock applies).
        verifier: checks signatures (keys by system id) when signing is on.
        verifier_epoch_us: added to ``rx_us`` for the verifier, whose clock is Unix µs: 0 in
            realtime; in lockstep the bridge's fixed epoch (the neighbour stamps are simulated µs
            from 0, the signing timestamps that epoch plus simulated time).
    """

    def __init__(self, table: NeighbourTable, system_ids: Sequence[int], *,
                 peers: Mapping[int, tuple[str, int]] | None = None, verifier: Verifier | None = None,
                 verifier_epoch_us: int = 0) -> None:  # fmt: skip
        self.table = table
        self.system_ids = tuple(system_ids)
        self.peer_of = None if peers is None else {addr: j for j, addr in peers.items()}
        self.verifier = verifier
        self.verifier_epoch_us = verifier_epoch_us
        if verifier is not None and verifier_epoch_us:  # lockstep: the SITL's clock jumps at the release (D101)
            verifier.future_window = LOCKSTEP_FUTURE_WINDOW
        self.drops = dict.fromkeys(DROP_REASONS, 0)
        self.accepted = 0
        # sensing.mode = "relative" (D162): only (u, u_dot), the stamp and the sequence are taken; the absolute
        # fields are replaced before the table sees them, so nothing absolute can steer (or quarantine) anything
        self.relative = False

    def source(self, addr: tuple[str, int]) -> int | None:
        """The neighbour whose configured address ``addr`` is (0 without an address check), or None
        (counted as ``wrong_source``). Cheap: call it before parsing or logging the datagram."""
        if self.peer_of is None:
            return 0
        j = self.peer_of.get(addr)
        if j is None:
            self.drops["wrong_source"] += 1
        return j

    def frames(self, data: bytes, rx_us: int, peer: int = 0) -> int:
        """The frames of one datagram that already passed the source check (``peer``: the vehicle
        id its address belongs to, 0 = any); also the path of a replay, which has no addresses."""
        frames = split_frames(data)
        if frames is None:
            self.drops["not_mavlink2"] += 1
            return 0
        n = 0
        for f in frames:
            n += self.frame(f, rx_us, peer)
        return n

    def frame(self, f: bytes, rx_us: int, peer: int = 0) -> bool:
        """One whole MAVLink 2 frame (e.g. from the SITL's radio in lockstep, ``peer`` 0)."""
        if self.verifier is not None and not self.verifier.check(f, rx_us + self.verifier_epoch_us):
            self.drops["signature"] += 1  # the reason is in verifier.rejected
            return False
        if msgid_v2(f) != _NB_ID:
            self.drops["not_neighbour_message"] += 1
            return False
        plen = f[1]
        end = 10 + plen
        if len(f) != end + 2 + (SIGNATURE_LEN if f[2] & IFLAG_SIGNED else 0) or plen > _NB_SIZE:
            self.drops["not_mavlink2"] += 1
            return False
        f = bytes(f)
        if crc_x25(f[1:end] + _NB_EXTRA) != (f[end] | (f[end + 1] << 8)):
            self.drops["bad_crc"] += 1
            return False
        v = _NB_STRUCT.unpack(f[10:end] if plen == _NB_SIZE else f[10:end].ljust(_NB_SIZE, b"\0"))
        # wire order: time_usec, x, y, z, seq, vx, vy, vz, q[4], p, q, r, u, u_dot, vehicle_id, flags
        return self.offer(f[5], v[17], v[0], v[4], (v[1], v[2], v[3]), (v[5], v[6], v[7]), (v[8], v[9], v[10], v[11]),
                          (v[12], v[13], v[14]), v[15], v[16], rx_us, peer)  # fmt: skip

    def offer(self, src_sysid: int, vid: int, t_us: int, seq: int, pos: Vec3, vel: Vec3, q: Quat, w: Vec3, u: float,
              u_dot: float, rx_us: int | None, peer: int = 0) -> bool:  # fmt: skip
        """A decoded sample (the daemon's fast decoder path): its vehicle id must be the one whose
        system id sent it (and the peer whose address it came from); then the table decides."""
        if not (1 <= vid <= len(self.system_ids)) or self.system_ids[vid - 1] != src_sysid or (peer and vid != peer):
            self.drops["wrong_sender"] += 1
            return False
        if self.relative:
            pos, vel, q, w = _ZERO3, _ZERO3, _Q_IDENTITY, _ZERO3
        ok = self.table.offer(NeighbourSample(vid, t_us, seq, pos, vel, q, w, u, u_dot), rx_us)
        self.accepted += ok
        return ok

    def counts(self) -> dict:
        """For summary.json: accepted, drops by reason, and the verifier's counts when signing."""
        out = {"accepted": self.accepted, "dropped": dict(self.drops)}
        if self.verifier is not None:
            out["signing"] = self.verifier.counts()
        return out
