"""MAVLink 2 message signing: key files, a :class:`Signer` and a :class:`Verifier` that counts
every rejection by reason.

The format is the MAVLink signing spec's (https://mavlink.io/en/guide/message_signing.html), as
pymavlink (``MAVLink_message.sign_packet``, ``MAVLink.check_signature``) and the C library
implement it, byte for byte (tests/mavlink/test_signing.py signs with pymavlink and verifies here, and
the other way round):

- a signed frame has bit 0x01 of the incompatibility flags set (the CRC covers that byte) and a
  13-byte block after the CRC: link id (1 byte), timestamp (6 bytes, little endian, units of
  10 µs since 2015-01-01 00:00 UTC), signature (6 bytes);
- ``signature = SHA-256(secret key (32 bytes) + header + payload + CRC + link id + timestamp)[:6]``;
- timestamps increase by at least 1 per frame on a link; a receiver keeps the newest one per
  stream ``(system id, component id, link id)`` and rejects anything not newer.

Keys: one per direction of each neighbour-link edge and one per operator-bridge pair (D170; the
verifier picks the key by the frame's system id, so a key lets its holder speak only as its sender,
and only to its one receiver), and one per autopilot link. Key files hold
the 32 raw bytes, mode 0600 (``rdv-mav keygen``); a key never appears in a config, log, summary
or tlog. Times here are integer Unix µs on the link's clock: Unix time in realtime; in lockstep the
bridge's fixed epoch plus simulated time, so signed lockstep runs stay byte-identical.

Where this differs from pymavlink, deliberately: the signature is checked BEFORE the stream's
timestamp is advanced (pymavlink advances it first, so one forged frame with a far-future
timestamp would lock the genuine sender's stream out); a timestamp more than
:data:`FUTURE_WINDOW` ahead of the receiver's clock is rejected as ``future`` even when the
signature is good (an insider holding the key could otherwise stamp one frame 2^47-1 and lock the
genuine sender out for the receiver's life, D101); and rejections are counted by reason
(pymavlink lumps them into ``badsig_count``/``reject_count``).

Key storage never ends a flight (D105): the timestamp file is written through a unique temporary
file in the key folder, and a failed write is counted (:attr:`Signer.save_errors`), logged and
retried, never raised into the caller's loop. A realtime signer holds an exclusive lock on its key
(``<key>.lock``, :class:`KeyLock`) for its life: a second process signing with the same key would
reuse timestamps, so it is refused at start with the holder's pid.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import logging
import os
import secrets
import struct
import tempfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.fastcodec import msgid_v2

KEY_LEN = 32
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
MAVLINK_EPOCH_UNIX_US = 1_420_070_400 * 1_000_000  # 2015-01-01 00:00 UTC
TS_PER_S = 100_000  # signing timestamps are in 10 µs units
NEW_STREAM_WINDOW = 60 * TS_PER_S  # a new stream more than a minute behind our clock is stale (spec, pymavlink)
REORDER_WINDOW = TS_PER_S  # an old timestamp within 1 s of the stream's newest: counted as reordered
# a timestamp this far ahead of the receiver's clock is "future" (D101): realtime, the senders' clocks
# are NTP-synchronised to a few ms (the neighbour link already assumes 50 ms); lockstep, every clock is
# the SITL's and bridges are one lockstep round (4 ms) apart, up to ~0.1 s before the release. Half a
# second covers both with room, and is the most a forged in-window frame can lock a genuine stream out.
FUTURE_WINDOW = TS_PER_S // 2
# lockstep: the SITL's clock jumps to the release time (sitl.lockstep_release_s) and a bridge's clock
# follows only at its next telemetry, so a neighbour's first frames after the jump are seconds ahead
# of it; a minute of simulated time still refuses the 2^47-1 stamp of an insider (D101)
LOCKSTEP_FUTURE_WINDOW = 60 * TS_PER_S
SAVE_EVERY_S = 30.0  # the spec asks for at least once a minute
SAVE_RETRY_S = 1.0  # a failed timestamp save is retried after this much of the signer's time
MSG_RADIO_STATUS = 109  # the one message accepted unsigned (radios inject it; spec)
MSG_SETUP_SIGNING = 256  # never accepted from the network, signed or not
REJECT_REASONS = ("mavlink1", "not_mavlink2", "truncated", "unsigned", "setup_signing", "unknown_key",
                  "bad_signature", "impersonation", "future", "replayed", "reordered", "duplicate",
                  "stale_stream")  # fmt: skip
log = logging.getLogger(__name__)

_TS = struct.Struct("<Q")
_CRC_LINK = struct.Struct("<HB")
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)  # the C CRC pymavlink uses when fastcrc is installed


def crc_x25(data: bytes) -> int:
    """X.25 CRC (CRC-16/MCRF4XX) of ``data``, as pymavlink's ``x25crc`` (one C call with fastcrc)."""
    return _mcrf4xx(data, 0xFFFF) if _mcrf4xx is not None else mavlink.x25crc(data).crc


_EXTRA = {msgid: bytes((cls.crc_extra,)) for msgid, cls in mavlink.mavlink_map.items()}  # built once


def _crc_extra(msgid: int) -> bytes:
    e = _EXTRA.get(msgid)
    if e is None:
        raise ValueError(f"message id {msgid} is not in the rdv-mav dialect: its CRC extra is unknown")
    return e


class KeyFileError(Exception):
    """A key file that is missing, of the wrong size or readable by others."""


def resolve_key_dir(config_source: str, key_dir: str) -> Path | None:
    """The key folder named by a config (``bridge.signing_key_dir``), relative to the config
    file's folder; None when it is empty (signing off)."""
    if not key_dir:
        return None
    d = Path(key_dir).expanduser()
    if not d.is_absolute() and config_source and Path(config_source).parent.exists():
        d = Path(config_source).parent / d
    return d


def link_key_path(key_dir: str | Path, sender: int, receiver: int) -> Path:
    """The key vehicle ``sender`` (1-based) signs its neighbour-link frames to vehicle ``receiver`` with:
    one key per direction of each graph edge, held by those two bridges only (D170)."""
    return Path(key_dir) / f"link{sender}-{receiver}.key"


def autopilot_key_path(key_dir: str | Path, vehicle_id: int) -> Path:
    """The key of vehicle ``vehicle_id``'s autopilot link (bridge and autopilot/SITL both hold it)."""
    return Path(key_dir) / f"autopilot{vehicle_id}.key"


def operator_key_path(key_dir: str | Path, vehicle_id: int) -> Path:
    """The key ``rdv-mav land`` signs its land-all request to bridge ``vehicle_id`` with (that bridge and the
    operator hold it; docs/phases.md, D170)."""
    return Path(key_dir) / f"operator{vehicle_id}.key"


OLD_LAYOUT_GLOBS = ("vehicle*.key", "operator.key")  # one key per sender, before D170


def old_layout_files(key_dir: str | Path) -> list[Path]:
    """The key files of the layout before pairwise keys (``vehicleI.key``, ``operator.key``) in ``key_dir``."""
    d = Path(key_dir)
    return sorted(p for g in OLD_LAYOUT_GLOBS for p in d.glob(g) if p.name[:-4].removeprefix("vehicle").isdigit()
                  or p.name == "operator.key")  # fmt: skip


def layout_error(key_dir: str | Path, needed: Path, config: str = "CONFIG") -> KeyFileError | None:
    """A clear error when ``needed`` is missing and ``key_dir`` holds the old per-sender layout (D170):
    the command that fixes it names ``config``. None when the key is there or the folder is not old."""
    if needed.exists():
        return None
    old = old_layout_files(key_dir)
    if not old:
        return None
    return KeyFileError(
        f"{key_dir}: old key layout ({', '.join(p.name for p in old[:3])}{', ...' if len(old) > 3 else ''}: one key "
        f"per sender, which every neighbour holds); the bridges now use one key per graph-edge direction and per "
        f"operator-bridge pair ({needed.name} is missing). Run `rdv-mav keygen {config}`: it writes the pairwise "
        "keys, keeps the autopilot keys and removes the old ones; then give every bridge the new folder")


def write_key(path: str | Path, *, overwrite: bool = False) -> Path:
    """A new random 32-byte key at ``path``, created with mode 0600 (never world- or group-readable,
    not even for an instant). Refuses to replace an existing key unless ``overwrite``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{path}: a key exists already (use --force to replace it; every holder of the old "
                           "key then needs the new one)") from None  # fmt: skip
    try:
        os.fchmod(fd, 0o600)  # O_TRUNC on an existing file keeps its old mode
        os.write(fd, secrets.token_bytes(KEY_LEN))
    finally:
        os.close(fd)
    return path


def read_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path``; refused when the file is readable by group or others."""
    path = Path(path)
    try:
        st = path.stat()
        data = path.read_bytes()
    except OSError as e:
        raise KeyFileError(f"{path}: cannot read the signing key ({e.strerror}); make one with `rdv-mav keygen`") from None
    if st.st_mode & 0o077:
        raise KeyFileError(f"{path}: mode {st.st_mode & 0o777:04o} lets others read the signing key; chmod 600 {path}")
    if len(data) != KEY_LEN:
        raise KeyFileError(f"{path}: {len(data)} bytes, a MAVLink signing key has {KEY_LEN}; make one with `rdv-mav keygen`")
    return data


def timestamp_of(unix_us: int) -> int:
    """A signing timestamp (10 µs units since 2015-01-01 UTC) from Unix µs."""
    return max(0, (unix_us - MAVLINK_EPOCH_UNIX_US) // 10)


class TimestampStore:
    """The newest signing timestamp used with a key, kept beside it in ``<key>.timestamp`` (text)
    so that a restarted sender never reuses one (the spec: start at max(clock, saved + 1), save at
    least once a minute)."""

    def __init__(self, key_path: str | Path) -> None:
        self.path = Path(str(key_path) + ".timestamp")

    def load(self) -> int:
        try:
            text = self.path.read_text().strip()
        except FileNotFoundError:
            return 0
        if not text.isdigit():
            raise KeyFileError(f"{self.path}: not a signing timestamp ({text[:20]!r}); delete it only if no frame "
                               "signed with this key can be replayed (the clock is then the only guard)")  # fmt: skip
        return int(text)

    def save(self, ts: int) -> None:
        """Write ``ts`` through a temporary file of a name no other writer uses (mkstemp, in the key's
        folder so that the rename is atomic), then rename it over the file.

        Raises:
            OSError: the folder is not writable, the disk is full, ... (the temporary file is removed).
        """
        fd, tmp = tempfile.mkstemp(prefix=self.path.name + ".", suffix=".tmp", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(f"{ts}\n")
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise


class KeyLock:
    """An exclusive lock on one key (``<key>.lock``, ``flock``), held while a realtime signer uses it:
    two processes signing with one key would send the same timestamps (replays to every receiver)
    and overwrite each other's saved timestamp. The lock file holds the holder's pid."""

    def __init__(self, key_path: str | Path) -> None:
        self.path = Path(str(key_path) + ".lock")
        self.fd: int | None = None

    def acquire(self) -> None:
        """Take the lock, or raise :class:`KeyFileError` naming the process that holds it."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        except OSError as e:
            raise KeyFileError(f"{self.path}: cannot create the key's lock file ({e.strerror}); the key folder "
                               "must be writable (it also keeps the signing timestamps)") from None  # fmt: skip
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise KeyFileError(f"{self.path}: cannot lock the key ({e.strerror})") from None
            if holder == str(os.getpid()):
                return  # this process holds it already (a bridge rebuilt in one process, tests)
            raise KeyFileError(f"{str(self.path)[:-5]}: in use by another process (pid {holder}); two senders with one "
                               "key would reuse signing timestamps. Stop the other one, or give each bridge its own "
                               "vehicle/key folder") from None  # fmt: skip
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock
            self.fd = None


class Signer:
    """Signs the frames one sender puts on one link.

    ``clock_us()``: Unix µs on the link's clock, read once per frame. The timestamp of a frame is
    ``max(previous + 1, clock)``, starting above ``start`` (realtime: the saved one, see
    :meth:`for_realtime`; lockstep: 0, so the signed stream is a function of simulated time only).
    """

    __slots__ = ("key", "link_id", "clock_us", "last", "store", "_saved", "signed", "save_errors", "save_error",
                 "_retry_at", "lock")  # fmt: skip

    def __init__(self, key: bytes, link_id: int, clock_us: Callable[[], int], *, start: int = 0,
                 store: TimestampStore | None = None) -> None:  # fmt: skip
        if len(key) != KEY_LEN:
            raise ValueError(f"a MAVLink signing key has {KEY_LEN} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id {link_id}: must be 0..255")
        self.key = bytes(key)
        self.link_id = link_id
        self.clock_us = clock_us
        self.last = start
        self.store = store
        self._saved = start
        self.signed = 0
        self.save_errors = 0  # timestamp saves that failed (each retried SAVE_RETRY_S later)
        self.save_error: str | None = None  # the last failure's message, for the summary
        self._retry_at = 0  # no save attempt before this timestamp (after a failure)
        self.lock: KeyLock | None = None

    @classmethod
    def for_realtime(cls, key_path: str | Path, link_id: int, clock_us: Callable[[], int]) -> Signer:
        """A signer on Unix time that resumes above the timestamp saved beside the key, holding the
        key's lock (:class:`KeyLock`; :class:`KeyFileError` if another process signs with it)."""
        key = read_key(key_path)
        lock = KeyLock(key_path)
        lock.acquire()
        store = TimestampStore(key_path)
        s = cls(key, link_id, clock_us, start=store.load(), store=store)
        s.lock = lock
        return s

    def sign(self, frame: bytes) -> bytes:
        """The signed form of one unsigned MAVLink 2 frame (incompat flag set, CRC recomputed)."""
        n = len(frame)
        if n < 12 or frame[0] != 0xFD or frame[2] & IFLAG_SIGNED or n != frame[1] + 12:
            raise ValueError("sign() takes one whole unsigned MAVLink 2 frame")
        extra = _crc_extra(msgid_v2(frame))
        body = bytes((frame[1], frame[2] | IFLAG_SIGNED)) + frame[3 : n - 2]  # header from LEN on + payload
        ts = timestamp_of(self.clock_us())
        if ts <= self.last:
            ts = self.last + 1
        self.last = ts
        head = b"\xfd" + body + _CRC_LINK.pack(crc_x25(body + extra), self.link_id) + _TS.pack(ts)[:6]
        self.signed += 1
        if self.store is not None and ts - self._saved >= SAVE_EVERY_S * TS_PER_S and ts >= self._retry_at:
            self.save()
        return head + hashlib.sha256(self.key + head).digest()[:6]

    def save(self) -> bool:
        """Persist the newest timestamp (also done every 30 s of timestamps while signing). Never
        raises: a failure is counted, logged with its cause and retried SAVE_RETRY_S later (the
        frames already sent stay valid; only a restart's replay guard is weaker until it works)."""
        if self.store is None:
            return True
        try:
            self.store.save(self.last)
        except OSError as e:
            self.save_errors += 1
            self.save_error = f"{self.store.path}: {e.strerror or e}"
            self._retry_at = self.last + int(SAVE_RETRY_S * TS_PER_S)
            if self.save_errors == 1 or self.save_errors % 100 == 0:
                log.warning("cannot save the signing timestamp to %s (%s); retrying, the flight goes on "
                            "(%d failure(s) so far)", self.store.path, e.strerror or e, self.save_errors)  # fmt: skip
            return False
        self._saved = self.last
        return True

    def counts(self) -> dict:
        """For summary.json: frames signed, timestamp saves that failed and the last failure."""
        return {"signed": self.signed, "save_errors": self.save_errors, "save_error": self.save_error}


class Verifier:
    """Accepts a frame of one link only if it is MAVLink 2, signed with the key of its system id,
    and newer than the newest accepted frame of its stream ``(sysid, compid, link id)``.

    ``keys``: system id -> key (a bridge: each neighbour's key for the link to it, the operator's for it).
    A frame signed with another sender's key it holds is ``impersonation``, attributed. Unsigned frames are accepted only for the message ids in
    ``allow_unsigned`` (RADIO_STATUS); SETUP_SIGNING never. Every rejection is counted in
    :attr:`rejected` by reason (:data:`REJECT_REASONS`); a duplicate (the newest frame of a stream
    again, e.g. from a link that duplicates) and a reordered frame (an older timestamp within 1 s)
    are counted apart from replays (older still) so link faults do not read as attacks. Hot path:
    one SHA-256 over the frame per signed frame, no other allocation beyond the digest.
    """

    __slots__ = ("keys", "allow_unsigned", "streams", "rejected", "accepted", "accepted_unsigned", "future_window",
                 "impersonations")

    def __init__(self, keys: Mapping[int, bytes], *, allow_unsigned: Iterable[int] = (MSG_RADIO_STATUS,),
                 future_window: int = FUTURE_WINDOW) -> None:  # fmt: skip
        for sysid, k in keys.items():
            if len(k) != KEY_LEN:
                raise ValueError(f"system id {sysid}: a MAVLink signing key has {KEY_LEN} bytes, got {len(k)}")
        self.keys = dict(keys)
        self.allow_unsigned = frozenset(allow_unsigned) - {MSG_SETUP_SIGNING}
        self.streams: dict[tuple[int, int, int], tuple[int, bytes]] = {}  # newest timestamp, its signature
        self.rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.accepted = 0
        self.accepted_unsigned = 0
        self.future_window = future_window  # signing-timestamp units (10 µs) ahead of rx_us still accepted
        self.impersonations: dict[str, int] = {}  # "S as C": signed with system S's key, claiming system C (D171)

    def check(self, frame: bytes, rx_us: int | None = None) -> bool:
        """Whether to accept one whole frame. ``rx_us`` (Unix µs, the link's clock): no frame may be
        stamped more than :attr:`future_window` ahead of it, and a stream not seen before must not be
        more than a minute behind it (a recording from an earlier session)."""
        why = self._why(frame, rx_us)
        if why is None:
            return True
        self.rejected[why] += 1
        return False

    def _why(self, frame: bytes, rx_us: int | None) -> str | None:
        n = len(frame)
        if n < 12 or frame[0] != 0xFD:
            return "mavlink1" if n and frame[0] == 0xFE else "not_mavlink2"
        msgid = msgid_v2(frame)
        if msgid == MSG_SETUP_SIGNING:
            return "setup_signing"
        if not frame[2] & IFLAG_SIGNED:
            if msgid in self.allow_unsigned and n == frame[1] + 12:
                self.accepted_unsigned += 1
                return None
            return "unsigned"
        if n != frame[1] + 12 + SIGNATURE_LEN:
            return "truncated"
        key = self.keys.get(frame[5])
        if key is None:
            return "unknown_key"
        sig = frame[-6:]
        if hashlib.sha256(key + frame[:-6]).digest()[:6] != sig:
            return self._whose(frame, sig)
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[5], frame[6], frame[-13])
        held = self.streams.get(stream)
        if rx_us is not None and ts > timestamp_of(rx_us) + self.future_window:
            return "future"  # before the stream is touched: a rejected frame never advances it
        if held is None:
            if rx_us is not None and ts + NEW_STREAM_WINDOW < timestamp_of(rx_us):
                return "stale_stream"
        elif ts <= held[0]:
            if ts == held[0]:
                return "duplicate" if sig == held[1] else "replayed"
            return "reordered" if held[0] - ts <= REORDER_WINDOW else "replayed"
        self.streams[stream] = (ts, sig)
        self.accepted += 1
        return None

    def _whose(self, frame: bytes, sig: bytes) -> str:
        """A frame that fails the key of the system it claims: ``impersonation`` when it carries the
        signature of another key this receiver holds (an insider speaking as someone else; attributed in
        :attr:`impersonations`), else ``bad_signature``. Costs one SHA-256 per other key held (a bridge's
        neighbours and its operator key), on the rejection path only (D171)."""
        claimed = frame[5]
        own = self.keys[claimed]
        body = frame[:-6]
        for sysid, k in self.keys.items():
            if sysid != claimed and k != own and hashlib.sha256(k + body).digest()[:6] == sig:
                name = f"{sysid} as {claimed}"
                self.impersonations[name] = self.impersonations.get(name, 0) + 1
                return "impersonation"
        return "bad_signature"

    def counts(self) -> dict:
        """For summary.json: accepted, accepted unsigned, rejected by reason, and who impersonated whom."""
        return {"accepted": self.accepted, "accepted_unsigned": self.accepted_unsigned, "rejected": dict(self.rejected),
                "impersonations": dict(self.impersonations)}  # fmt: skip

