"""Edge layout for the batched controller: padded neighbour slots (ELLPACK) with overflow rows.

Per-edge quantities live in arrays of shape ``(k, w, R)``: ``k`` components, ``w`` neighbour
slots, ``R`` rows. Row ``r < M`` belongs to vehicle ``r`` (``M`` vehicles in the batch), so a
per-vehicle quantity of the vehicle that owns the edge (``x_i``, ``b3_i``, ``u_i``) is a
broadcast view ``Y[:, None, :]`` with no copy, and the sum over a vehicle's neighbours is
a slot-by-slot sum of contiguous rows, much faster than ``np.add.at``, ``bincount`` per
component or ``reduceat`` (measured in docs/batched.md). Only the neighbour's quantities
(``x_j``...) need a gather, one ``np.take`` of a stacked per-vehicle table per stage.

A vehicle with more than ``w`` neighbours continues on overflow rows ``r >= M`` (their owner's
quantities are copied there, their sums added back). ``w`` minimises the padded size, so a
regular graph (ring, lattice, complete) has no padding and no overflow, and a star graph does not
pay ``n²``. Padding slots point at their own row's vehicle with weight 0 (``x_ii = 0``): every
term they produce is finite and multiplied by 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_OVERFLOW_ROW_COST = 4.0  # an overflow row costs a gather and an add.at on top of its slots


@dataclass(frozen=True, eq=False)
class EdgeLayout:
    """Directed edges ``i -> j`` (``j`` a neighbour of ``i``) arranged in ``w`` slots x ``R`` rows.

    Attributes:
        n_vehicles: ``M``.
        width: ``w``, neighbour slots per row.
        dst: ``(w, R)`` intp, the neighbour ``j`` of each slot (padding: the row's owner).
        weight: ``(w, R)`` float64, ``a_ij`` (0 on padding).
        owner: ``(R,)`` intp, the vehicle each row belongs to (``owner[r] = r`` for ``r < M``).
        n_edges: number of directed edges.
    """

    n_vehicles: int
    width: int
    dst: np.ndarray
    weight: np.ndarray
    owner: np.ndarray
    n_edges: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "_flat_dst", np.ascontiguousarray(self.dst.reshape(-1)))
        object.__setattr__(self, "_overflow_slots", np.repeat(self.owner[self.n_vehicles :], self.width))

    @property
    def n_rows(self) -> int:
        return self.owner.shape[0]

    @property
    def overflow(self) -> np.ndarray:
        """Owners of the overflow rows (rows ``M..R-1``)."""
        return self.owner[self.n_vehicles :]

    @classmethod
    def build(cls, n_vehicles: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray, *, pad_offset: int = 0) -> EdgeLayout:
        """From directed edges sorted by ``src`` (ties keep their order: the summation order).
        Every vehicle must have at least one neighbour (the graphs are connected).

        ``src`` indexes this layout's vehicles (rows); ``dst`` indexes the array gathered from,
        which may be a larger batch: this layout's vehicle ``r`` is that array's column
        ``r + pad_offset`` (where padding slots point)."""
        M = int(n_vehicles)
        src = np.asarray(src, dtype=np.intp)
        dst = np.asarray(dst, dtype=np.intp)
        weight = np.asarray(weight, dtype=np.float64)
        if np.any(np.diff(src) < 0):
            raise ValueError("EdgeLayout.build: edges must be sorted by source vehicle")
        deg = np.bincount(src, minlength=M)
        if np.any(deg == 0):
            raise ValueError(f"EdgeLayout.build: vehicle {int(np.argmin(deg)) + 1} has no neighbour")
        w = _best_width(deg)
        rows_per = -(-deg // w)  # ceil
        n_rows = M + int((rows_per - 1).sum())
        owner = np.empty(n_rows, dtype=np.intp)
        owner[:M] = np.arange(M)
        extra_owner = np.repeat(np.arange(M), rows_per - 1)
        owner[M:] = extra_owner
        # Position of each edge within its vehicle: 0..deg-1 -> (row, slot).
        start = np.concatenate([[0], np.cumsum(deg)[:-1]])
        pos = np.arange(len(src)) - start[src]
        chunk = pos // w
        slot = pos % w
        # Overflow row index of chunk c >= 1 of vehicle i: M + (number of extra rows before i) + c - 1.
        extra_before = np.concatenate([[0], np.cumsum(rows_per - 1)[:-1]])
        row = np.where(chunk == 0, src, M + extra_before[src] + chunk - 1)
        D = np.empty((w, n_rows), dtype=np.intp)
        D[:, :] = owner[None, :] + int(pad_offset)
        A = np.zeros((w, n_rows), dtype=np.float64)
        D[slot, row] = dst
        A[slot, row] = weight
        return cls(M, w, D, A, owner, len(src))

    def expand(self, Y: np.ndarray) -> np.ndarray:
        """Per-vehicle ``(k, M)`` -> per-row ``(k, R)`` (``Y`` itself when there is no overflow)."""
        if self.n_rows == self.n_vehicles:
            return Y
        return np.concatenate([Y, Y[..., self.overflow]], axis=-1)

    def gather(self, Y: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Neighbours' values: ``out[c, s, r] = Y[c, dst[s, r]]``; ``Y (k, M)``, ``out (k, w, R)``."""
        k = Y.shape[0]
        np.take(Y, self._flat_dst, axis=1, out=out.reshape(k, -1), mode="clip")  # valid by construction; 'clip' skips the bounds check (4x faster)
        return out

    def reduce(self, W: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Sum over each vehicle's neighbours: ``W (k, w, R)`` -> ``out (k, M)``, strictly in the
        order of the vehicle's edge list whatever ``w`` (slot by slot: ``np.sum`` would switch to
        pairwise summation when a layout has one row), so a swarm's sums never depend on the batch."""
        M = self.n_vehicles
        main = W[:, :, :M]
        np.copyto(out, main[:, 0])
        for s in range(1, self.width):
            out += main[:, s]
        if self.n_rows > M:
            k = W.shape[0]
            vals = W[:, :, M:].transpose(0, 2, 1).reshape(k, -1)  # (row, slot) order
            np.add.at(out, (slice(None), self._overflow_slots), vals)
        return out


def _best_width(deg: np.ndarray) -> int:
    """The slot count ``w`` minimising padded slots plus the overflow rows' extra cost."""
    M = len(deg)
    degs, counts = np.unique(deg, return_counts=True)
    best_w, best_cost = int(degs[-1]), float("inf")
    candidates = np.unique(np.concatenate([degs, np.arange(1, min(int(degs[-1]), 64) + 1)]))
    for w in candidates:
        rows = (counts * -(-degs // w)).sum()
        cost = w * rows + _OVERFLOW_ROW_COST * (rows - M)
        if cost < best_cost or (cost == best_cost and w > best_w):
            best_w, best_cost = int(w), float(cost)
    return best_w
