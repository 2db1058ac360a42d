"""Coordinate frames shared by every MAVLink party.

The coverage plane is x east, y north (metres) around a geodetic origin.
LOCAL_POSITION_NED carries it as (north, east) = (y, x). GLOBAL_POSITION_INT
uses a local tangent-plane (equirectangular) approximation, accurate to
millimetres over the few hundred metres a swarm covers.
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius


def plane_to_geodetic(x_m: float, y_m: float, origin: tuple[float, float, float]) -> tuple[float, float, float]:
    """(x east, y north) metres -> (lat deg, lon deg, alt m) around ``origin``."""
    lat0, lon0, alt0 = origin
    lat = lat0 + math.degrees(y_m / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(x_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, alt0


def geodetic_to_plane(lat: float, lon: float, origin: tuple[float, float, float]) -> tuple[float, float]:
    """Inverse of :func:`plane_to_geodetic` (altitude ignored)."""
    lat0, lon0, _ = origin
    y = math.radians(lat - lat0) * EARTH_RADIUS_M
    x = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return x, y
