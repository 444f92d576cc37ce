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

SEPARATION_FACTOR = 1.5


@dataclass(frozen=True)
class Contact:
    a: int              # vehicle indices, a < b
    b: int
    distance_m: float   # between the centres


def world_positions(spawn_ned_m: np.ndarray, pos_ned_m: np.ndarray) -> np.ndarray:
    """(N, 3) positions in the shared frame (NED about the first vehicle's home)."""
    return np.asarray(spawn_ned_m, dtype=float) + np.asarray(pos_ned_m, dtype=float)


def distances(world_ned_m: np.ndarray) -> np.ndarray:
    """(N, N) distances between the centres."""
    p = np.asarray(world_ned_m, dtype=float)
    return np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)


class Collisions:
    """The pairs touching now; ``update`` reports the new ones."""

    def __init__(self):
        self.touching: set[tuple[int, int]] = set()

    def update(self, world_ned_m: np.ndarray, radius_m: np.ndarray) -> list[Contact]:
        r = np.asarray(radius_m, dtype=float)
        reach = r[:, None] + r[None, :]
        d = distances(world_ned_m)
        close = np.triu((d < reach) & (reach > 0.0), k=1)
        new = [Contact(int(a), int(b), float(d[a, b])) for a, b in zip(*np.nonzero(close))
               if (a, b) not in self.touching]
        self.touching = {(a, b) for a, b in self.touching if d[a, b] <= SEPARATION_FACTOR * reach[a, b]}
        self.touching |= {(c.a, c.b) for c in new}
        return new
