"""Clock offset between the bridge and its autopilot from MAVLink TIMESYNC (docs/bridge.md, "Clocks").

The bridge asks with ``tc1 = 0, ts1 = its own time (ns)``; the autopilot answers with
``tc1 = its time (ns)`` and the same ``ts1``. With the answer received at ``t_rx`` (bridge ns),
one sample is ``offset = tc1 - (ts1 + t_rx) / 2`` (autopilot time minus bridge time, exact when
the two legs take equally long) with round trip ``t_rx - ts1``. The estimate is the offset of
the lowest-round-trip sample among the last ``window`` samples: queueing only ever lengthens a
round trip, so the shortest one has the least asymmetry. I/O-free.
"""

from __future__ import annotations

from collections import deque


class TimeSync:
    def __init__(self, window: int = 32, max_pending: int = 16) -> None:
        self.samples: deque[tuple[int, int]] = deque(maxlen=window)  # (rtt_ns, offset_ns)
        self.pending: deque[int] = deque(maxlen=max_pending)  # ts1 values we sent and not yet matched
        self.requests = 0
        self.replies = 0
        self.unmatched = 0  # replies to a ts1 we did not send (another client's, or forged)
        self.all_rtt_ns: list[int] = []
        self.all_offset_ns: list[int] = []

    def request(self, now_ns: int) -> int:
        """The ``ts1`` of a new request at bridge time ``now_ns``."""
        self.pending.append(now_ns)
        self.requests += 1
        return now_ns

    def reply(self, tc1: int, ts1: int, now_ns: int) -> bool:
        """An answer arrived at ``now_ns``; False if it does not answer one of our requests."""
        if ts1 not in self.pending or now_ns < ts1:
            self.unmatched += 1
            return False
        self.pending.remove(ts1)
        rtt = now_ns - ts1
        offset = tc1 - (ts1 + now_ns) // 2
        self.samples.append((rtt, offset))
        self.replies += 1
        if len(self.all_rtt_ns) < 100_000:
            self.all_rtt_ns.append(rtt)
            self.all_offset_ns.append(offset)
        return True

    @property
    def offset_ns(self) -> int | None:
        """Autopilot time minus bridge time, ns (None before the first answer)."""
        if not self.samples:
            return None
        return min(self.samples)[1]

    def summary(self) -> dict:
        if not self.all_rtt_ns:
            return {"requests": self.requests, "replies": 0, "unmatched": self.unmatched, "offset_s": None}
        rtt = sorted(self.all_rtt_ns)
        best = min(zip(self.all_rtt_ns, self.all_offset_ns))
        low = [o for r, o in zip(self.all_rtt_ns, self.all_offset_ns) if r <= 2 * rtt[0] + 200_000]
        offset_ns = self.offset_ns
        assert offset_ns is not None  # a reply was sampled (all_rtt_ns is not empty)
        return {
            "requests": self.requests,
            "replies": self.replies,
            "unmatched": self.unmatched,
            "offset_s": offset_ns * 1e-9,  # the current estimate (lowest round trip of the window)
            "offset_best_rtt_s": best[1] * 1e-9,
            "offset_spread_low_rtt_ms": (max(low) - min(low)) * 1e-6,  # offsets of the near-minimum round trips
            "rtt_ms": {"min": rtt[0] * 1e-6, "p50": rtt[len(rtt) // 2] * 1e-6, "max": rtt[-1] * 1e-6, "n": len(rtt)},
        }
