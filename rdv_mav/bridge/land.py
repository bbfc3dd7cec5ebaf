"""``rdv-mav land CONFIG``: tell a running swarm to land, every vehicle (docs/phases.md).

Sends RDV_PHASE with vehicle_id 0 and a land sequence number to every bridge's neighbour port
(``bridge.peer_hosts[j-1]:neighbour_port_base + j - 1``), from the operator's address
(``bridge.phases.operator_host:operator_port``, the only non-bridge address a bridge accepts it
from); with ``bridge.signing_key_dir`` set, one copy per bridge, signed with that bridge's own
operator key ``operatorI.key`` (link id I; D170), so that no bridge holds a key that passes for the
operator at another. Each bridge with
``bridge.phases`` on stops streaming and commands its autopilot to land (PX4: MAV_CMD_NAV_LAND;
ArduPilot: LAND mode), and relays the request to its graph neighbours (attributed to it there:
docs/phases.md). The request carries the run's id (``--run-id``, default ``bridge.phases.run_id``;
``rdv-mav swarm`` draws one per realtime run and writes it to ``OUT/run_id``) and its send time: a
bridge drops a request of another run or older than ``bridge.phases.max_message_age_s``, so a
recorded request cannot land a later run. Realtime bridges only: a lockstep bridge has no neighbour
socket (its neighbour traffic goes through the SITL's radio).
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from rdv_mav.cli_args import add_scenario_args

if TYPE_CHECKING:
    from rdv_mav.bridge.config import BridgeConfig
    from rdv_mav.config import Scenario


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    p = sub.add_parser("land", help="tell a running swarm (bridge.phases on) to land, every vehicle",
                       description="Send the land-all request (RDV_PHASE, signed when bridge.signing_key_dir is "
                       "set) to every bridge's neighbour port, from bridge.phases.operator_host:operator_port.")  # fmt: skip
    add_scenario_args(p, run=False)
    p.add_argument("--seq", type=int, default=1, metavar="N",
                   help="land request sequence number, 1..65535 (a bridge acts on a number higher than it has seen)")  # fmt: skip
    p.add_argument("--repeat", type=int, default=3, metavar="K", help="send K times, 0.2 s apart (UDP may drop one)")
    p.add_argument("--run-id", type=int, default=None, metavar="ID",
                   help="the run to land (rdv-mav swarm prints it and writes OUT/run_id; default: bridge.phases.run_id)")  # fmt: skip
    return p


def send_land(sc: Scenario, cfg: BridgeConfig, *, seq: int = 1, repeat: int = 3, run_id: int | None = None,
              log: Callable[[str], None] = print) -> int:  # fmt: skip
    """Send the request; the number of datagrams sent."""
    from rdv_mav.mavlink import dialect as mavlink
    from rdv_mav.mavlink.signing import Signer, layout_error, operator_key_path, resolve_key_dir

    pc = cfg.phases
    run = pc.run_id if run_id is None else run_id
    signers: list[Signer] = []
    key_dir = resolve_key_dir(sc.source, cfg.signing_key_dir)
    if key_dir is not None:
        err = layout_error(key_dir, operator_key_path(key_dir, 1), sc.source or "CONFIG")
        if err is not None:
            raise err
        try:
            for j in range(1, sc.n + 1):
                signers.append(Signer.for_realtime(operator_key_path(key_dir, j), j, lambda: int(time.time() * 1e6)))
        except BaseException:
            for sg in signers:
                if sg.lock is not None:
                    sg.lock.release()
            raise
    mav = mavlink.MAVLink(None, srcSystem=pc.operator_system_id, srcComponent=190)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    try:
        sock.bind((pc.operator_host, pc.operator_port))
        for k in range(repeat):
            data = mav.rdv_phase_encode(int(time.time() * 1e6), 0, 0, 0, seq, 0, 0, 0, run, 0).pack(mav)
            mav.seq = (mav.seq + 1) % 256
            for j in range(1, sc.n + 1):
                copy = signers[j - 1].sign(data) if signers else data
                sock.sendto(copy, (cfg.peer_hosts[j - 1], cfg.neighbour_port_base + j - 1))
                sent += 1
            if k + 1 < repeat:
                time.sleep(0.2)
    finally:
        sock.close()
        for sg in signers:
            sg.save()
            if sg.lock is not None:
                sg.lock.release()
    log(f"land-all request {seq} of run {run} sent to {sc.n} bridges ({'signed' if signers else 'unsigned'}) from "
        f"{pc.operator_host}:{pc.operator_port}")  # fmt: skip
    return sent


def run(args: argparse.Namespace) -> int:
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.config import ConfigError
    from rdv_mav.mavlink.signing import KeyFileError
    from rdv_mav.scenarios.load import load_scenario

    if not 1 <= args.seq <= 65535 or args.repeat < 1 or not (args.run_id is None or 0 <= args.run_id < 1 << 32):
        print("rdv-mav land: --seq must be 1..65535, --repeat >= 1, --run-id 0..4294967295", file=sys.stderr)
        return 2
    try:
        sc = load_scenario(args.config, args.set)
        cfg = parse_bridge(sc)
        send_land(sc, cfg, seq=args.seq, repeat=args.repeat, run_id=args.run_id)
    except (ConfigError, KeyFileError) as e:
        print(f"rdv-mav land: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"rdv-mav land: {e}", file=sys.stderr)
        return 1
    return 0
