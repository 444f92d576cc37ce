"""bench/side_by_side.py's pure parts: the CPU cost of a trial and the alternation of the two checkouts."""

import math

from bench import side_by_side as sbs


def test_the_cost_is_cpu_seconds_per_simulated_second_and_a_stalled_clock_costs_infinitely():
    # 0.5 CPU s per wall s while the vehicle's clock runs at x2: in 10 wall s, 5 CPU s for 20 simulated s
    assert sbs.cost({"cores": 0.5, "achieved": 2.0}) == 5.0 / 20.0
    assert math.isinf(sbs.cost({"cores": 0.3, "achieved": 0.0}))


def test_each_checkout_goes_first_as_often_and_the_summary_takes_the_median_cost():
    firsts = [sbs.order(r)[0] for r in range(4)]
    assert firsts.count("old") == firsts.count("new") == 2 and all(sorted(sbs.order(r)) == ["new", "old"]
                                                                   for r in range(4))
    rows = [{"kind": "n100", "tree": "old", "cores": c, "achieved": a} for c, a in ((0.4, 1.0), (0.1, 0.5), (0.9, 1.0))]
    entry = sbs.summarise(rows)["n100"]["old"]
    assert entry["cost"] == [0.4, 0.2, 0.9] and entry["median_cost"] == 0.4
