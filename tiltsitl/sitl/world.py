"""The shared world of a swarm: every vehicle in one frame, and who touches whom.

Each vehicle's local NED frame starts at its spawn point (its home), so its place in the world is
spawn + local position. A vehicle is a sphere of radius SIM_COL_RADIUS; two touch when their centres
are closer than the sum of their radii. A touch is reported once (``Collisions.update`` returns it)
and again only after the two have been apart by more than SEPARATION_FACTOR times that distance, so
a pair resting against each other does not flood the log.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from scipy.spatial import cKDTree

from tiltsitl.base.geodesy import Home, ned_to_geodetic

SEPARATION_FACTOR = 1.5
ADSB_FLAGS = (mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE | mavlink.ADSB_FLAGS_VALID_HEADING
              | mavlink.ADSB_FLAGS_VALID_VELOCITY | mavlink.ADSB_FLAGS_VALID_CALLSIGN | mavlink.ADSB_FLAGS_SIMULATED)
COURSE_MIN_SPEED_M_S = 0.1   # slower than this, the heading is the vehicle's yaw, not its course


@dataclass(frozen=True)
class Contact:
    a: int              # vehicle indices, a < b
    b: int
    distance_m: float   # between the centres


def world_positions(spawn_ned_m: np.ndarray, pos_ned_m: np.ndarray) -> np.ndarray:
    """(N, 3) positions in the shared frame (NED about the first vehicle's home)."""
    return np.asarray(spawn_ned_m, dtype=float) + np.asarray(pos_ned_m, dtype=float)


def close_pairs(world_ned_m: np.ndarray, within_m: float) -> np.ndarray:
    """(K, 2) index pairs a < b whose centres are at most ``within_m`` apart: a k-d tree (scipy), so
    hundreds of vehicles cost O(N log N) per look, not the N^2 of every pair."""
    if within_m <= 0.0 or len(world_ned_m) < 2:
        return np.empty((0, 2), dtype=np.intp)
    return cKDTree(world_ned_m).query_pairs(within_m, output_type="ndarray")


class Collisions:
    """The pairs touching now; ``update`` reports the new ones."""

    def __init__(self):
        self.touching: set[tuple[int, int]] = set()

    def update(self, world_ned_m: np.ndarray, radius_m: np.ndarray) -> list[Contact]:
        p = np.asarray(world_ned_m, dtype=float)
        r = np.asarray(radius_m, dtype=float)
        # every pair that touches, or that may still count as touching, lies within this
        pairs = close_pairs(p, SEPARATION_FACTOR * 2.0 * float(r.max(initial=0.0)))
        a, b = pairs[:, 0], pairs[:, 1]
        d = np.linalg.norm(p[a] - p[b], axis=1)
        reach = r[a] + r[b]
        near = {(int(i), int(j)): (float(dij), float(rij)) for i, j, dij, rij in zip(a, b, d, reach)}
        new = [Contact(ab[0], ab[1], dij) for ab, (dij, rij) in near.items()
               if dij < rij and rij > 0.0 and ab not in self.touching]
        new.sort(key=lambda c: (c.a, c.b))
        self.touching = {ab for ab in self.touching if ab in near and near[ab][0] <= SEPARATION_FACTOR * near[ab][1]}
        self.touching |= {(c.a, c.b) for c in new}
        return new


def adsb_fields(world_ned_m, vel_ned_m_s, yaw_rad, origin: Home, system_ids) -> dict[str, np.ndarray]:
    """ADSB_VEHICLE of every vehicle (vectorised): ICAO address = its system id, callsign TILTnnn, a UAV;
    position from the shared frame about ``origin`` (flat earth, as GLOBAL_POSITION_INT), geometric
    altitude (mm AMSL), heading = course over ground (cdeg; the yaw when slower than
    COURSE_MIN_SPEED_M_S), horizontal speed (cm/s) and climb rate (cm/s, up)."""
    p, v = np.asarray(world_ned_m, dtype=float), np.asarray(vel_ned_m_s, dtype=float)
    n = len(p)
    lat, lon, alt = ned_to_geodetic(p, origin)
    ground = np.hypot(v[:, 0], v[:, 1])
    course = np.where(ground >= COURSE_MIN_SPEED_M_S, np.arctan2(v[:, 1], v[:, 0]), np.asarray(yaw_rad, dtype=float))
    ids = np.asarray(system_ids, dtype=np.int64)
    return {
        "ICAO_address": ids, "lat": np.rint(lat * 1e7).astype(np.int64), "lon": np.rint(lon * 1e7).astype(np.int64),
        "altitude_type": np.full(n, mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC),
        "altitude": np.rint(alt * 1e3).astype(np.int64),
        "heading": np.rint(np.mod(np.degrees(course), 360.0) * 100.0).astype(np.int64) % 36000,
        "hor_velocity": np.clip(np.rint(ground * 100.0), 0, np.iinfo(np.uint16).max - 1).astype(np.int64),
        "ver_velocity": np.clip(np.rint(-v[:, 2] * 100.0), -32767, 32767).astype(np.int64),
        "callsign": np.array([f"TILT{i:03d}".encode() for i in ids], dtype="S9"),
        "emitter_type": np.full(n, mavlink.ADSB_EMITTER_TYPE_UAV), "tslc": np.zeros(n, dtype=np.int64),
        "flags": np.full(n, ADSB_FLAGS), "squawk": np.zeros(n, dtype=np.int64),
    }
