"""``rdv-mav keygen CONFIG``: the MAVLink 2 signing keys a scenario names (docs/SECURITY.md).

Finds the key folder in the scenario's ``bridge.signing_key_dir`` and the neighbour-link edges in its
graph (:meth:`~rdv_mav.config.Scenario.link_neighbours`: all pairs with the separation guard on) and
writes the pairwise files of :mod:`rdv_mav.mavlink.keygen` into it (D170); an old per-sender folder is
migrated (its autopilot keys kept, its per-sender keys removed). Prints counts, never a key.
"""

from __future__ import annotations

import argparse
import sys

from rdv_mav.cli_args import add_scenario_args


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "keygen",
        help="make the MAVLink 2 signing key files a scenario names",
        description="Write the pairwise signing keys into bridge.signing_key_dir (32 random bytes each, mode "
        "0600): linkJ-I.key per direction of each graph edge, operatorI.key and autopilotI.key per vehicle. "
        "Existing keys are kept unless --force; the per-sender keys of the old layout (vehicleI.key, "
        "operator.key) are removed.",
    )
    add_scenario_args(p, run=False)
    p.add_argument("--vehicle", type=int, action="append", metavar="I", help="only vehicle I (repeatable; default: all)")
    p.add_argument("--force", action="store_true", help="replace existing keys (every holder then needs the new ones)")
    return p


def run(args: argparse.Namespace) -> int:
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.config import ConfigError
    from rdv_mav.mavlink.keygen import key_paths, remove_old_layout, write_keys
    from rdv_mav.mavlink.signing import resolve_key_dir
    from rdv_mav.scenarios.load import load_scenario

    try:
        sc = load_scenario(args.config, args.set)
        d = resolve_key_dir(sc.source, parse_bridge(sc).signing_key_dir)
    except ConfigError as e:
        print(f"rdv-mav keygen: {e}", file=sys.stderr)
        return 2
    if d is None:
        print(f"rdv-mav keygen: {args.config}: bridge.signing_key_dir is not set; name the folder for the keys, e.g. "
              "--set bridge.signing_key_dir='\"keys\"'", file=sys.stderr)  # fmt: skip
        return 2
    ids = args.vehicle or list(range(1, sc.n + 1))
    bad = [i for i in ids if not 1 <= i <= sc.n]
    if bad:
        print(f"rdv-mav keygen: --vehicle {bad[0]}: the scenario has vehicles 1..{sc.n}", file=sys.stderr)
        return 2
    edges = [(i + 1, j + 1) for i in range(sc.n) for j in sc.link_neighbours(i)]
    try:
        made, kept = write_keys(key_paths(d, ids, edges), force=args.force)
        gone = remove_old_layout(d) if not args.vehicle else []
    except OSError as e:
        print(f"rdv-mav keygen: {e.filename}: {e.strerror}", file=sys.stderr)
        return 2
    print(f"{d}: {made} key(s) written" + (f", {kept} existing kept (--force replaces them)" if kept else "")
          + (f"; {sum(p.suffix == '.key' for p in gone)} old per-sender key(s) removed" if gone else ""))  # fmt: skip
    return 0
