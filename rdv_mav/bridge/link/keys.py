"""The bridge's MAVLink 2 signing keys, read once (:func:`link_keys`, docs/SECURITY.md), pairwise
(D170): to each graph neighbour J we sign with ``linkI-J.key`` (link id J, one signed copy per
neighbour), and J's frames to us are checked with ``linkJ-I.key`` (picked by J's system id), so a key
speaks only as its sender and only to its one receiver; the autopilot link has a key of its own
(``autopilotI.key``, held by the autopilot too), which signs and checks both ways.

Owns nothing after start-up; touches only the key folder (and the signers' saved timestamps, realtime).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from rdv_mav.config.scenario import Scenario
from rdv_mav.mavlink.signing import (
    Signer,
    Verifier,
    autopilot_key_path,
    layout_error,
    link_key_path,
    read_key,
)


class LinkKeys(NamedTuple):
    """Empty/None everywhere: signing is off (no key folder)."""

    nb_signers: dict[int, Signer] = {}  # neighbour's vehicle id -> the signer of our copies to it (link id = its id)
    nb_verifier: Verifier | None = None
    ap_signer: Signer | None = None
    ap_verifier: Verifier | None = None


def check_layout(key_dir: Path, sc: Scenario, needed: Path) -> None:
    """Raise the migration error (naming the command that fixes it) if ``key_dir`` has the old layout."""
    err = layout_error(key_dir, needed, sc.source or "CONFIG")
    if err is not None:
        raise err


def link_keys(key_dir: Path | None, sc: Scenario, vid: int, nbr_ids: list[int], *, lockstep: bool,
              sign_us: Callable[[], int]) -> LinkKeys:  # fmt: skip
    """The signers on the link's clock ``sign_us``: lockstep, simulated time from a fixed start (runs repeat
    byte for byte); realtime, Unix time above the key's saved timestamp (the next run starts above it).

    Raises:
        KeyFileError: a key is missing or unsafe; an old per-sender folder names `rdv-mav keygen CONFIG`.
    """
    if key_dir is None:
        return LinkKeys()

    def signer(path: Path, link_id: int) -> Signer:
        return Signer(read_key(path), link_id, sign_us) if lockstep else Signer.for_realtime(path, link_id, sign_us)

    for j in nbr_ids[:1]:
        check_layout(key_dir, sc, link_key_path(key_dir, vid, j))
    ap_path = autopilot_key_path(key_dir, vid)
    return LinkKeys(
        nb_signers={j: signer(link_key_path(key_dir, vid, j), j) for j in nbr_ids},
        nb_verifier=Verifier({sc.vehicles[j - 1].system_id: read_key(link_key_path(key_dir, j, vid)) for j in nbr_ids}),
        ap_signer=signer(ap_path, 0),
        ap_verifier=Verifier({sc.vehicles[vid - 1].system_id: read_key(ap_path)}),
    )
