"""``rdv-mav keygen CONFIG``: the MAVLink 2 signing keys a scenario names (docs/SECURITY.md).

Writes, into ``bridge.signing_key_dir``, for every vehicle I: ``vehicleI.key`` (what vehicle I's
bridge signs its neighbour messages with; every bridge that receives from it holds a copy) and
``autopilotI.key`` (vehicle I's autopilot link, held by its bridge and its autopilot/SITL), and
``operator.key`` (``rdv-mav land``'s land-all request, checked by every bridge; docs/phases.md). 32
random bytes each, mode 0600. Prints the paths, never a key.
"""

from __future__ import annotations

import argparse
import sys

from rdv_mav.cli_args import add_scenario_args


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "keygen",
        help="make the MAVLink 2 signing key files a scenario names",
        description="Write one neighbour-link key and one autopilot-link key per vehicle (32 random bytes, "
        "mode 0600) into bridge.signing_key_dir. Existing keys are kept unless --force.",
    )
    add_scenario_args(p, run=False)
    p.add_argument("--vehicle", type=int, action="append", metavar="I", help="only vehicle I (repeatable; default: all)")
    p.add_argument("--force", action="store_true", help="replace existing keys (every holder then needs the new ones)")
    return p


def run(args: argparse.Namespace) -> int:
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.config import ConfigError, load_scenario
    from rdv_mav.mavlink.signing import (
        KeyFileError,
        autopilot_key_path,
        neighbour_key_path,
        operator_key_path,
        resolve_key_dir,
        write_key,
    )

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
    made = kept = 0
    paths = [p for i in ids for p in (neighbour_key_path(d, i), autopilot_key_path(d, i))]
    if not args.vehicle:
        paths.append(operator_key_path(d))
    for path in paths:
        try:
            write_key(path, overwrite=args.force)
            made += 1
        except KeyFileError:
            kept += 1
        except OSError as e:
            print(f"rdv-mav keygen: {path}: {e.strerror}", file=sys.stderr)
            return 2
    print(f"{d}: {made} key(s) written" + (f", {kept} existing kept (--force replaces them)" if kept else ""))
    return 0
