"""Frames: the twin's ground coordinates <-> MAVLink local NED <-> geodetic (flat earth)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    from core.config import Area
from protocol.mavlink.constants import WGS84_A_M, WGS84_E2


class GeoOrigin(NamedTuple):
    """Geodetic position of local NED (0, 0, 0): the area corner (x, y) = (0, 0) on the ground."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    """ground altitude AMSL."""

    @classmethod
    def from_area(cls, area: Area) -> GeoOrigin:
        """From a `core.config.Area` (its origin_lat_deg, origin_lon_deg, origin_alt_m)."""
        return cls(float(area.origin_lat_deg), float(area.origin_lon_deg), float(area.origin_alt_m))


def earth_radii_m(lat_deg: float) -> tuple[float, float]:
    """(meridian radius M, prime-vertical radius N) of the WGS84 ellipsoid at a latitude, metres."""
    s = math.sin(math.radians(lat_deg))
    w = 1.0 - WGS84_E2 * s * s
    return WGS84_A_M * (1.0 - WGS84_E2) / w ** 1.5, WGS84_A_M / math.sqrt(w)


def ned_to_geodetic(origin: GeoOrigin, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """Local NED (metres from the origin) to (lat_deg, lon_deg, alt_m AMSL), flat-earth at the origin."""
    m_r, n_r = earth_radii_m(origin.lat_deg)
    lat = origin.lat_deg + math.degrees(north_m / m_r)
    lon = origin.lon_deg + math.degrees(east_m / (n_r * math.cos(math.radians(origin.lat_deg))))
    return lat, lon, origin.alt_m - down_m


def geodetic_to_ned(origin: GeoOrigin, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """Inverse of `ned_to_geodetic`: (north_m, east_m, down_m)."""
    m_r, n_r = earth_radii_m(origin.lat_deg)
    north = math.radians(lat_deg - origin.lat_deg) * m_r
    east = math.radians(lon_deg - origin.lon_deg) * n_r * math.cos(math.radians(origin.lat_deg))
    return north, east, origin.alt_m - alt_m


def ground_to_ned(x_m: float, y_m: float, alt_m: float) -> tuple[float, float, float]:
    """Twin ground coordinates (x north, y east, altitude up) to local NED: (x, y, -alt)."""
    return x_m, y_m, -alt_m


def ned_to_ground(north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """Local NED to twin ground coordinates (x_m, y_m, alt_m) = (north, east, -down)."""
    return north_m, east_m, -down_m


