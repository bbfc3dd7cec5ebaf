"""``rdv-mav link``: an impairing UDP proxy for any UDP path (docs/link.md).

Also runnable on its own: ``python -m rdv_mav.link.cli --listen ... --to ...``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_OK, EXIT_ERROR, EXIT_CONFIG = 0, 1, 2
HELP = "an impairing UDP proxy (delay, jitter, loss, bursts, duplication, reordering, corruption, bandwidth, partitions)"
DESCRIPTION = (
    "Forward UDP datagrams from --listen to --to and back (like a NAT: each client address gets its own "
    "target-facing port), impairing each direction on the wall clock. Partition times are seconds since the proxy "
    "started. Prints its counters on exit (SIGINT/SIGTERM or --duration); --stats writes them as JSON."
)


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("link", help=HELP, description=DESCRIPTION)
    _add_args(p)
    return p


def _add_args(p: argparse.ArgumentParser) -> None:
    from rdv_mav.link.spec import add_impairment_flags

    p.add_argument("--listen", metavar="HOST:PORT", help="where clients send (port 0: any free port, printed)")
    p.add_argument("--to", metavar="HOST:PORT", help="where to forward (the target: an autopilot, a bridge, ...)")
    p.add_argument("--config", metavar="FILE", help="a TOML file with [links.NAME] tables (needs --link)")
    p.add_argument("--link", metavar="NAME", help="which [links.NAME] of --config to run")
    p.add_argument("--seed", type=int, metavar="N", help="seed of the impairment draws (default: the link's seed, else 0)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--max-clients", type=int, default=16, metavar="N", help="client addresses remembered (default 16)")
    p.add_argument("--per-client", action="store_true",
                   help="impair each client's traffic on its own channels (seeded by its address), e.g. one proxy in "
                   "front of a bridge's neighbour port: one link per sending neighbour")  # fmt: skip
    p.add_argument("--from", dest="source", metavar="HOST:PORT",
                   help="bind the target-facing socket here (one client only), so the target sees the proxy at a "
                   "fixed address: for receivers that check the source, e.g. a bridge's neighbour link "
                   "(bridge.peer_hosts; docs/link.md)")  # fmt: skip
    p.add_argument("--stats", metavar="FILE", help="write the counters as JSON here on exit")
    p.add_argument("--quiet", action="store_true", help="no counters on stderr at exit")
    add_impairment_flags(p)


def _fail(msg: str) -> int:
    print(f"rdv-mav link: {msg}", file=sys.stderr)
    return EXIT_CONFIG


def build_proxy(args: argparse.Namespace):
    """The configured :class:`LinkProxy` (not yet bound); ConfigError/ValueError name the fix."""
    from rdv_mav.config.errors import ConfigError
    from rdv_mav.link.config import load_link, parse_addr
    from rdv_mav.link.proxy import LinkProxy
    from rdv_mav.link.spec import FLAG_OF, KEY_OF_FIELD, fields_from_flags, merge_spec

    if (args.config is None) != (args.link is None):
        raise ConfigError("--config FILE and --link NAME go together")
    cfg = load_link(args.config, args.link) if args.config else None
    listen = parse_addr(args.listen, "--listen", allow_port_0=True) if args.listen else (cfg.listen if cfg else None)
    to = parse_addr(args.to, "--to") if args.to else (cfg.to if cfg else None)
    if listen is None or to is None:
        where = f" (not in [links.{args.link}] either)" if cfg else ""
        raise ConfigError(f"--listen HOST:PORT and --to HOST:PORT are required{where}")
    source = parse_addr(args.source, "--from") if args.source else None
    if source is not None and (args.per_client or (cfg and cfg.per_client)):
        raise ConfigError("--from HOST:PORT gives the link one target-facing address, so one client: drop --per-client")
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed {args.seed}: must be >= 0")
    if args.max_clients < 1:
        raise ConfigError(f"--max-clients {args.max_clients}: must be >= 1")
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration {args.duration}: must be > 0")
    origin = ""  # messages then read "rdv-mav link: --loss 2: ..."
    both = fields_from_flags(args, "", origin)
    specs = {}
    for d in ("up", "down"):
        mine = fields_from_flags(args, f"{d}-", origin)
        layers = ([cfg.both, getattr(cfg, d)] if cfg else []) + [both, mine]
        names = {f: f"{k} (--{FLAG_OF[k.split('/')[0]]} or --{d}-{FLAG_OF[k.split('/')[0]]})" for f, k in KEY_OF_FIELD.items()}
        specs[d] = merge_spec(layers, f"{d} direction", names)
    seed = args.seed if args.seed is not None else (cfg.seed if cfg and cfg.seed is not None else 0)
    return LinkProxy(listen, to, specs["up"], specs["down"], seed=seed, max_clients=args.max_clients,
                     name=args.link or "", per_client=args.per_client or bool(cfg and cfg.per_client),
                     source=source)  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from rdv_mav.config.errors import ConfigError
    from rdv_mav.link.proxy import ProxyError, format_stats

    try:
        proxy = build_proxy(args)
    except (ConfigError, ValueError) as e:
        return _fail(str(e))
    try:
        bound = proxy.open()
    except ProxyError as e:
        return _fail(str(e))
    up, down = proxy.up, proxy.down
    desc = "ideal" if up.ideal and down.ideal else "impaired"
    print(f"rdv-mav link: listening on {bound[0]}:{bound[1]} -> {proxy.to[0]}:{proxy.to[1]} ({desc}, seed {proxy.seed}; "
          f"t = 0 at CLOCK_MONOTONIC {proxy.t0:.6f} s)", file=sys.stderr, flush=True)  # fmt: skip
    try:
        stats = proxy.run(args.duration)
    except KeyboardInterrupt:  # a signal before the handlers were installed
        proxy.close()
        stats = proxy.stats()
    if not args.quiet:
        print(format_stats(stats), file=sys.stderr, flush=True)
    if args.stats:
        try:
            Path(args.stats).write_text(json.dumps(stats, indent=2) + "\n")
        except OSError as e:
            print(f"rdv-mav link: --stats {args.stats}: cannot write ({e.strerror})", file=sys.stderr)
            return EXIT_ERROR
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rdv-mav link", description=DESCRIPTION)
    _add_args(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
