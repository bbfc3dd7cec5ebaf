"""What a plan asks the daemon to do (:class:`Action`), and the one retry policy (:class:`Retry`) every
repeated request uses: ARM, the control mode, the take-off, HOLD, LAND, REQUEST_MESSAGE.

Owns no state of the vehicle; touches nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from rdv_mav.bridge.autopilot.base import Command
from rdv_mav.bridge.autopilot.params import ParamRead, ParamSet
from rdv_mav.bridge.supervisor.failure import Failure


class Do(StrEnum):
    """The kind of an :class:`Action` (the value is what the summary's events and older tests spell)."""

    COMMAND = "command"  # send ``command`` (COMMAND_LONG) to the autopilot
    EVENT = "log"  # ``text`` into the mode events and the log (``mode``: the custom mode it concerns)
    NOTE = "note"  # ``text`` into the log only
    STREAM = "stream"  # a hover setpoint is due if the 50 Hz pre-control stream's slot has come
    HANDOVER = "handover"  # the flight plan hands the vehicle to the rendezvous controller
    START = "start"  # the controller's setpoints go out from the next tick (realtime: restart the tick grid)
    STOP = "stop"  # stop commanding: the autopilot flies (the flight plan's HOLD / LAND)
    PAUSE = "pause"  # the bridge stopped commanding in RUN, ``text`` why (the flight plan records it)
    FAILED = "failed"  # ``text`` is the failure; nothing more is tried
    PARAMS = "params"  # the link set-up: (re)send the parameter sets and reads still unconfirmed
    ORIGIN = "origin"  # the link set-up: ask for the autopilot's EKF origin (GPS_GLOBAL_ORIGIN)
    CONFIGURED = "configured"  # the link set-up is confirmed: on to the entry (or the flight plan)
    FOUND = "found"  # the autopilot's first heartbeat is in: on to the link set-up (CONFIGURE)
    PARAM = "param"  # send ``param`` (a PARAM_SET or a PARAM_REQUEST_READ) to the autopilot
    TIMESYNC = "timesync"  # answer the autopilot's TIMESYNC request: ``timesync`` = (tc1, ts1)


@dataclass(frozen=True, slots=True)
class Action:
    kind: Do
    command: Command | None = None
    text: str = ""
    mode: int | None = None  # EVENT: the autopilot custom mode the event is about
    more: bool = False  # COMMAND: another request of the ACK round the plan began (CommandAcks.start)
    failure: Failure | None = None  # FAILED: the kind (``text`` the details)
    param: ParamRead | ParamSet | None = None  # PARAM: the request
    timesync: tuple[int, int] | None = None  # TIMESYNC: our time (ns) and the request's ts1


def event(text: str, mode: int | None = None) -> Action:
    return Action(Do.EVENT, text=text, mode=mode)


def note(text: str) -> Action:
    return Action(Do.NOTE, text=text)


def command(cmd: Command) -> Action:
    return Action(Do.COMMAND, command=cmd)


@dataclass
class Retry:
    """A request repeated until the autopilot confirms it: at most every ``retry_s`` (the plan's
    clock), at most ``max_attempts`` times (None: until the plan moves on)."""

    retry_s: float
    max_attempts: int | None = None
    attempts: int = 0
    next_s: float = -math.inf

    def restart(self) -> None:
        """A new request: the count and the clock start again."""
        self.attempts = 0
        self.next_s = -math.inf

    def due(self, now_s: float) -> bool:
        return now_s >= self.next_s

    @property
    def exhausted(self) -> bool:
        return self.max_attempts is not None and self.attempts >= self.max_attempts

    def sent(self, now_s: float) -> None:
        self.attempts += 1
        self.next_s = now_s + self.retry_s
