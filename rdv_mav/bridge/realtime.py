"""Real-time scheduling for the bridge's control loop on a busy companion computer (docs/realtime.md).

Opt-in (``[bridge.realtime] enabled = true``), each step on its own and none fatal: a step the
OS refuses (EPERM: not root and no CAP_SYS_NICE / RLIMIT_RTPRIO / RLIMIT_MEMLOCK) is logged as a
warning and reported in summary.json, and the bridge runs on as a normal process.

- SCHED_FIFO at ``priority``: the loop preempts normal (CFS) processes the moment its select()
  returns. The loop never busy-waits (it sleeps in select until the next tick or a packet), so a
  FIFO bridge cannot starve the machine; Linux also keeps 5 % for others by default
  (sched_rt_runtime_us).
- CPU affinity (``cpus``): optional; on 2 cores pinning every bridge to one core makes them queue
  behind each other, so the default leaves placement to the scheduler.
- mlockall(MCL_CURRENT | MCL_FUTURE): no page faults on the hot path after start-up.
- The garbage collector: everything allocated during start-up is frozen (gc.freeze) and automatic
  collection is off while the loop runs; the young generation is collected explicitly right after
  a tick when the next tick is at least ``gc_slack_s`` away, so a collection never delays a tick.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rdv_mav.config.reader import Table

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass(frozen=True)
class RealtimeOptions:
    enabled: bool = False
    priority: int = 50  # SCHED_FIFO priority, 1..99
    cpus: tuple[int, ...] = ()  # CPU affinity; () = leave it to the scheduler
    mlockall: bool = True
    gc_control: bool = True  # freeze + collect only in slack time
    gc_slack_s: float = 0.002  # collect the young generation only when the next tick is this far away
    gc_every_ticks: int = 50


class LoopGc:
    """Garbage collection kept out of the control loop's deadlines (see the module docstring)."""

    def __init__(self, opts: RealtimeOptions) -> None:
        self.active = opts.enabled and opts.gc_control
        self.slack_s = opts.gc_slack_s
        self.every = opts.gc_every_ticks
        self._since = 0
        self.collections = 0
        self.was_enabled = gc.isenabled()

    def start(self) -> None:
        if self.active:
            gc.collect()
            gc.freeze()
            gc.disable()

    def after_tick(self, slack_s: float) -> None:
        if not self.active:
            return
        self._since += 1
        if self._since >= self.every and slack_s >= self.slack_s:
            gc.collect(0)
            self._since = 0
            self.collections += 1

    def stop(self) -> None:
        if self.active:
            gc.unfreeze()
            if self.was_enabled:
                gc.enable()


def apply(opts: RealtimeOptions, log: Callable[[str], None]) -> dict:
    """Apply what ``opts`` asks for to the calling process; returns what took effect (summary.json)."""
    report: dict = {"enabled": opts.enabled}
    if not opts.enabled:
        return report
    report["sched_fifo"] = _try(log, "SCHED_FIFO priority %d" % opts.priority,
                                lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(opts.priority)))  # fmt: skip
    if opts.cpus:
        report["cpus"] = _try(log, f"CPU affinity {list(opts.cpus)}", lambda: os.sched_setaffinity(0, set(opts.cpus)))
    if opts.mlockall:
        report["mlockall"] = _try(log, "mlockall", _mlockall)
    report["gc_control"] = opts.gc_control
    report["policy"] = {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_OTHER: "SCHED_OTHER"}.get(os.sched_getscheduler(0), "other")
    return report


def _mlockall() -> None:
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))


def _try(log: Callable[[str], None], what: str, fn: Callable[[], object]) -> bool:
    try:
        fn()
        return True
    except (OSError, AttributeError) as e:  # EPERM without privileges; AttributeError: not Linux
        log(f"warning: real-time scheduling: {what} refused ({e}); running without it "
            "(needs root or CAP_SYS_NICE / ulimit -r and -l)")  # fmt: skip
        return False


def parse_realtime(t: Table) -> RealtimeOptions:
    """``[bridge.realtime]`` (``t``: the bridge Table's sub-table)."""
    cpus = t.raw("cpus", [])
    if not (isinstance(cpus, list) and all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c < 4096 for c in cpus)):
        raise t.fail("cpus", cpus, "expected a list of CPU numbers, e.g. [1]; [] leaves placement to the scheduler")
    opts = RealtimeOptions(
        enabled=t.boolean("enabled", False),
        priority=t.integer("priority", 50, ge=1, lt=100),
        cpus=tuple(cpus),
        mlockall=t.boolean("mlockall", True),
        gc_control=t.boolean("gc_control", True),
        gc_slack_s=t.number("gc_slack_s", 0.002, ge=0.0),
        gc_every_ticks=t.integer("gc_every_ticks", 50, ge=1),
    )
    t.done()
    return opts
