"""The bridge's relative mode (``sensing.mode = "relative"``, docs/sensing.md, D160-D164): the
controller's input from the vehicle's own relative sensing, no shared frame.

Owns the per-neighbour estimator (:class:`rdv_mav.sensing.RelativeEstimator`, the code the in-process
simulator runs), the observations received since the last tick, the epoch of the estimator's clock,
and the per-neighbour visibility counts of the summary. Per control tick (:meth:`RelativeMode.build`,
in place of the measurement layer's ``build``): the own gyro (ATTITUDE_QUATERNION) at its stamp, the
own thrust commanded at the previous tick, each neighbour's communicated ``u_j`` at its stamp
(RDV_NEIGHBOUR_STATE, whose absolute fields the neighbour link has already discarded), then the
observations in arrival order (one exposed after the control instant waits for a later tick), then every estimate carried to the control instant and the input built
by :func:`rdv_mav.measurement.relative.build_relative_input`. A neighbour's weight is its estimate's
fade (age since its last accepted exposure) times its link's (age of its ``(u, u̇)``, bridge.fade_*);
a neighbour never heard over the link has weight 0.

Clocks: the estimator runs in seconds on the control clock (lockstep: the SITL's time since boot;
realtime: Unix time minus the first control instant, so doubles keep µs). An observation's exposure
(µs on the observer's autopilot clock) is used as is in lockstep; in realtime it is shifted by the
smallest ``receive time - exposure`` of the last :data:`OFFSET_WINDOW` observations (a minimum-delay
clock offset, D164): the exposures keep their spacing on the sender's clock, whatever the delivery
jitter or a burst of observations sent late.
:func:`attach` does the wiring into the bridge's parts. No I/O.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

from rdv_mav.bridge.link.clock import BridgeClock
from rdv_mav.bridge.link.inbox import RelativePose
from rdv_mav.bridge.measurement import BridgeMeasurement
from rdv_mav.config.scenario import Scenario
from rdv_mav.control.inputs import LocalInput
from rdv_mav.geometry import quat_to_rot
from rdv_mav.mavlink import relative_pose
from rdv_mav.measurement.relative import build_relative_input, up_from_attitude
from rdv_mav.sensing import Observation, RelativeEstimator, fade_weight

OFFSET_WINDOW = 32  # observations the realtime clock offset is the minimum over (~64 ms for 2 neighbours at 250 Hz)
PENDING_MAX = 4096  # observations kept for the next tick (before the first tick: the newest only)


class RelativeMode:
    """Vehicle ``vid``'s relative sensing. ``neighbour_ids``: its sensing-graph neighbours (1-based;
    the control graph's); ``u_own``: returns the own thrust commanded at the previous tick (N)."""

    def __init__(self, sc: Scenario, vid: int, neighbour_ids: Sequence[int], meas: BridgeMeasurement,
                 clock: BridgeClock, u_own: Any) -> None:  # fmt: skip
        self.spec = sc.sensing
        self.vid = vid
        self.ids = list(neighbour_ids)
        self.meas = meas
        self.clock = clock
        self.u_own = u_own
        self.est = RelativeEstimator(self.ids, self.spec.estimator)
        self.pending: deque[Observation] = deque(maxlen=PENDING_MAX)
        self.offsets_us: deque[int] = deque(maxlen=OFFSET_WINDOW)
        self.epoch_us: int | None = 0 if clock.lockstep else None
        self.t_prev: float | None = None
        self.counts = {"received": 0, "invalid": 0, "wrong_observer": 0}
        # per neighbour: ticks fully in use (weight 1), fading (0 < w < 1), out (w = 0), and the oldest estimate used
        self.ticks = {j: [0, 0, 0] for j in self.ids}
        self.max_age_s = dict.fromkeys(self.ids, 0.0)

    def _s(self, t_us: int) -> float:
        if self.epoch_us is None:
            self.epoch_us = t_us
        return (t_us - self.epoch_us) * 1e-6

    def offer(self, item: RelativePose) -> None:
        """One received RDV_RELATIVE_POSE: checked, its exposure put on the control clock, queued for the tick."""
        f = item.fields
        if not relative_pose.valid(f):
            self.counts["invalid"] += 1
            return
        if f[18] != self.vid:  # not observed by this vehicle
            self.counts["wrong_observer"] += 1
            return
        exposure_us = int(f[0])
        if not self.clock.lockstep:  # the sender's clock onto ours: the minimum delay seen recently
            self.offsets_us.append(item.rx_us - exposure_us)
            exposure_us += min(self.offsets_us)
        self.counts["received"] += 1
        self.pending.append(relative_pose.observation(f, self._s(exposure_us), self._s(item.rx_us)))

    def build(self, t_us: int, u_own: float = 0.0, u_dot_own: float = 0.0) -> tuple[LocalInput, list[tuple[int, int, float]]]:
        """The controller input at ``t_us`` and, per neighbour, ``(id, seq of the (u, u̇) used, weight)``."""
        o = self.meas.own
        est = self.est
        t = self._s(t_us)
        assert o.t_att_us is not None  # the tick computes only with the own attitude in
        est.gyro(self._s(o.t_att_us), o.omega)
        if self.t_prev is not None:
            est.own_thrust(self.t_prev, self.u_own())
        table = self.meas.table
        latest = [table.latest.get(j) for j in self.ids]
        for j, nb in zip(self.ids, latest):
            if nb is not None:
                est.neighbour_thrust(j, self._s(nb.t_us), nb.u)
        keep = t - self.spec.estimator.buffer_s  # older than the gyro history: not filtered
        held: list[Observation] = []
        while self.pending:
            obs = self.pending.popleft()
            if obs.t_exposure_s > t + 1e-9:  # exposed after this control instant (a sender's clock ahead): later
                held.append(obs)
            elif obs.t_exposure_s >= keep:
                est.observe(obs)
        self.pending.extend(held)
        estimates = est.estimates(t)
        thrusts = [(0.0, 0.0) if nb is None else (nb.u, nb.u_dot) for nb in latest]
        p = self.spec.estimator
        inp, fades = build_relative_input(up_from_attitude(quat_to_rot(o.q)), o.omega, self.ids, estimates, thrusts,
                                          p.fade_start_s, p.fade_end_s)  # fmt: skip
        nbs, used = [], []
        for k, (j, nb, f, e) in enumerate(zip(self.ids, latest, fades, estimates)):
            w = 0.0 if nb is None else f * fade_weight((t_us - nb.t_us) * 1e-6, self.meas.fade_start, self.meas.fade_end)
            n_in = inp.neighbours[k]
            nbs.append(n_in if w == n_in.fade else n_in._replace(fade=w))
            used.append((j, 0 if nb is None else nb.seq, w))
            self.ticks[j][0 if w == 1.0 else (1 if w > 0.0 else 2)] += 1
            if e is not None and e.age_s > self.max_age_s[j]:
                self.max_age_s[j] = e.age_s
        self.t_prev = t
        return inp._replace(neighbours=tuple(nbs)), used

    def summary(self) -> dict:
        """The ``sensing`` block of the bridge's summary.json."""
        st = self.est.stats()
        rows = {}
        for j in self.ids:
            s = st[j]
            used, fading, out = self.ticks[j]
            rows[str(j)] = {"ticks_in_use": used, "ticks_fading": fading, "ticks_out": out,
                            "max_age_s": self.max_age_s[j], "accepted": s.accepted, "rejected": s.rejected,
                            "late": s.late, "reinits": s.reinits,
                            "nis_mean_per_dof": None if s.nis_mean is None else s.nis_mean / s.nis_dof,
                            "nis_max": s.nis_max}  # fmt: skip
        return {"mode": self.spec.mode, "model": self.spec.model, "observations": dict(self.counts),
                "untracked": self.est.unknown, "neighbours": rows}


def attach(sc: Scenario, index: int, clock: BridgeClock, parts: Any) -> RelativeMode | None:
    """Relative mode wired into a bridge's parts (``parts``: the :class:`~rdv_mav.bridge.daemon.Bridge`,
    its ``meas``, ``control``, ``inbox``, ``nlink`` and ``tick_io`` built); None in the shared frame."""
    if not sc.sensing.relative:
        return None
    control = parts.control
    rel = RelativeMode(sc, index + 1, [j + 1 for j in sc.neighbours(index)], parts.meas, clock, lambda: control.u_N)
    control.build = rel.build
    parts.inbox.relative = True  # RDV_RELATIVE_POSE of our own system is taken
    parts.nlink.relative = True  # the neighbours' absolute fields are discarded on receipt
    parts.tick_io.share_state = False  # and ours are not sent
    parts.log(f"sensing.mode = relative: {len(rel.ids)} neighbour tracks from RDV_RELATIVE_POSE, no shared frame")
    return rel
