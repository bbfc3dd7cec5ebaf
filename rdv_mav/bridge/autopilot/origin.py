"""Where this vehicle's LOCAL_POSITION_NED origin sits in the shared frame (``bridge.frame_origin``).

``config``: the scenario's ``vehicles.N.local_origin_ned_m``. ``autopilot``: the autopilot's
GPS_GLOBAL_ORIGIN (its EKF origin) placed against the datum (``bridge.datum_*``), asked for with
REQUEST_MESSAGE until it comes (the shared frame is wrong without it). ``auto``: the autopilot's if it
sends one within 5 requests, else the config's. Recomputed whenever the autopilot's origin moves.

Pure logic: takes what the autopilot said, returns what to log and whether to ask again; the daemon
sends the request and logs the lines. Owns the offset and where it came from, nothing else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rdv_mav.geometry.geodetic import ned_from_geodetic

Vec3 = tuple[float, float, float]
AUTO_TRIES = 5  # bridge.frame_origin = "auto": requests before the config's offset is used


@dataclass
class OriginNews:
    """What one GPS_GLOBAL_ORIGIN changed: ``event`` for the mode events, ``logs`` for the log only."""

    malformed: bool = False
    event: str | None = None
    logs: list[str] = field(default_factory=list)


class FrameOrigin:
    def __init__(self, mode: str, datum_lat_lon_alt: Vec3, config_offset_ned_m: Vec3, vid: int) -> None:
        self.mode = mode  # config | auto | autopilot
        self.datum = datum_lat_lon_alt
        self.config_offset = config_offset_ned_m
        self.vid = vid
        self.offset_ned_m: Vec3 = config_offset_ned_m
        self.source = "config"
        self.geodetic: Vec3 | None = None  # the autopilot's EKF origin (lat deg, lon deg, alt m)
        self.tries = 0
        self.wanted = mode != "config"  # still waiting for the autopilot's origin

    def heard(self, lat: float, lon: float, alt: float) -> OriginNews:
        """GPS_GLOBAL_ORIGIN (degrees, degrees, metres AMSL)."""
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)) or abs(lat) > 90 or abs(lon) > 180:
            return OriginNews(malformed=True)
        news = OriginNews()
        if self.geodetic == (lat, lon, alt) or self.mode == "config":
            return news
        new = ned_from_geodetic(lat, lon, alt, *self.datum)
        if self.geodetic is not None:
            news.event = (f"the autopilot's EKF origin moved by {math.dist(new, self.offset_ned_m):.2f} m: shared-frame "
                          f"offset now ({new[0]:.2f}, {new[1]:.2f}, {new[2]:.2f}) m")  # fmt: skip
        else:
            cfg_org = self.config_offset
            if math.dist(new, cfg_org) > 0.05 and any(cfg_org):
                news.logs.append(f"warning: vehicles.{self.vid}.local_origin_ned_m = {list(cfg_org)} but the autopilot's "
                                 f"origin is at ({new[0]:.2f}, {new[1]:.2f}, {new[2]:.2f}) m from the datum: using the "
                                 "autopilot's")  # fmt: skip
            news.logs.append(f"shared frame: EKF origin {lat:.7f}, {lon:.7f}, {alt:.2f} m is ({new[0]:.2f}, "
                             f"{new[1]:.2f}, {new[2]:.2f}) m NED from the datum")  # fmt: skip
        self.geodetic = (lat, lon, alt)
        self.offset_ned_m = new
        self.source = "autopilot"
        self.wanted = False
        return news

    def request(self, refused: bool) -> tuple[bool, list[str]]:
        """Time to ask (REQUEST_MESSAGE GPS_GLOBAL_ORIGIN) again? ``refused``: the autopilot refused an
        earlier request. Returns (ask, lines to log); ``auto`` falls back to the config after
        :data:`AUTO_TRIES` requests or a refusal."""
        if self.mode == "auto" and (refused or self.tries >= AUTO_TRIES):
            why = "refused it" if refused else f"did not send it after {self.tries} requests"
            self.wanted = False
            return False, [f"the autopilot {why} (GPS_GLOBAL_ORIGIN): using vehicles.{self.vid}.local_origin_ned_m = "
                           f"{list(self.config_offset)} as this vehicle's offset in the shared frame"]  # fmt: skip
        lines = []
        if self.tries and self.tries % AUTO_TRIES == 0:
            lines.append(f"waiting for GPS_GLOBAL_ORIGIN ({self.tries} requests; bridge.frame_origin = \"autopilot\"): "
                         "has the autopilot's EKF an origin (GNSS fix)?")  # fmt: skip
        self.tries += 1
        return True, lines

    def report(self) -> dict:
        return {"source": self.source, "offset_ned_m": list(self.offset_ned_m),
                "ekf_origin_lat_lon_alt": list(self.geodetic) if self.geodetic else None}  # fmt: skip
