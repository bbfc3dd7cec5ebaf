"""The bridge's MAVLink 2 signing keys, read once (:func:`link_keys`, docs/SECURITY.md): our own neighbour
key signs what we send to the neighbours, each neighbour's key (picked by its system id) checks its
frames, so a stolen key speaks only as its vehicle; the autopilot link has a key of its own
(``autopilotI.key``, held by the autopilot too), which signs and checks both ways.

Owns nothing after start-up; touches only the key folder (and the signers' saved timestamps, realtime).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from rdv_mav.config.scenario import Scenario
from rdv_mav.mavlink.signing import Signer, Verifier, autopilot_key_path, neighbour_key_path, read_key


class LinkKeys(NamedTuple):
    """None everywhere: signing is off (no key folder)."""

    nb_signer: Signer | None = None
    nb_verifier: Verifier | None = None
    ap_signer: Signer | None = None
    ap_verifier: Verifier | None = None


def link_keys(key_dir: Path | None, sc: Scenario, vid: int, nbr_ids: list[int], *, lockstep: bool,
              sign_us: Callable[[], int]) -> LinkKeys:  # fmt: skip
    """The signers on the link's clock ``sign_us``: lockstep, simulated time from a fixed start (runs repeat
    byte for byte); realtime, Unix time above the key's saved timestamp (the next run starts above it)."""
    if key_dir is None:
        return LinkKeys()

    def signer(path: Path) -> Signer:
        return Signer(read_key(path), 0, sign_us) if lockstep else Signer.for_realtime(path, 0, sign_us)

    ap_path = autopilot_key_path(key_dir, vid)
    return LinkKeys(
        nb_signer=signer(neighbour_key_path(key_dir, vid)),
        nb_verifier=Verifier({sc.vehicles[j - 1].system_id: read_key(neighbour_key_path(key_dir, j)) for j in nbr_ids}),
        ap_signer=signer(ap_path),
        ap_verifier=Verifier({sc.vehicles[vid - 1].system_id: read_key(ap_path)}),
    )
