"""Assertions on captures, events and ground truth, with failure messages a reader can act on.

Owns the checks and their wording only: each raises ``AssertionError`` naming what was measured,
where (vehicle, end and direction of the link), over which simulated time window, what was
expected, and the evidence (counts, the longest gap and where it was, the worst samples). The
numbers come from rdv_mav/testing/capture.py and rdv_mav/testing/observe.py.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from rdv_mav.testing.capture import Capture
from rdv_mav.testing.observe import Event, EventKind

if TYPE_CHECKING:
    from rdv_mav.testing.sim import Sim


def _window(capture: Capture, msg_type: str) -> str:
    lo, hi = capture.window()
    ts = capture.times(msg_type)
    span = f"t = {ts[0]:.3f} .. {ts[-1]:.3f} s" if ts else "none"
    return f"window t = {lo:.3f} .. {hi:.3f} s; {len(ts)} message(s), {span}"


def assert_rate(capture: Capture, msg_type: str, hz: float, tol: float = 0.05) -> float:
    """``msg_type``'s rate in ``capture`` (:meth:`Capture.rate`) is ``hz`` within a relative ``tol``;
    returns the rate."""
    r = capture.rate(msg_type)
    lo, hi = hz * (1 - tol), hz * (1 + tol)
    if not lo <= r <= hi:
        g = capture.max_gap(msg_type)
        raise AssertionError(
            f"{msg_type} rate ({capture.describe()}): {r:.3f} Hz, expected {hz:g} Hz ± {tol:.0%} "
            f"({lo:.3f} .. {hi:.3f} Hz)\n  {_window(capture, msg_type)}; longest gap {g.length_s:.3f} s "
            f"(t = {g.start_s:.3f} .. {g.end_s:.3f} s)"
        )
    return r


def assert_max_gap(capture: Capture, msg_type: str, max_s: float) -> float:
    """No silence of ``msg_type`` longer than ``max_s`` simulated seconds (:meth:`Capture.max_gap`,
    which counts a sender that stopped up to now); returns the longest gap."""
    g = capture.max_gap(msg_type)
    if not capture.times(msg_type):
        raise AssertionError(f"{msg_type} ({capture.describe()}): no message at all ({_window(capture, msg_type)}), "
                             f"expected gaps <= {max_s:g} s")  # fmt: skip
    if g.length_s > max_s + 1e-9:
        raise AssertionError(
            f"{msg_type} gap ({capture.describe()}): {g.length_s:.3f} s from t = {g.start_s:.3f} to {g.end_s:.3f} s, "
            f"expected <= {max_s:g} s\n  {_window(capture, msg_type)}; rate {capture.rate(msg_type):.2f} Hz"
        )
    return g.length_s


def assert_latency(capture: Capture, msg_type: str | None = None, *, p95_s: float | None = None,
                   max_s: float | None = None) -> None:  # fmt: skip
    """The link latency of frames arriving at ``capture``'s end is within the given bounds."""
    st = capture.latency(msg_type)
    what = f"{msg_type or 'all frames'} latency ({capture.describe()})"
    if st.count == 0:
        raise AssertionError(f"{what}: no frame arrived in the window")
    for name, bound, got in (("p95", p95_s, st.p95_s), ("max", max_s, st.max_s)):
        if bound is not None and got > bound + 1e-9:
            raise AssertionError(f"{what}: {name} {got * 1e3:.1f} ms, expected <= {bound * 1e3:.1f} ms\n  {st}")


def _events(sim: Sim, kind: EventKind | str, vehicle: int | None, value: str | None, after_s: float | None,
            before_s: float | None) -> list[Event]:  # fmt: skip
    k = EventKind(kind)
    return [e for e in sim.events if e.kind is k and (vehicle is None or e.vehicle == vehicle)
            and (value is None or e.value == value) and (after_s is None or e.t_s >= after_s)
            and (before_s is None or e.t_s < before_s)]  # fmt: skip


def _desc(kind: EventKind | str, vehicle: int | None, value: str | None, after_s: float | None,
          before_s: float | None) -> str:  # fmt: skip
    s = f"{EventKind(kind).value}{' ' + value if value else ''} event of {'any vehicle' if vehicle is None else f'vehicle {vehicle}'}"
    if after_s is not None or before_s is not None:
        s += f" in t = {after_s if after_s is not None else 0:.3f} .. {before_s if before_s is not None else math.inf:.3f} s"
    return s


def _recent(sim: Sim, vehicle: int | None) -> str:
    ev = [e for e in sim.events if vehicle is None or e.vehicle == vehicle]
    return "; ".join(str(e) for e in ev[-8:]) or "none"


def assert_event(sim: Sim, kind: EventKind | str, *, vehicle: int | None = None, value: str | None = None,
                 after_s: float | None = None, before_s: float | None = None) -> Event:  # fmt: skip
    """Such an event happened (``value``: the new mode for ``"mode"``); returns the first one."""
    found = _events(sim, kind, vehicle, value, after_s, before_s)
    if not found:
        raise AssertionError(f"expected a {_desc(kind, vehicle, value, after_s, before_s)}, none happened "
                             f"(now t = {sim.t:.3f} s)\n  events: {_recent(sim, vehicle)}")  # fmt: skip
    return found[0]


def assert_no_event(sim: Sim, kind: EventKind | str, *, vehicle: int | None = None, value: str | None = None,
                    after_s: float | None = None, before_s: float | None = None) -> None:  # fmt: skip
    """No such event happened."""
    found = _events(sim, kind, vehicle, value, after_s, before_s)
    if found:
        raise AssertionError(f"expected no {_desc(kind, vehicle, value, after_s, before_s)}, got {len(found)}: "
                             + "; ".join(str(e) for e in found[:5]))  # fmt: skip


def assert_mode(sim: Sim, mode: str, vehicle: int = 1) -> None:
    """Vehicle ``vehicle`` is in ``mode`` now (the personality's label: "OFFBOARD", "GUIDED", ...)."""
    now = sim.mode(vehicle)
    if now != mode:
        raise AssertionError(f"vehicle {vehicle} is in {now}, expected {mode} (t = {sim.t:.3f} s)\n"
                             f"  events: {_recent(sim, vehicle)}")  # fmt: skip


def assert_stays_within(sim: Sim, radius_m: float, *, vehicle: int = 1, since_s: float,
                        until_s: float | None = None) -> float:  # fmt: skip
    """Vehicle ``vehicle``'s true position stays within ``radius_m`` of where it was at ``since_s``
    (ground-truth samples, 3-D); returns the largest distance."""
    hist = [h for h in sim.truth_history(vehicle) if h.t_s >= since_s - 1e-9 and (until_s is None or h.t_s < until_s)]
    if not hist:
        raise AssertionError(f"vehicle {vehicle}: no ground-truth sample from t = {since_s:.3f} s "
                             "(truth_rate_hz = 0, or the window is in the future)")  # fmt: skip
    p0 = hist[0].position_ned_m
    worst, at = 0.0, hist[0]
    for h in hist:
        d = math.dist(h.position_ned_m, p0)
        if d > worst:
            worst, at = d, h
    if worst > radius_m:
        p = at.position_ned_m
        raise AssertionError(
            f"vehicle {vehicle} left a {radius_m:g} m sphere around NED ({p0[0]:.2f}, {p0[1]:.2f}, {p0[2]:.2f}) m "
            f"(its position at t = {hist[0].t_s:.3f} s): {worst:.2f} m away at t = {at.t_s:.3f} s, NED "
            f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m, mode {at.mode}, {'armed' if at.armed else 'disarmed'}"
        )
    return worst
