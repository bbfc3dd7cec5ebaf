"""Build hook for the optional C kernels (metadata lives in pyproject.toml).

The extension is optional: without a C compiler the pure-Python kernels are used, with
bit-identical results (tests/dynamics/test_fast_kernels.py).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "rdv_mav.dynamics._rk4",
            ["rdv_mav/dynamics/_rk4.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        )
    ]
)
