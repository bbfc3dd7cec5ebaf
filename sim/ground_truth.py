"""The SITL's ground truth: ``ground_truth.csv`` in the run folder (docs/outputs.md), one row per
vehicle at ``sitl.ground_truth_rate_hz`` of scenario time from the release on.

Owns the CSV file, its writer, the next row time and the row count. Reads the slots it is handed
(true state, thrust, armed, mode, released); changes nothing in them and sends nothing.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from sim.slot import Slot

if TYPE_CHECKING:
    from _csv import Writer as CsvWriter

HEADER = ["t_s", "vehicle", "system_id", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "qw", "qx", "qy", "qz",
          "wx_radps", "wy_radps", "wz_radps", "thrust_N", "armed", "mode", "released"]  # fmt: skip


class GroundTruth:
    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.rows = 0
        self.next_t = 0.0
        self._file: TextIO | None = None
        self._writer: CsvWriter | None = None

    def open(self, out_dir: Path) -> None:
        self._file = open(out_dir / "ground_truth.csv", "w", newline="")
        self._writer = csv.writer(self._file, lineterminator="\n")
        self._writer.writerow(HEADER)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()

    def due(self, t_scn: float, slots: Sequence[Slot]) -> None:
        """Rows for every vehicle if one is due at scenario time ``t_scn`` (the file open)."""
        if self._writer is None or t_scn + 1e-9 < self.next_t:
            return
        self.next_t += 1.0 / self.rate_hz
        ts = f"{t_scn:.6f}"
        for s in slots:
            st = s.vehicle.state
            self._writer.writerow(
                [ts, s.index + 1, s.sysid, *(repr(float(c)) for c in st), repr(float(s.vehicle.u_act)),
                 int(s.ap.armed), s.ap.mode_label, int(not s.vehicle.frozen)]
            )  # fmt: skip
            self.rows += 1
