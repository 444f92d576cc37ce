"""The throttle of repeated reports alone (``sitl.protocol.throttle``), in simulation time."""

from tiltsitl.sitl.protocol.throttle import Throttle


def test_a_throttle_allows_one_per_key_and_period_and_a_burst_in_all_and_counts_the_rest():
    th = Throttle(5.0, burst=2)
    assert th.allow("a", 0.0) == 0 and th.allow("a", 1.0) is None and th.allow("a", 2.0) is None
    assert th.allow("b", 2.0) == 0 and th.allow("c", 2.0) is None       # the burst is spent
    assert th.allow("a", 5.0) == 2                                      # and says how many were held back
    assert th.allow("c", 5.5) is None and th.allow("c", 7.5) == 2
