"""Per-frame cost of the signing verifier's checks, before and after issue 19 (docs/SECURITY.md, D173).

Times, in one process and interleaved (so that the machine's load hits both alike), the verifier of
a given older revision (default 62e9ff3, before issue 19: no future bound, no impersonation check,
one key per sender) and today's, on the frames a bridge really sees: one RDV_NEIGHBOUR_STATE
accepted (the hot path), one wrongly signed (`bad_signature`), one signed with another key the
bridge holds (`impersonation` today, `bad_signature` before), one stamped 2^47-1 (`future` today;
before, accepted and the stream locked), and the sending side: one frame signed once (before) versus
once per neighbour (today, two neighbours). Each figure is the median over ``--repeats`` runs of
``--number`` calls, in µs per call; the load average is printed with it.

    .venv/bin/python tools/verify_bench.py                       # ~20 s
    .venv/bin/python tools/verify_bench.py --before d0924dd --json /tmp/v.json
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdv_mav.mavlink import dialect as mavlink  # noqa: E402
from rdv_mav.mavlink import signing as today  # noqa: E402

NOW_US = 1_800_000_000_000_000
K1, K2, K3, KOP = (bytes([i]) * 32 for i in (1, 2, 3, 9))


def load_before(rev: str):
    """rdv_mav/mavlink/signing.py as it was at ``rev`` (git), imported under another name."""
    text = subprocess.run(["git", "show", f"{rev}:rdv_mav/mavlink/signing.py"], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout  # fmt: skip
    d = tempfile.mkdtemp(prefix="rdv-verify-bench-")
    path = Path(d) / "signing_before.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("signing_before", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def frames(mod) -> dict[str, bytes]:
    mav = mavlink.MAVLink(None, 2, 191)
    f = mav.rdv_neighbour_state_encode(1, 1, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 19.6, 0, 2, 1).pack(mav)
    return {
        "plain": f,
        "good": mod.Signer(K2, 1, lambda: NOW_US).sign(f),
        "bad_key": mod.Signer(bytes(range(32)), 1, lambda: NOW_US).sign(f),
        "other_key": mod.Signer(K3, 1, lambda: NOW_US).sign(f),  # another key bridge 1 holds (vehicle 3's)
        "future": mod.Signer(K2, 1, lambda: 0, start=2**47 - 2).sign(f),
    }


def cases(mod, new: bool) -> dict:
    fr = frames(mod)
    keys = {2: K2, 3: K3, 250: KOP}  # bridge 1 of a triangle: its two neighbours' keys and the operator's
    v = mod.Verifier(keys)
    signers = [mod.Signer(K2, j, lambda: NOW_US) for j in ((1, 3) if new else (0,))]

    def accept():
        v.streams.clear()
        v.check(fr["good"], NOW_US)

    def sign_all():
        for s in signers:
            s.sign(fr["plain"])

    return {
        "verify accepted": accept,
        "verify wrong key (bad_signature)": lambda: v.check(fr["bad_key"], NOW_US),
        "verify another held key (impersonation)": lambda: v.check(fr["other_key"], NOW_US),
        "verify stamped 2^47-1 (future)": lambda: (v.streams.clear(), v.check(fr["future"], NOW_US)),
        "sign one message for the neighbours": sign_all,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", default="62e9ff3", help="the revision to compare with (default: before issue 19)")
    ap.add_argument("--repeats", type=int, default=31)
    ap.add_argument("--number", type=int, default=20000)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    before = load_before(args.before)
    b, a = cases(before, False), cases(today, True)
    times: dict[str, dict[str, list[float]]] = {k: {"before": [], "now": []} for k in a}
    for _ in range(args.repeats):
        for name in a:
            for label, fn in (("before", b[name]), ("now", a[name])):
                times[name][label].append(timeit.timeit(fn, number=args.number) / args.number * 1e6)
    load = os.getloadavg()
    res = {k: {lab: statistics.median(v) for lab, v in d.items()} for k, d in times.items()}
    print(f"per call, µs, median of {args.repeats} x {args.number}; before = {args.before}; "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")  # fmt: skip
    for k, d in res.items():
        print(f"  {k:44s} before {d['before']:6.2f}   now {d['now']:6.2f}")
    if args.json:
        args.json.write_text(json.dumps({"before": args.before, "load": load, "us_per_call": res}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
