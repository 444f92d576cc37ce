"""The shared world of a swarm: every vehicle in one frame, who touches whom, and who sees whom.

Each vehicle's local NED frame starts at its spawn point (its home), so its place in the world is
spawn + local position. A vehicle is a sphere of radius SIM_COL_RADIUS; two touch when their centres
are closer than the sum of their radii. A touch is reported once (``Collisions.update`` returns it)
and again only after the two have been apart by more than SEPARATION_FACTOR times that distance, so
a pair resting against each other does not flood the log. ``SharedWorld`` is what the serving shell
does with it: both vehicles of a contact told (and stopped, SIM_COL_ACTION 1), and every other
vehicle sent as ADSB_VEHICLE traffic (SIM_ADSB_RATE) to the clients of each.

Spawn: ``grid(N, SPACING_M)`` puts vehicle i at row i // C, column i % C of a grid of C = ceil(sqrt(N))
columns, north and east; ``spawn_file`` reads one pose per vehicle (TOML ``[[vehicle]]`` tables with
``north_m``, ``east_m``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from scipy.spatial import cKDTree

from tiltsitl.base import tomlfile
from tiltsitl.base.geodesy import Home, ned_to_geodetic
from tiltsitl.base.layout import STATE
from tiltsitl.base.math3d import euler_from_quat
from tiltsitl.sitl.protocol import streams
from tiltsitl.sitl.protocol.autopilot import Autopilot
from tiltsitl.sitl.protocol.channel import Channel
from tiltsitl.telemetry import batch_encoder, tlog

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


def grid(count: int, spacing_m: float) -> np.ndarray:
    """(count, 3) spawn points on a square-ish grid, north and east, on the ground."""
    cols = math.ceil(math.sqrt(count))
    i = np.arange(count)
    return np.stack([(i // cols) * spacing_m, (i % cols) * spacing_m, np.zeros(count)], axis=1)


def spawn_file(path: str, count: int) -> np.ndarray:
    """(count, 3) spawn points from a TOML file of [[vehicle]] north_m, east_m (one per vehicle);
    ValueError (tomlfile.FileError) names what is wrong."""
    table = tomlfile.load(path)
    vehicles = table.tables("vehicle")
    if len(vehicles) != count:
        raise ValueError(f"{path}: {len(vehicles)} [[vehicle]] poses for --count {count}")
    points = []
    for v in vehicles:
        points.append((v.number("north_m"), v.number("east_m"), 0.0))
        v.done()
    table.done()
    return np.array(points, dtype=float)


class SharedWorld:
    """Collisions and ADSB traffic among the vehicles of one process, looked at every LOGIC_PERIOD_S
    (``due``) with the logic of any vehicle (vehicles at rest do not move)."""

    def __init__(self, spawn_ned_m: np.ndarray, origin: Home):
        self.spawn_ned_m = spawn_ned_m
        self.origin = origin
        n = len(spawn_ned_m)
        self.collisions = Collisions()
        self._radii: tuple[int, np.ndarray] = (-1, np.zeros(n))   # (parameter changes, radii)
        self._next_traffic = np.zeros(n)   # sim time of each vehicle's next ADSB_VEHICLE round
        self._next_look_s = 0.0

    def due(self, t_s: float) -> bool:
        if t_s + streams.TIME_EPS_S < self._next_look_s:
            return False
        self._next_look_s = t_s + streams.LOGIC_PERIOD_S
        return True

    def contacts(self, x: np.ndarray, autopilots: list[Autopilot], t_s: float) -> list[int]:
        """New contacts: both vehicles say so (STATUSTEXT, console) and each does its SIM_COL_ACTION
        (1: motors off). Returns the vehicles in a new contact (their logic runs now)."""
        touched = []
        where = world_positions(self.spawn_ned_m, x[:, STATE["pos_ned_m"]])
        for c in self.collisions.update(where, self._collision_radii(autopilots)):
            for me, other in ((c.a, c.b), (c.b, c.a)):
                ap = autopilots[me]
                stop = int(ap.params.get("SIM_COL_ACTION")) == 1 and ap.vehicle.armed
                ap.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                              f"Collision with system {other + 1}, {c.distance_m:.2f} m apart"
                              + ("; motors off" if stop else ""))
                if stop:
                    ap.vehicle.disarm(t_s, force=True)
                touched.append(me)
        return touched

    def _collision_radii(self, autopilots: list[Autopilot]) -> np.ndarray:
        """Each vehicle's SIM_COL_RADIUS (read again only after a parameter of some vehicle changed)."""
        changes = sum(ap.params.changes for ap in autopilots)
        if changes != self._radii[0]:
            self._radii = (changes, np.array([ap.params.get("SIM_COL_RADIUS") for ap in autopilots]))
        return self._radii[1]

    def traffic(self, x: np.ndarray, autopilots: list[Autopilot], clients: Callable[[int], list[Channel]],
                t_s: float) -> list[int]:
        """Each vehicle whose SIM_ADSB_RATE is due sends every other vehicle as ADSB_VEHICLE on the
        ``clients(i)`` channels of its own links where a client is (it has sent something: a udpout port
        nobody listens on is not worth N - 1 messages), so a client of one vehicle sees the traffic.
        Returns the vehicles that sent."""
        due = []
        for i in np.flatnonzero(t_s + streams.TIME_EPS_S >= self._next_traffic).tolist():   # (a round with no
            rate = autopilots[i].params.get("SIM_ADSB_RATE")                                   # client is skipped too)
            self._next_traffic[i] = t_s + 1.0 / rate if rate > 0 else math.inf
            if clients(i):
                due.append(i)
        n = len(autopilots)
        if not due or n < 2:
            return []
        yaw = euler_from_quat(x[:, STATE["quat"]])[:, 2]
        fields = adsb_fields(world_positions(self.spawn_ned_m, x[:, STATE["pos_ned_m"]]), x[:, STATE["vel_ned_m_s"]],
                             yaw, self.origin, np.arange(1, n + 1))
        cls = mavlink.MAVLink_adsb_vehicle_message
        payloads = tlog.encode_payloads(cls, fields, n)
        for i in due:
            others = np.delete(payloads, i, axis=0)
            for ch in clients(i):
                ch.pending += batch_encoder.pack_payloads(cls, others, ch.packer.mav)
        return due
