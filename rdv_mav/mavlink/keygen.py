"""The MAVLink 2 signing key files of a swarm (docs/SECURITY.md): which files, and writing them.

Into a key folder, for every vehicle I: ``vehicleI.key`` (what vehicle I's bridge signs its
neighbour messages with; every bridge that receives from it holds a copy) and ``autopilotI.key``
(vehicle I's autopilot link, held by its bridge and its autopilot/SITL), and ``operator.key``
(``rdv-mav land``'s land-all request, checked by every bridge; docs/phases.md). 32 random bytes
each, mode 0600. The wire layer takes the folder as an argument; ``rdv-mav keygen``, which finds it
in a scenario's ``bridge.signing_key_dir``, is :mod:`rdv_mav.bridge.keygen_cli` (D81).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rdv_mav.mavlink.signing import (
    KeyFileError,
    autopilot_key_path,
    neighbour_key_path,
    operator_key_path,
    write_key,
)


def key_paths(key_dir: Path, vehicles: Sequence[int], *, operator: bool) -> list[Path]:
    """The key files of ``vehicles`` (1-based) in ``key_dir``, and the operator's with ``operator``."""
    paths = [p for i in vehicles for p in (neighbour_key_path(key_dir, i), autopilot_key_path(key_dir, i))]
    if operator:
        paths.append(operator_key_path(key_dir))
    return paths


def write_keys(paths: Sequence[Path], *, force: bool = False) -> tuple[int, int]:
    """Write a new key at each of ``paths``; an existing one is kept unless ``force``. Returns
    ``(written, kept)``.

    Raises:
        OSError: a key could not be written; ``filename`` is set to its path.
    """
    made = kept = 0
    for path in paths:
        try:
            write_key(path, overwrite=force)
            made += 1
        except KeyFileError:
            kept += 1
        except OSError as e:
            e.filename = str(path)
            raise
    return made, kept
