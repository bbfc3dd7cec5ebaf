#!/usr/bin/env python3
"""pymavlink's mavlogdump.py with the rdv-mav dialect available, the installed pymavlink untouched.

    python tools/mavlogdump.py [mavlogdump options] runs/x/bridge1/bridge.tlog
    python tools/mavlogdump.py --types RDV_NEIGHBOUR_STATE,RDV_BRIDGE_TICK --format csv bridge.tlog

``--dialect rdv_mav_dialect`` is added unless you pass a dialect yourself.
"""

import os
import runpy
import sys

os.environ.setdefault("MAVLINK20", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from rdv_mav.mavlink import DIALECT_NAME, register_with_pymavlink  # noqa: E402

register_with_pymavlink()
if "--dialect" not in sys.argv:
    sys.argv[1:1] = ["--dialect", DIALECT_NAME]
import pymavlink  # noqa: E402

tool = os.path.join(os.path.dirname(pymavlink.__file__), "tools", "mavlogdump.py")
sys.argv[0] = tool
runpy.run_path(tool, run_name="__main__")
