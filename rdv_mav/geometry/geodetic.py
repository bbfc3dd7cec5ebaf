"""Geodetic -> local NED for the swarm's shared frame (docs/bridge.md, "The shared frame").

A local-tangent-plane approximation on a sphere of the WGS-84 equatorial radius: north =
Δlat R, east = Δlon R cos(lat0), down = -Δalt. Over the few kilometres a swarm spans its error
(mm at 1 km) is far below GNSS error; the bundled SITL uses the same mapping, so the offsets the
bridge computes from GPS_GLOBAL_ORIGIN match the SITL's ground truth exactly.
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6378137.0


def ned_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float,
                      alt0_m: float) -> tuple[float, float, float]:  # fmt: skip
    """The NED position (m) of (lat, lon, alt AMSL) relative to the datum (lat0, lon0, alt0)."""
    n = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return (n, e, alt0_m - alt_m)
