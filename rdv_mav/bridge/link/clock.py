"""The bridge's time bases, in one place (docs/decisions.md D88).

A bridge stamps and compares times on several clocks, and which one depends on how it runs:

=================  ===========================================  ===============================
what               lockstep (the SITL's simulated time)         realtime
=================  ===========================================  ===============================
tlog stamps        epoch + 1000 * ap_time_ms                    Unix µs (now / the datagram's)
signing stamps     epoch + 1000 * ap_time_ms                    Unix µs now
verifying          epoch + 1000 * ap_time_ms                    the datagram's receive time
neighbour stamps   1000 * ap_time_ms (no epoch)                 the datagram's receive time
own samples        time_boot_ms * 1000 of the sample            the datagram's receive time
shared clock (s)   ap_time_ms / 1000                            Unix s
=================  ===========================================  ===============================

``ap_time_ms`` is the newest time_boot_ms the autopilot sent (SYSTEM_TIME and ATTITUDE_QUATERNION);
the epoch is the lockstep wire contract (rdv_mav/mavlink/lockstep.py). In realtime a datagram's
receive time is taken once (:meth:`received`) so that its tlog stamp and the sample time the
measurement layer uses are the same number and a replay re-executes it exactly (D21).

Owns only these two numbers; reads nothing but the wall clock (realtime) and, for the fault
injection of docs/faults.md (a companion's clock step), one environment variable.
"""

from __future__ import annotations

import os
import time

from rdv_mav.mavlink.lockstep import LOCKSTEP_EPOCH_US


class BridgeClock:
    """The realtime time bases; :class:`LockstepClock` overrides them for simulated time."""

    kind = "realtime"
    lockstep = False
    verifier_epoch_us = 0  # what the signing verifiers add to the link's clock (realtime: Unix already)

    __slots__ = ("ap_time_ms", "rx_us")

    def __init__(self) -> None:
        self.ap_time_ms = 0  # newest autopilot time_boot_ms seen
        self.rx_us = 0  # receive time of the datagram being handled (Unix µs)

    def saw(self, time_boot_ms: int) -> None:
        """The autopilot's clock reached ``time_boot_ms`` (never goes back)."""
        if time_boot_ms > self.ap_time_ms:
            self.ap_time_ms = time_boot_ms

    def received(self, rx_us: int | None) -> None:
        """A datagram arrives at ``rx_us`` (Unix µs; None: now)."""
        self.rx_us = int(time.time() * 1e6) if rx_us is None else rx_us

    def log_us(self) -> int:
        """Now, on the tlog's clock (frames the bridge sends)."""
        return int(time.time() * 1e6)

    def rx_log_us(self) -> int:
        """The datagram being handled, on the tlog's clock."""
        return self.rx_us

    def sign_us(self) -> int:
        """Now, on the signers' timestamp clock."""
        return int(time.time() * 1e6)

    def verify_us(self) -> int:
        """The datagram being handled, on the autopilot link's verifier clock."""
        return self.rx_us

    def neighbour_rx_us(self) -> int:
        """The datagram being handled, on the neighbour stamps' clock."""
        return self.rx_us

    def sample_us(self, time_boot_ms: int) -> int:
        """An own-telemetry sample stamped ``time_boot_ms``, on the measurement layer's clock."""
        return self.rx_us

    def shared_s(self) -> float:
        """Now on the shared clock of the flight phases and RDV_PHASE (s)."""
        return time.time()

    def stamp_us(self, shared_s: float) -> int:
        """``shared_s`` (from :meth:`shared_s`) as the µs stamp RDV_PHASE carries."""
        return int(shared_s * 1e6)

    def timesync_ns(self) -> int:
        """Now for TIMESYNC (ns)."""
        return time.time_ns()


class LockstepClock(BridgeClock):
    """Simulated time: everything follows the autopilot's (the SITL's) clock; no wall clock read."""

    kind = "lockstep"
    lockstep = True
    verifier_epoch_us = LOCKSTEP_EPOCH_US

    __slots__ = ()

    def received(self, rx_us: int | None) -> None:
        pass  # in lockstep, a datagram's time is the autopilot's clock, not when it arrived

    def log_us(self) -> int:
        return LOCKSTEP_EPOCH_US + 1000 * self.ap_time_ms

    rx_log_us = log_us
    sign_us = log_us
    verify_us = log_us

    def neighbour_rx_us(self) -> int:
        return 1000 * self.ap_time_ms

    def sample_us(self, time_boot_ms: int) -> int:
        return time_boot_ms * 1000

    def shared_s(self) -> float:
        return self.ap_time_ms / 1000.0

    def stamp_us(self, shared_s: float) -> int:
        return int(self.ap_time_ms * 1000)

    def timesync_ns(self) -> int:
        return self.log_us() * 1000


CLOCK_STEP_ENV = "RDV_MAV_FAULT_CLOCK_STEP"  # "AT_MS:STEP_S", set by rdv-mav swarm's clock_step fault


class _Stepped:
    """A companion whose wall (Unix) clock jumps by ``step_s`` once the autopilot's clock reaches
    ``at_ms`` (``[[faults]]`` clock_step, docs/faults.md): every time base that is the companion's
    own clock moves (tlog, signing, verifying, neighbour stamps, the shared clock, TIMESYNC); the
    autopilot's (own samples in lockstep) does not."""

    __slots__ = ()
    at_ms: int
    step_us: int

    def _off(self) -> int:
        return self.step_us if self.ap_time_ms >= self.at_ms else 0  # type: ignore[attr-defined]


def _stepped(base: type[BridgeClock], at_ms: int, step_s: float) -> BridgeClock:
    step_us = int(round(step_s * 1e6))
    if base is LockstepClock:
        class SteppedLockstep(_Stepped, LockstepClock):
            __slots__ = ()

            def log_us(self) -> int:
                return LockstepClock.log_us(self) + self._off()

            rx_log_us = sign_us = verify_us = log_us

            def neighbour_rx_us(self) -> int:
                return 1000 * self.ap_time_ms + self._off()

            def shared_s(self) -> float:
                return (self.ap_time_ms * 1000 + self._off()) / 1e6

            def stamp_us(self, shared_s: float) -> int:
                return self.ap_time_ms * 1000 + self._off()

        cls: type = SteppedLockstep
    else:
        class SteppedRealtime(_Stepped, BridgeClock):
            __slots__ = ()

            def received(self, rx_us: int | None) -> None:
                BridgeClock.received(self, rx_us)
                if rx_us is None:
                    self.rx_us += self._off()

            def log_us(self) -> int:
                return BridgeClock.log_us(self) + self._off()

            sign_us = log_us

            def shared_s(self) -> float:
                return time.time() + self._off() / 1e6

            def timesync_ns(self) -> int:
                return time.time_ns() + 1000 * self._off()

        cls = SteppedRealtime
    setattr(cls, "at_ms", at_ms)  # noqa: B010 (class attributes of a class made here)
    setattr(cls, "step_us", step_us)  # noqa: B010
    return cls()


def clock_step_from_env() -> tuple[int, float] | None:
    """``(at_ms, step_s)`` from :data:`CLOCK_STEP_ENV`, or None."""
    v = os.environ.get(CLOCK_STEP_ENV)
    if not v:
        return None
    try:
        at, step = v.split(":")
        return int(at), float(step)
    except ValueError:
        raise ValueError(f"{CLOCK_STEP_ENV}={v!r}: expected AT_MS:STEP_S (autopilot time in ms, jump in s)") from None


def make_clock(kind: str, step: tuple[int, float] | None = None) -> BridgeClock:
    """``"realtime"`` or ``"lockstep"``; ``step`` (default: from :data:`CLOCK_STEP_ENV`): a clock step fault."""
    if kind not in ("realtime", "lockstep"):
        raise ValueError(f"clock must be realtime or lockstep, got {kind!r}")
    base = LockstepClock if kind == "lockstep" else BridgeClock
    step = step if step is not None else clock_step_from_env()
    return base() if step is None else _stepped(base, *step)
