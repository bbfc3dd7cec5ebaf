"""Why a vehicle's supervisor gave up (:class:`Failure`): a kind with a message, beside the detailed
text in ``summary.json`` (``failure_kind`` and ``failure``; docs/outputs.md), so a study can count
failures by kind without parsing sentences (RotorPy's ``ExitStatus`` is the model)."""

from __future__ import annotations

from enum import StrEnum


class Failure(StrEnum):
    ARMING_REFUSED = "arming_refused"
    NOT_ARMED = "not_armed"
    NOT_HEALTHY = "not_healthy"
    MODE_NOT_ACCEPTED = "mode_not_accepted"
    DISARMED = "disarmed"
    BRIDGE = "bridge"

    @property
    def message(self) -> str:
        return _MESSAGES[self]


def arming_failure(attempts: int, refusals: int, last_refusal: str | None) -> tuple[str, Failure]:
    """Why arming ended after ``attempts`` ARM requests (bridge.max_arm_attempts) of which the autopilot
    refused ``refusals`` (``last_refusal``: the result and the reason it gave): the one give-up of both
    plans (the entry plan's mid-air arming and the flight plan's on the ground)."""
    if refusals:
        return (f"the autopilot refused to arm {refusals} times in {attempts} attempts (last: {last_refusal}); fix "
                "the cause it names, or raise bridge.max_arm_attempts", Failure.ARMING_REFUSED)  # fmt: skip
    return (f"not armed after {attempts} attempts (bridge.max_arm_attempts) and no refusal came back: is the "
            "autopilot answering COMMAND_LONG from this component?", Failure.NOT_ARMED)  # fmt: skip


_MESSAGES = {
    Failure.ARMING_REFUSED: "the autopilot refused to arm bridge.max_arm_attempts times (its STATUSTEXT says why)",
    Failure.NOT_ARMED: "not armed after bridge.max_arm_attempts attempts (no refusal came back)",
    Failure.NOT_HEALTHY: "the autopilot did not report healthy within bridge.phases.health_timeout_s",
    Failure.MODE_NOT_ACCEPTED: "the autopilot did not accept the control mode in time (ArduPilot: the EKF's position)",
    Failure.DISARMED: "the vehicle was disarmed, or left the control mode, before the flight plan handed over",
    Failure.BRIDGE: "the bridge gave up (see failure)",
}
