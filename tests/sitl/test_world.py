"""The swarm's shared world: positions in one frame, contacts between spheres, reported once."""

from __future__ import annotations

import itertools
import math

import numpy as np

from tiltsitl.sitl import world


def test_world_position_is_spawn_plus_local():
    spawn = np.array([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    local = np.array([[1.0, 0.0, -2.0], [1.0, -3.0, -2.0]])
    w = world.world_positions(spawn, local)
    assert w.tolist() == [[1.0, 0.0, -2.0], [1.0, 0.0, -2.0]]


def test_contacts_match_a_loop_over_every_pair():
    rng = np.random.default_rng(3)
    p = rng.uniform(-3, 3, size=(30, 3))
    r = rng.uniform(0.0, 0.6, size=30)
    r[5] = 0.0   # a vehicle without a sphere still touches one that has
    got = {(c.a, c.b): c.distance_m for c in world.Collisions().update(p, r)}
    want = {}
    for a, b in itertools.combinations(range(30), 2):
        d = math.dist(p[a], p[b])
        if d < r[a] + r[b]:
            want[(a, b)] = d
    assert want and got.keys() == want.keys()
    assert all(abs(got[k] - want[k]) < 1e-12 for k in want)


def test_a_touch_is_reported_once_until_the_pair_separates():
    c = world.Collisions()
    r = np.array([0.5, 0.5])
    at = lambda d: np.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0]])  # noqa: E731
    assert [(x.a, x.b) for x in c.update(at(0.8), r)] == [(0, 1)]
    assert c.update(at(0.7), r) == []            # still touching
    assert c.update(at(1.4), r) == []            # apart, but within 1.5 x 1 m: the same contact
    assert c.update(at(0.9), r) == []
    assert c.update(at(1.6), r) == []            # separated
    assert [x.distance_m for x in c.update(at(0.5), r)] == [0.5]
    assert world.Collisions().update(at(0.1), np.zeros(2)) == []   # no spheres: no contacts


def test_contacts_of_a_large_swarm_match_every_pair_and_follow_separation():
    # hundreds of vehicles, many pairs within reach: the tree's candidates are exactly the pairs closer
    # than the reach, and a pair keeps counting as touching until 1.5 x its reach, as with two
    rng = np.random.default_rng(11)
    p = rng.uniform(0.0, 20.0, size=(400, 3))
    r = rng.uniform(0.2, 0.6, size=400)
    c = world.Collisions()
    got = {(x.a, x.b) for x in c.update(p, r)}
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    reach = r[:, None] + r[None]
    want = {(a, b) for a, b in zip(*np.nonzero(np.triu(d < reach, k=1)))}
    assert len(want) > 20 and got == want
    moved = p.copy()
    a, b = sorted(want)[0]
    moved[b] = moved[a] + (moved[b] - moved[a]) / d[a, b] * 1.4 * reach[a, b]   # apart, within 1.5 x
    assert (a, b) not in {(x.a, x.b) for x in c.update(moved, r)} and (a, b) in c.touching
    moved[b] = moved[a] + (moved[b] - moved[a]) / np.linalg.norm(moved[b] - moved[a]) * 1.6 * reach[a, b]
    c.update(moved, r)
    assert (a, b) not in c.touching
