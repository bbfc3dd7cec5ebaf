"""``python -m rdv_mav.fuzz``: seeds, a seeded pure-Python run, atheris runs, corpus replay.

    python -m rdv_mav.fuzz seeds [--out tests/fuzz_corpus]
    python -m rdv_mav.fuzz run ENTRY [--runs N] [--seed S]        (no atheris needed)
    python -m rdv_mav.fuzz replay ENTRY FILE...
    python -m rdv_mav.fuzz atheris ENTRY [libFuzzer flags, e.g. -runs=1000000 CORPUS_DIR]
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd == "atheris":
        from rdv_mav.fuzz.driver import atheris_main

        return atheris_main(rest)
    import argparse

    from rdv_mav.fuzz import driver

    ap = argparse.ArgumentParser(prog=f"python -m rdv_mav.fuzz {cmd}")
    if cmd == "seeds":
        ap.add_argument("--out", default="tests/fuzz_corpus")
        a = ap.parse_args(rest)
        n = driver.write_seeds(a.out)
        print(f"wrote {n} seed inputs under {a.out}/")
        return 0
    ap.add_argument("entry")
    if cmd == "run":
        ap.add_argument("--runs", type=int, default=10000)
        ap.add_argument("--seed", type=int, default=1)
        ap.add_argument("--crashes", default="", help="folder to write failing inputs to")
        a = ap.parse_args(rest)
        rep = driver.seeded_run(a.entry, a.runs, a.seed, crash_dir=a.crashes or None, stop_on_crash=False)
        print(rep.line())
        return 1 if rep.crashes else 0
    if cmd == "replay":
        ap.add_argument("files", nargs="+")
        a = ap.parse_args(rest)
        bad = driver.replay(a.entry, a.files)
        return 1 if bad else 0
    ap.error(f"unknown command {cmd!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
