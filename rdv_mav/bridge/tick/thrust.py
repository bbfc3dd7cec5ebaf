"""The one owner of thrust normalisation: how the paper's thrust ``u`` (N) becomes the normalised
thrust the autopilot takes, and which hover throttle the safe setpoint uses (D45, D55).

Three sources, in order of precedence:

1. the online hover estimate (``bridge.hover_estimate``, rdv_mav/bridge/hover.py), fed with the
   accelerometer and the thrust last sent;
2. the autopilot's advertised hover parameter (``bridge.hover_from_autopilot``: MPC_THR_HOVER /
   MOT_THST_HOVER), if it arrives before the first control setpoint and is plausible;
3. the vehicle block: ``x = u / max_thrust_N``, hover ``m g / max_thrust_N``.

With a hover throttle ``h`` from 1 or 2, ``x = u h / (m g)`` (the thrust that holds the vehicle is
``h``). Owns the guard's limits (their ``hover_thrust`` is the safe setpoint). No I/O.
"""

from __future__ import annotations

import math

from rdv_mav.bridge.guard import GuardLimits
from rdv_mav.bridge.hover import HoverEstimator

HOVER_PLAUSIBLE = (0.1, 0.9)  # an advertised hover outside this is not believed


class ThrustMap:
    def __init__(self, mass_kg: float, gravity_mps2: float, max_thrust_N: float, *, max_rate_radps: float,
                 thrust_min: float, thrust_max: float, max_torque_Nm: float, estimate: bool) -> None:  # fmt: skip
        self.mg = mass_kg * gravity_mps2
        self.gravity_mps2 = gravity_mps2
        self.max_thrust_N = max_thrust_N
        self.config_hover = self.mg / max_thrust_N  # m g / max_thrust_N
        self.hover = self.config_hover  # the safe setpoint's throttle
        self._bounds = (max_rate_radps, thrust_min, thrust_max, max_torque_Nm)
        self.limits = GuardLimits(*self._bounds, self.hover)
        # bridge.hover_estimate: seeded at m g / max_thrust_N (or the advertised hover, when it comes)
        self.estimator = HoverEstimator(self.hover, gravity_mps2) if estimate else None
        self.advertised_hover: float | None = None  # normalise by m g / this, not max_thrust_N
        self.x_sent: float | None = None  # the normalised thrust of the last control setpoint sent
        self.advert: dict | None = None  # what the autopilot advertised, and whether it was used

    def normaliser(self) -> float | None:
        """The hover throttle that normalises thrust now: the estimate, else the advertised value, else
        None (u / max_thrust_N)."""
        return self.estimator.hover if self.estimator is not None else self.advertised_hover

    def u_max_N(self, h: float | None) -> float:
        """Torque mode: the thrust that maps to 1."""
        return self.max_thrust_N if h is None else self.mg / h

    def normalised(self, u_N: float, h: float | None) -> float:
        """Rate mode: ``u`` as the autopilot's throttle, before the guard (u h / (m g), capped at 1)."""
        return min(u_N * h / self.mg, 1.0) if h is not None else u_N / self.max_thrust_N

    def advertised(self, name: str, value: float) -> str:
        """The autopilot's hover parameter arrived: used if plausible and before control started.
        Returns the line to log."""
        used = math.isfinite(value) and HOVER_PLAUSIBLE[0] <= value <= HOVER_PLAUSIBLE[1] and self.x_sent is None
        self.advert = {"name": name, "value": value, "used": used, "config_hover": self.config_hover}
        if not used:
            return (f"autopilot {name} = {value:g}: not used (outside 0.1..0.9, or control already running); "
                    f"normalising by m g / max_thrust_N = {self.hover:.3f}")  # fmt: skip
        line = (f"autopilot {name} = {value:g}: thrust normalised by m g / {value:g} (was m g / max_thrust_N: "
                f"{self.hover:.3f}){'; hover estimate seeded with it' if self.estimator is not None else ''}")  # fmt: skip
        self.hover = self.advertised_hover = value
        self.limits = GuardLimits(*self._bounds, value)
        if self.estimator is not None:
            self.estimator = HoverEstimator(value, self.gravity_mps2)
        return line

    def imu(self, t_s: float, acc_frd: tuple[float, float, float], q: tuple[float, float, float, float],
            v_ned: tuple[float, float, float]) -> None:  # fmt: skip
        """HIGHRES_IMU: the estimate learns from it while a control setpoint is out."""
        if self.estimator is not None and self.x_sent is not None:
            self.estimator.update(t_s, acc_frd, q, v_ned, self.x_sent)

    def sent(self, x: float | None) -> None:
        """The tick sent control thrust ``x`` (None: no control setpoint this tick)."""
        self.x_sent = x
