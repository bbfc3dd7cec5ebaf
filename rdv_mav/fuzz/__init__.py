"""Coverage-guided, stateful fuzzing of the packet and file handlers (docs/fuzzing.md).

Each entry point is a plain function ``run_one(data: bytes) -> None`` that builds ONE long-lived
production handler and feeds it the sequence of datagrams encoded in ``data``
(rdv_mav.fuzz.sequence), checking the properties after each one; it raises on a bug. atheris
drives it when installed (``pip install -e '.[fuzz]'``, ``python -m rdv_mav.fuzz atheris ENTRY``);
the pure-Python seeded mutator drives it without (``python -m rdv_mav.fuzz run ENTRY``, and the
suite's short run in tests/fuzz/test_fuzz_corpus.py). Kept import-light: atheris must instrument the
production modules as they are first imported.
"""
