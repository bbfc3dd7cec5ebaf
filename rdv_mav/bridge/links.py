"""The bridge's sockets and who may speak on them (docs/SECURITY.md, docs/bridge.md "Links").

Two jobs, kept apart from the daemon's phase and tick logic:

- :class:`UdpEndpoint`: one UDP socket with bounded reads. Each call returns at most
  ``max_datagrams`` datagrams / ``max_bytes`` bytes and counts the calls that left data waiting
  (``deferred``), so a flood can delay packets but never the control tick.
- :class:`AutopilotAuthority`: which source address speaks for our autopilot. Until the first
  HEARTBEAT from the configured system id, component 1, arrives, only heartbeats are believed;
  that heartbeat's address is then the lock, and every datagram from another address is dropped
  before it is parsed or logged (``wrong_source``). A different address takes over only after
  the locked one has been silent for ``relock_after_s`` and a heartbeat comes from the new one
  (an autopilot restarted on another port), which is reported. Without signing this stops a
  spoofer on another port, not one who can forge the source address (docs/SECURITY.md).
- :class:`CommandAcks`: which COMMAND_ACKs answer the bridge's own commands, and what a round of
  them adds up to (below).
"""

from __future__ import annotations

import socket

Addr = tuple[str, int]
_UNLOCKED = object()
MAX_FRAME = 280  # the longest MAVLink 2 frame (signed); longer unparseable datagrams are logged truncated
LOG_PREFIX = 64


class UdpEndpoint:
    def __init__(self, host: str, port: int, *, rcvbuf: int, max_datagrams: int, max_bytes: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as e:  # name the address: the caller's message names the setting it comes from
            self.sock.close()
            raise OSError(e.errno, f"cannot bind UDP {host}:{port}: {e.strerror}") from None
        self.sock.setblocking(False)
        if rcvbuf:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            except OSError:
                pass
        self.rcvbuf = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.max_datagrams = max_datagrams
        self.max_bytes = max_bytes
        self.datagrams = 0
        self.bytes = 0
        self.deferred = 0  # reads that stopped at the cap with more waiting
        self.fixed_peer: Addr | None = None  # the autopilot's address when a connection URL names it (udpout)

    def read(self) -> list[tuple[bytes, Addr]]:
        out: list[tuple[bytes, Addr]] = []
        n = 0
        recv = self.sock.recvfrom
        capped = True
        while len(out) < self.max_datagrams and n < self.max_bytes:
            try:
                data, addr = recv(65536)
            except OSError:  # nothing waiting (BlockingIOError), or e.g. an ICMP error reported on the socket
                capped = False
                break
            out.append((data, addr))
            n += len(data)
        self.datagrams += len(out)
        self.bytes += n
        if capped:
            try:
                self.sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
                self.deferred += 1
            except OSError:
                pass
        return out

    def sendto(self, data: bytes, addr: Addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass

    def close(self) -> None:
        self.sock.close()

    def counts(self) -> dict:
        return {"datagrams": self.datagrams, "bytes": self.bytes, "deferred_reads": self.deferred,
                "rcvbuf_bytes": self.rcvbuf}  # fmt: skip


class AutopilotAuthority:
    def __init__(self, relock_after_s: float = 5.0, fixed: Addr | None = None) -> None:
        # fixed: the address the connection URL names (udpout, tcpout, serial): locked from the start, never moved
        self.fixed = fixed is not None
        self.lock: object = _UNLOCKED if fixed is None else fixed
        self.relock_after_s = relock_after_s
        self.last_heard = -1e18
        self.wrong_source = 0
        self.before_lock = 0  # frames of our autopilot's system id before its first heartbeat: not believed, not "wrong"
        self.relocks = 0

    def fix(self, addr: Addr) -> None:
        """The connection URL names the autopilot: locked to ``addr`` from now on, never moved."""
        self.fixed = True
        self.lock = addr

    @property
    def locked(self) -> bool:
        return self.lock is not _UNLOCKED

    @property
    def address(self) -> Addr | None:
        # the lock is the _UNLOCKED sentinel or an address believe() took (None only in a replay): object to mypy
        return None if self.lock is _UNLOCKED else self.lock  # type: ignore[return-value]

    def admit(self, addr: Addr | None, now: float) -> bool:
        """Before parsing: may a datagram from ``addr`` be looked at?"""
        if self.lock is _UNLOCKED or addr == self.lock:
            return True
        if not self.fixed and now - self.last_heard > self.relock_after_s:
            return True  # the lock is silent: let heartbeats from elsewhere be considered
        self.wrong_source += 1
        return False

    def believe(self, addr: Addr | None, is_heartbeat: bool, now: float) -> tuple[bool, bool]:
        """A valid frame from our autopilot's system id and component 1 arrived from ``addr``:
        ``(use it, the lock moved)``. Before the lock only heartbeats count. ``addr`` is None for a
        replayed frame (no address recorded) or a tcpin frame left over from a dropped connection."""
        if addr == self.lock:
            self.last_heard = now
            return True, False
        if is_heartbeat and not self.fixed and (self.lock is _UNLOCKED or now - self.last_heard > self.relock_after_s):
            moved = self.lock is not _UNLOCKED
            self.relocks += moved
            self.lock = addr
            self.last_heard = now
            return True, moved
        if self.lock is _UNLOCKED:
            self.before_lock += 1  # telemetry that came before the heartbeat: the source is not known wrong
        else:
            self.wrong_source += 1
        return False, False


ACCEPTED, IN_PROGRESS = 0, 5  # MAV_RESULT


class CommandAcks:
    """COMMAND_ACKs of the bridge's own commands, by command id.

    An ACK counts only when it is addressed to this bridge (target system 0 or ours, target
    component 0 or ours): a ground station's ACK of the same command is not ours (``not_for_us``).
    COMMAND_ACK names the command, not its parameters, so when one command goes out several times
    in a round (SET_MESSAGE_INTERVAL, once per stream), the round is accepted only when every
    request has been answered and accepted, and refused as soon as any answer refuses: one stream's
    acceptance never hides another's refusal. :meth:`start` begins a round (answers before it no
    longer count), :meth:`sent` counts a request in it.
    """

    def __init__(self, sysid: int, compid: int) -> None:
        self.sysid, self.compid = sysid, compid
        self._sent: dict[int, int] = {}
        self._answers: dict[int, list[int]] = {}
        self.not_for_us = 0
        self.unsolicited = 0

    def start(self, cmd: int) -> None:
        self._sent[cmd] = 0
        self._answers[cmd] = []

    def sent(self, cmd: int) -> None:
        self._sent[cmd] = self._sent.get(cmd, 0) + 1
        self._answers.setdefault(cmd, [])

    def started(self, cmd: int) -> bool:
        """A round of ``cmd`` has been sent."""
        return self._sent.get(cmd, 0) > 0

    def pending(self, cmd: int) -> int:
        """Requests of the round without a final answer yet."""
        return max(0, self._sent.get(cmd, 0) - sum(r != IN_PROGRESS for r in self._answers.get(cmd, ())))

    def offer(self, command: int, result: int, target_system: int, target_component: int) -> bool:
        """An ACK from our autopilot: True if it is addressed to us. It counts for the round only
        while a request of it is unanswered: the rest of a round already decided by a refusal, or
        an answer to nothing we asked, is ``unsolicited``."""
        if target_system not in (0, self.sysid) or target_component not in (0, self.compid):
            self.not_for_us += 1
            return False
        if self.pending(command) == 0:
            self.unsolicited += 1
            return True
        self._answers.setdefault(command, []).append(result)
        return True

    def result(self, cmd: int) -> int | None:
        """The round's result: a refusal (the first MAV_RESULT that is neither ACCEPTED nor
        IN_PROGRESS) as soon as one arrives; ACCEPTED once every request sent in the round has a
        final ACCEPTED answer; IN_PROGRESS while the last answer says so; else None (waiting)."""
        answers = self._answers.get(cmd)
        if not answers or not self._sent.get(cmd):
            return None
        for r in answers:
            if r not in (ACCEPTED, IN_PROGRESS):
                return r
        if sum(r == ACCEPTED for r in answers) >= max(1, self._sent.get(cmd, 0)):
            return ACCEPTED
        return IN_PROGRESS if answers[-1] == IN_PROGRESS else None

    def refusals(self, cmd: int) -> list[int]:
        """The refusing results of the round so far."""
        return [r for r in self._answers.get(cmd, ()) if r not in (ACCEPTED, IN_PROGRESS)]
