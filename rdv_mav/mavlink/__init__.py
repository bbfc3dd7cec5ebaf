"""MAVLink I/O of the product: the rdv-mav dialect (common.xml + the neighbour link) and .tlog
recording.

The generated module ``rdv_mav_dialect`` is used directly; :func:`register_with_pymavlink`
additionally makes it importable as ``pymavlink.dialects.v20.rdv_mav_dialect`` inside this
process (for ``mavutil``/``mavlogdump``) without touching the installed pymavlink.
"""

from __future__ import annotations

import sys

from rdv_mav.mavlink import rdv_mav_dialect as dialect

DIALECT_NAME = "rdv_mav_dialect"


def register_with_pymavlink() -> None:
    """Make ``pymavlink.dialects.v20.rdv_mav_dialect`` resolve to our module in this process."""
    import pymavlink.dialects.v20 as v20

    sys.modules.setdefault(f"pymavlink.dialects.v20.{DIALECT_NAME}", dialect)
    setattr(v20, DIALECT_NAME, dialect)


__all__ = ["DIALECT_NAME", "dialect", "register_with_pymavlink"]
