"""Benchmarks (``rdv-mav bench``): every figure is measured beside a baseline in the same run."""
