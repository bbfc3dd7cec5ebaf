"""The one supervisor of a vehicle: what the bridge asks of its autopilot, when, and when it stops
(docs/architecture.md). Plans (``entry.py``: configure the link, the paper's mid-air start, failsafe
recovery and the hand-back after a pilot takes over; ``flight.py``: the flight from the ground) share
one :class:`~rdv_mav.bridge.supervisor.facts.Facts`, one :class:`~rdv_mav.bridge.supervisor.actions.Action`
type and one :class:`~rdv_mav.bridge.supervisor.actions.Retry` policy. Pure logic: no I/O, no clock of
its own; the daemon carries the actions out."""
