"""Link health alone (``sitl.protocol.health``): the drop rate SYS_STATUS reports and the console summary,
from packet totals in simulation time."""

import pytest

from tiltsitl.mavlink import checks
from tiltsitl.sitl.protocol import health


def test_drop_rate_is_the_share_of_bad_packets_over_the_recent_window():
    h = health.LinkHealth()
    h.sample(0.0, 0, 0, {})
    h.sample(1.0, 300, 100, {checks.BAD_CRC: 100})
    assert h.drop_rate_comm == 2500                       # 25 % in 0.01 %
    h.sample(2.0, 300, 100, {checks.BAD_CRC: 100})
    h.sample(1.0 + health.DROP_WINDOW_S + 0.1, 300, 100, {checks.BAD_CRC: 100})
    assert h.drop_rate_comm == 0                           # nothing bad lately


def test_the_console_summary_comes_at_most_once_per_period_and_only_when_something_was_bad():
    h = health.LinkHealth()
    t, bad, texts = 0.0, 0, []
    while t < 20.0:
        bad += 7
        if h.due(t):
            texts.append(h.sample(t, 10 * bad, bad, {checks.JUNK: bad}, refused=3))
        t += 0.002
    said = [s for s in texts if s]
    assert len(said) == pytest.approx(20.0 / health.SUMMARY_PERIOD_S, abs=1)
    assert "dropped" in said[0] and "junk" in said[0] and "rejected" not in said[0]
    assert h.sample(30.0, 10 * bad, bad, {checks.JUNK: bad}, refused=3)               # what came since the last
    assert h.sample(40.0, 10 * bad, bad, {checks.JUNK: bad}, refused=3) is None       # nothing new
