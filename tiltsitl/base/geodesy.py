"""Geodesy: the home point and the flat-earth map between local NED about it and latitude, longitude, altitude.

One map, used both ways: the telemetry's GLOBAL_POSITION_INT (and every geodetic stream) goes NED -> geodetic,
a flight plan's global items, a global setpoint and a follow target go geodetic -> NED; the two are exact
inverses, so a place read from the wire and sent back is the same place (docs/frames.md). Pure functions of
numbers or numpy arrays; no MAVLink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_M = 6378137.0     # WGS-84 equatorial radius, for the flat-earth geodetic approximation


@dataclass(frozen=True)
class Home:
    """The home point: origin of the local NED frame, on the ground. Altitude above mean sea level."""

    lat_deg: float = 47.397742   # PX4 SITL's default home (Zurich)
    lon_deg: float = 8.545594
    alt_m: float = 488.0


def ned_to_geodetic(pos_ned_m, home: Home) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local NED (..., 3) -> (lat_deg, lon_deg, alt_m above MSL).

    Flat-earth (equirectangular) approximation about the home point on a sphere of radius
    EARTH_RADIUS_M: lat = lat0 + north / R, lon = lon0 + east / (R cos lat0), alt = alt0 - down.
    Distances along a meridian or the home parallel come out right to a millimetre within
    kilometres; off both, the point is misplaced by about |north| |east| tan(lat0) / R (2 cm at
    300 m north, 400 m east of home at 47 degrees): far below what a ground station displays, and
    meaningless near the poles. ``home`` may hold arrays (one home per position: a swarm's vehicles)."""
    p = np.asarray(pos_ned_m, dtype=float)
    lat = home.lat_deg + np.degrees(p[..., 0] / EARTH_RADIUS_M)
    lon = home.lon_deg + np.degrees(p[..., 1] / (EARTH_RADIUS_M * np.cos(np.radians(home.lat_deg))))
    return lat, lon, home.alt_m - p[..., 2]


def geodetic_to_ned(lat_deg, lon_deg, alt_m, home: Home) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, alt_m above MSL) -> local NED (north, east, down), the exact inverse of
    ``ned_to_geodetic`` (the same flat-earth approximation about ``home``), so that a place read from a
    flight plan item and sent back in GLOBAL_POSITION_INT is the same place."""
    north = np.radians(np.asarray(lat_deg, dtype=float) - home.lat_deg) * EARTH_RADIUS_M
    east = (np.radians(np.asarray(lon_deg, dtype=float) - home.lon_deg)
            * (EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))))
    return north, east, home.alt_m - np.asarray(alt_m, dtype=float)
