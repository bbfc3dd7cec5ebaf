"""The vehicles' radio (:class:`Radio`): relays what a client sends for its graph neighbours
(e.g. the bridge's RDV_NEIGHBOUR_STATE) to their clients, impaired and delayed, in order.

Owns the delivery heap (deliver at t, submission order, to slot, packet), the per-edge
:class:`~rdv_mav.link.impairment.ImpairedChannel` objects from the release on, and the relay lists
(whom each vehicle's packets go to). A signed frame with a link id names its one receiver (the
bridges sign one copy per neighbour with that edge's key, link id = the neighbour's vehicle id, D170):
it goes to that neighbour only. Returns what is due; never sends, never counts in a slot, and
reads no clock but the simulated times it is handed.
"""

from __future__ import annotations

import heapq

from rdv_mav.link.impairment import IDEAL, ChannelCounters, ImpairedChannel, derive_seed
from sim.config import SitlConfig
from sim.failures import RadioLoss


class Radio:
    """``neighbours[i]``: the slots vehicle ``i``'s packets are relayed to (its graph neighbours, or
    everyone with the separation guard on: safety data go all-to-all, docs/separation.md);
    ``tick_s``: the control tick; ``grid_s``: the delivery grid (the tick in lockstep, the physics
    step in realtime)."""

    def __init__(self, cfg: SitlConfig, neighbours: list[list[int]], *, seed: int, tick_s: float, grid_s: float) -> None:
        self.cfg = cfg
        self.neighbours = neighbours
        self.seed = seed
        self.tick_s = tick_s
        self.grid_s = grid_s
        self.queue: list[tuple[float, int, int, bytes]] = []  # heap: (deliver at t, order, to slot, packet)
        self.order = 0  # ties in delivery time go in submission order
        self.channels: dict[tuple[int, int], ImpairedChannel] | None = None  # (src, dst) slots; from the release
        self.fault_loss = RadioLoss(cfg.fault_entries, seed)  # [[faults]] neighbour_loss windows (sim/failures.py)
        self.misrouted: dict[int, int] = {}  # per source slot: signed copies whose link id names no neighbour of it

    def submit(self, src: int, packet: bytes, t: float, t_release: float | None) -> None:
        """Relay ``packet`` from slot ``src`` at simulated time ``t`` to the client of every graph
        neighbour: at the first tick (realtime: physics step) at or after its delivery time, never
        before ``latency_ticks`` ticks. From the release on (``t_release`` set), each directed edge is
        an :class:`ImpairedChannel` on scenario time (seconds since the release), seeded from the run
        seed and the edge alone, so lockstep runs repeat exactly and the warm-up (wall-paced,
        variable) never consumes draws."""
        floor = t + self.cfg.radio_latency_ticks * self.tick_s - 1e-9
        q = self.queue
        chans = self.channels
        if chans is None and t_release is not None:
            chans = self.channels = self._open()
        for j in self._receivers(src, packet):
            if chans is None:
                self.order += 1
                heapq.heappush(q, (floor, self.order, j, packet))
                continue
            assert t_release is not None  # the channels are opened at the release
            if self.fault_loss.faults and self.fault_loss.drops(src, j, t - t_release, packet):
                continue
            for t_d, pkt in chans[src, j].submit(t - t_release, packet):
                due = t_release + t_d - 1e-9
                self.order += 1
                heapq.heappush(q, (due if due > floor else floor, self.order, j, pkt))

    def _receivers(self, src: int, packet: bytes) -> list[int]:
        """Every graph neighbour of ``src``; a signed MAVLink 2 frame with link id L > 0: slot L - 1 only."""
        nbrs = self.neighbours[src]
        if len(packet) < 25 or packet[0] != 0xFD or not packet[2] & 0x01 or len(packet) != packet[1] + 25:
            return nbrs
        link = packet[-13]
        if link == 0:
            return nbrs
        if link - 1 in nbrs:
            return [link - 1]
        self.misrouted[src] = self.misrouted.get(src, 0) + 1
        return []

    def _open(self) -> dict[tuple[int, int], ImpairedChannel]:
        """One channel per directed graph edge, told how the radio delivers (at least
        ``latency_ticks`` later, on the delivery grid), so that partitions are judged on the
        instants packets really arrive."""
        specs = self.cfg.radio_links
        floor = self.cfg.radio_latency_ticks * self.tick_s
        return {
            (i, j): ImpairedChannel(specs.get((i, j), IDEAL), derive_seed(self.seed, "sitl.radio", i + 1, j + 1),
                                    min_delay_s=floor, grid_s=self.grid_s)  # fmt: skip
            for i in range(len(self.neighbours))
            for j in self.neighbours[i]
        }

    def due(self, t: float) -> list[tuple[int, bytes]]:
        """The packets due by ``t`` (taken off the queue), in delivery order: (to slot, packet)."""
        q = self.queue
        if not q or q[0][0] > t:
            return []
        out = []
        while q and q[0][0] <= t:
            _, _, j, pkt = heapq.heappop(q)
            out.append((j, pkt))
        return out

    def summary(self, index: int) -> dict:
        """Impairment counters of the links into and out of slot ``index`` since the release
        (vehicle ids 1-based); ``in`` and ``out`` are their sums."""
        chans = self.channels or {}
        inbound, outbound = ChannelCounters(), ChannelCounters()
        links_in = {}
        for (i, j), ch in sorted(chans.items()):
            if j == index:
                links_in[str(i + 1)] = ch.counters.as_dict()
                inbound.add(ch.counters)
            if i == index:
                outbound.add(ch.counters)
        out = {"impaired": bool(self.cfg.radio_links), "in": inbound.as_dict(), "out": outbound.as_dict(),
               "links_in": links_in, "pending": sum(1 for e in self.queue if e[2] == index),
               "misrouted": self.misrouted.get(index, 0)}  # fmt: skip
        if self.fault_loss.faults:
            out["fault_lost"] = self.fault_loss.lost_by(index)
        return out
