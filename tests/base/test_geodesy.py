"""Home and the flat-earth map (tiltsitl/base/geodesy.py): distances against the great circle (haversine, an
independent formula), bearings, and the two directions as exact inverses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sitl_support import great_circle

from tiltsitl.base import geodesy


@pytest.mark.parametrize("north, east", [(1000.0, 0.0), (0.0, 1000.0), (300.0, -400.0)])
def test_flat_earth_distances_match_the_great_circle(north, east):
    home = geodesy.Home(47.397742, 8.545594, 488.0)
    lat, lon, alt = geodesy.ned_to_geodetic([north, east, -5.0], home)
    bound_m = abs(north * east) * math.tan(math.radians(home.lat_deg)) / geodesy.EARTH_RADIUS_M + 1e-3  # documented
    distance_m, bearing_deg = great_circle(home, float(lat), float(lon))
    assert distance_m == pytest.approx(math.hypot(north, east), abs=bound_m)
    assert bearing_deg == pytest.approx(math.degrees(math.atan2(east, north)), abs=0.01)
    assert float(alt) == pytest.approx(493.0)


def test_geodetic_to_ned_inverts_ned_to_geodetic_for_arrays_and_homes():
    rng = np.random.default_rng(3)
    ned = rng.uniform(-2000.0, 2000.0, (50, 3))
    for home in (geodesy.Home(), geodesy.Home(-33.9, 151.2, 20.0), geodesy.Home(0.0, -179.9, -10.0)):
        back = np.stack(geodesy.geodetic_to_ned(*geodesy.ned_to_geodetic(ned, home), home), axis=-1)
        np.testing.assert_allclose(back, ned, rtol=0, atol=1e-6)


def test_the_default_home_is_px4_sitls():
    assert geodesy.Home() == geodesy.Home(47.397742, 8.545594, 488.0)
