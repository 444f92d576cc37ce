"""What varies in a sweep (tiltsitl/sweep/variation.py): the grid against numpy's linspaces, the seeded
Monte-Carlo draw of whole numbers for integer parameters. The command line's bad --vary cases are in
test_sweep.py (they go through `tiltsitl sweep`)."""

from __future__ import annotations

from tiltsitl.sweep import variation


def test_a_grid_is_the_cartesian_product_of_linspaces():
    a, b = variation.parse_variation("SIM_J_SCALE=0.5:1.5:3"), variation.parse_variation("ctl_type=0:1:2")
    assert b.name == "CTL_TYPE"
    assert variation.grid([a, b]) == [{"SIM_J_SCALE": j, "CTL_TYPE": c} for j in (0.5, 1.0, 1.5) for c in (0.0, 1.0)]


def test_monte_carlo_draws_whole_numbers_for_integer_parameters():
    v = [variation.parse_variation("SIM_MOT_FAIL=0:4", monte_carlo=True),
         variation.parse_variation("SIM_DIST_SCALE=5:0:9", monte_carlo=True)]  # COUNT ignored, order free
    points = variation.monte_carlo(v, 200, seed=1)
    fails = {p["SIM_MOT_FAIL"] for p in points}
    assert fails == {0.0, 1.0, 2.0, 3.0, 4.0}
    assert all(0.0 <= p["SIM_DIST_SCALE"] <= 5.0 for p in points)
    assert points == variation.monte_carlo(v, 200, seed=1)
