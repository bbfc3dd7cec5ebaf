"""What the autopilot says, and why it refused: STATUSTEXT captured, refusals reported with their reason.

Every STATUSTEXT from our autopilot is kept (the last 50, for summary.json) and logged once per
change. A refused ARM or mode change (COMMAND_ACK) is reported together with the reason the
autopilot gives in a STATUSTEXT, which may arrive just before or just after the ACK: a refusal
waits up to ``REASON_WAIT_S`` for it. An arming refusal's report carries its detail (result and
reason) for the plans, which give up after bridge.max_arm_attempts requests under their one retry
policy (supervisor/actions.py ``Retry``); mode refusals are reported at 1, 2, 5 and every 20. Used by the entry
sequence in daemon.py and by the flight phases (rdv_mav/bridge/supervisor/flight.py). I/O-free: the caller
passes monotonic times and logs what comes back.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

from rdv_mav.bridge.autopilot import MAV_RESULT

SEVERITY = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
STATUSTEXT_FRESH_S = 3.0  # an autopilot message this recent is taken as the reason for a refusal
REASON_WAIT_S = 0.3  # a refusal's STATUSTEXT is taken from this long before or after its ACK
CMD_ARM = 400


class Refusal(NamedTuple):
    """A refusal to report: ``event`` (None: not worth a line this time), ``arm_detail`` (an ARM
    refusal: its result and the reason, for the plans' give-up sentence; None for a mode refusal)."""

    event: str | None
    arm_detail: str | None


class AutopilotVoice:
    def __init__(self, max_arm_attempts: int, retry_s: float, control_mode_name: str) -> None:
        self.max_arm_attempts = max_arm_attempts
        self.retry_s = retry_s
        self.control_mode_name = control_mode_name
        self.messages: deque[dict] = deque(maxlen=50)
        self.at = -1e9  # monotonic time of the last STATUSTEXT
        self.pending: tuple[int, int, float] | None = None  # (command, MAV_RESULT, monotonic) awaiting its reason
        self.arm_refusals = 0
        self.mode_refusals = 0

    def heard(self, text: str | bytes, severity: int, t_ms: int, now: float) -> tuple[str | None, Refusal | None]:
        """A STATUSTEXT: the line to log (None: a repeat) and the pending refusal it explains."""
        text = text if isinstance(text, str) else text.decode(errors="replace")
        text = text.rstrip("\x00").strip()
        sev = SEVERITY[severity] if 0 <= severity < len(SEVERITY) else str(severity)
        repeat = bool(self.messages) and self.messages[-1]["text"] == text
        self.messages.append({"t_ms": t_ms, "severity": sev, "text": text})
        self.at = now
        line = None if repeat else f"autopilot [{sev}]: {text}"
        return line, (self._report(now) if self.pending is not None else None)

    def refused(self, command: int, result: int, now: float) -> Refusal | None:
        """A refused ARM or mode change: reported now if its reason is already in, else by ``due``."""
        self.pending = (command, result, now)
        return self._report(now) if now - self.at < REASON_WAIT_S else None

    def due(self, now: float) -> Refusal | None:
        """A refusal whose STATUSTEXT did not come within ``REASON_WAIT_S``."""
        if self.pending is not None and now - self.pending[2] > REASON_WAIT_S:
            return self._report(now)
        return None

    def reason(self, now: float) -> str:
        if self.messages and now - self.at < STATUSTEXT_FRESH_S:
            return f"the autopilot says '{self.messages[-1]['text']}'"
        return "the autopilot gave no reason (no STATUSTEXT)"

    def _report(self, now: float) -> Refusal:
        assert self.pending is not None  # called only with a refusal pending
        command, code, _ = self.pending
        self.pending = None
        result = MAV_RESULT.get(code, str(code))
        if command == CMD_ARM:
            self.arm_refusals += 1
            k, n = self.arm_refusals, self.max_arm_attempts
            return Refusal(f"arming refused ({result}): {self.reason(now)} (attempt {k} of {n})", f"{result}, {self.reason(now)}")
        self.mode_refusals += 1
        k = self.mode_refusals
        if k in (1, 2, 5) or k % 20 == 0:
            return Refusal(f"{self.control_mode_name} refused ({result}, {k} so far): {self.reason(now)}; "
                           f"retrying every {self.retry_s:g} s", None)  # fmt: skip
        return Refusal(None, None)
