#!/usr/bin/env python3
"""Regenerate rdv_mav/mavlink/rdv_mav_dialect.py from rdv_mav/mavlink/rdv_mav.xml.

    python tools/gen_dialect.py [--check]

Uses the installed pymavlink's generator and its common.xml (pymavlink is pinned in
pyproject.toml, so the output is reproducible). ``--check`` regenerates into a temporary file
and exits 1 if it differs from the committed module. The installed pymavlink is not modified.
"""

from __future__ import annotations

import argparse
import filecmp
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
XML = ROOT / "rdv_mav" / "mavlink" / "rdv_mav.xml"
OUT = ROOT / "rdv_mav" / "mavlink" / "rdv_mav_dialect.py"


def generate(out: Path) -> None:
    import pymavlink
    from pymavlink.generator import mavgen

    defs = Path(pymavlink.__file__).parent / "dialects" / "v20"
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("common.xml", "standard.xml", "minimal.xml"):
            shutil.copy(defs / name, Path(tmp) / name)  # <include> resolves beside the XML
        xml = Path(tmp) / XML.name
        shutil.copy(XML, xml)
        opts = mavgen.Opts(str(out.with_suffix("")), wire_protocol="2.0", language="Python3", validate=True)
        if not mavgen.mavgen(opts, [str(xml)]):
            raise SystemExit(f"mavgen failed on {XML}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the committed module instead of writing it")
    args = ap.parse_args()
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / OUT.name
            generate(out)
            same = filecmp.cmp(out, OUT, shallow=False)
            print(f"{OUT.relative_to(ROOT)}: {'up to date' if same else 'DIFFERS from the XML; run python tools/gen_dialect.py'}")
            return 0 if same else 1
    generate(OUT)
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
