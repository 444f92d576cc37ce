"""The uploaded geofence (MAV_MISSION_TYPE_FENCE): inclusion and exclusion polygons and circles, in local
NED about home, joined to the GF_* cylinder of ``geofence``: the vehicle must stay inside every
inclusion zone and outside every exclusion zone (PX4's reading), horizontally (the zones have no
height; GF_MAX_VER_DIST bounds the height).

``Zones.from_items`` builds them from the plan's items (polygon vertices in runs of param1 items, param1
rounded as PX4 reads it; circles with param1 the radius, any radius, as PX4 stores it; the return point is
kept out, RTL uses rally points), ``breach(pos)`` says which
zone a place violates. ``ZoneMonitor`` reports a breach of the vehicle once, and again once it has been
back inside. Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tiltsitl.base.geodesy import Home
from tiltsitl.mavlink.plan_item import place_ned
from tiltsitl.sitl.flight import plan


@dataclass(frozen=True)
class Zones:
    polygons: tuple = ()   # (inclusion, ((n, e), ...)) in NED metres
    circles: tuple = ()    # (inclusion, (n, e), radius_m)

    @classmethod
    def from_items(cls, items, home: Home) -> Zones:
        polygons, circles, k = [], [], 0
        while k < len(items):
            it = items[k]
            if it.command in plan.POLYGON_COMMANDS:
                n = plan.vertex_count(it) or 0   # rounded as PX4 reads it (2.5 -> 3); the upload checked it
                vertices = tuple(place_ned(v, home)[:2] for v in items[k:k + n])
                polygons.append((plan.POLYGON_COMMANDS[it.command], vertices))
                k += max(n, 1)
                continue
            if it.command in plan.CIRCLE_COMMANDS:
                circles.append((plan.CIRCLE_COMMANDS[it.command], place_ned(it, home)[:2], it.param(1, 0.0)))
            k += 1
        return cls(tuple(polygons), tuple(circles))

    def __bool__(self) -> bool:
        return bool(self.polygons or self.circles)

    def breach(self, pos_ned) -> str | None:
        """What is wrong with ``pos_ned`` (the first zone it violates), or None."""
        p = (float(pos_ned[0]), float(pos_ned[1]))
        for k, (inclusion, vertices) in enumerate(self.polygons):
            if inside_polygon(p, vertices) != inclusion:
                return f"{'outside inclusion' if inclusion else 'inside exclusion'} polygon {k + 1}"
        for k, (inclusion, center, radius) in enumerate(self.circles):
            # strictly inside, as PX4's Geofence::insideCircle (d^2 < r^2): a circle of radius 0 contains no
            # place (an inclusion one is breached everywhere, an exclusion one forbids nothing)
            if (math.dist(p, center) ** 2 < radius * radius) != inclusion:
                return f"{'outside inclusion' if inclusion else 'inside exclusion'} circle {k + 1}"
        return None


def inside_polygon(p, vertices) -> bool:
    """Even-odd rule: a ray from ``p`` towards +east crosses the edges an odd number of times."""
    x, y = p
    inside = False
    for (x1, y1), (x2, y2) in zip(vertices, vertices[1:] + vertices[:1]):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


class ZoneMonitor:
    """``update(pos, zones)``: the breach text when the vehicle enters a violation, once per breach."""

    def __init__(self):
        self.outside = False

    def update(self, pos_ned, zones: Zones) -> str | None:
        found = zones.breach(pos_ned) if zones else None
        if found is None:
            self.outside = False
            return None
        if self.outside:
            return None
        self.outside = True
        return found
