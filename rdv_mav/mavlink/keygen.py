"""The MAVLink 2 signing key files of a swarm (docs/SECURITY.md): which files, and writing them.

Into a key folder (pairwise keys, D170): for every direction of every neighbour-link edge J->I,
``linkJ-I.key`` (what bridge J signs its frames to bridge I with; only J and I hold it); for every
vehicle I, ``autopilotI.key`` (vehicle I's autopilot link, held by its bridge and its autopilot/SITL)
and ``operatorI.key`` (``rdv-mav land``'s land-all request to bridge I, held by the operator and
bridge I; docs/phases.md). 32 random bytes each, mode 0600. The layout before D170 (one key per
sender, ``vehicleI.key`` and ``operator.key``) is removed once the new one is complete. The wire layer
takes the folder as an argument; ``rdv-mav keygen``, which finds it in a scenario's
``bridge.signing_key_dir`` and the edges in its graph, is :mod:`rdv_mav.bridge.keygen_cli` (D81).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

from rdv_mav.mavlink.signing import (
    KeyFileError,
    autopilot_key_path,
    link_key_path,
    old_layout_files,
    operator_key_path,
    write_key,
)


def key_paths(key_dir: Path, vehicles: Sequence[int], edges: Iterable[tuple[int, int]]) -> list[Path]:
    """The key files of ``vehicles`` (1-based) in ``key_dir``: their autopilot and operator keys and both
    directions of every edge of ``edges`` (pairs of 1-based vehicles) that touches one of them."""
    want = set(vehicles)
    paths = [p for i in vehicles for p in (autopilot_key_path(key_dir, i), operator_key_path(key_dir, i))]
    pairs = sorted({(a, b) for i, j in edges for a, b in ((i, j), (j, i)) if a != b and (a in want or b in want)})
    paths += [link_key_path(key_dir, a, b) for a, b in pairs]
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


def remove_old_layout(key_dir: Path) -> list[Path]:
    """Remove the per-sender keys of the layout before D170 (with their saved timestamps and locks);
    the files removed. Call only once the pairwise layout is complete."""
    gone = []
    for key in old_layout_files(key_dir):
        for p in (key, Path(f"{key}.timestamp"), Path(f"{key}.lock")):
            if p.exists():
                p.unlink()
                gone.append(p)
    return gone
