"""Link health: the good and bad packets of all the vehicle's links, sampled in simulation time.

``LinkHealth`` -> SYS_STATUS ``drop_rate_comm`` (the share of bad packets over the last DROP_WINDOW_S, in
0.01 %) and a console summary at most once per SUMMARY_PERIOD_S while bad packets (by kind,
``tiltsitl.mavlink.checks``), refused setpoints or held-back STATUSTEXTs keep arriving. Pure: totals
and times in, numbers and texts out.
"""

from __future__ import annotations

import math
from collections import deque

from tiltsitl.mavlink.checks import KINDS, describe

DROP_WINDOW_S = 5.0       # drop_rate_comm: share of bad packets over this much simulation time
SAMPLE_PERIOD_S = 0.5     # totals are sampled this often (simulation time)
SUMMARY_PERIOD_S = 5.0    # the console summary at most this often (simulation time)
CENTI_PERCENT = 10_000    # drop_rate_comm of 100 %


class LinkHealth:
    """Good and bad packet totals of all links, sampled every SAMPLE_PERIOD_S of simulation time.
    Call ``due(t)`` every step and ``sample(...)`` when it is true (the totals are only summed then)."""

    def __init__(self):
        self._samples: deque[tuple[float, int, int]] = deque()   # (time_s, good total, bad total)
        self._next_sample_s = -math.inf
        self._last_summary: tuple[float, int, dict[str, int], int, int, int] | None = None
        self.drop_rate_comm = 0

    def due(self, time_s: float) -> bool:
        return time_s >= self._next_sample_s

    def sample(self, time_s: float, good: int, bad: int, bad_by_kind: dict[str, int],
               refused: int = 0, held: int = 0) -> str | None:
        """Record the totals at ``time_s`` (bad: what SYS_STATUS errors_comm reports; refused:
        setpoints refused; held: STATUSTEXTs held back); returns a console summary when one is due."""
        self._next_sample_s = time_s + SAMPLE_PERIOD_S
        samples = self._samples
        samples.append((time_s, good, bad))
        while len(samples) > 2 and samples[1][0] <= time_s - DROP_WINDOW_S:
            samples.popleft()
        _, good0, bad0 = samples[0]
        d_good, d_bad = good - good0, bad - bad0
        self.drop_rate_comm = round(CENTI_PERCENT * d_bad / (d_good + d_bad)) if d_bad > 0 else 0
        return self._summary(time_s, good, bad, dict(bad_by_kind), refused, held)

    def _summary(self, time_s: float, good: int, bad: int, by_kind: dict[str, int], refused: int,
                 held: int) -> str | None:
        last = self._last_summary
        if last is None:
            self._last_summary = (time_s, good, by_kind, bad, refused, held)
            return None
        t0, good0, kinds0, bad0, refused0, held0 = last
        if time_s - t0 < SUMMARY_PERIOD_S - 1e-9:
            return None
        self._last_summary = (time_s, good, by_kind, bad, refused, held)
        if bad == bad0 and refused == refused0 and held == held0:
            return None
        new = {k: by_kind.get(k, 0) - kinds0.get(k, 0) for k in KINDS}
        parts = []
        if bad > bad0:
            kinds = describe(new)
            parts.append(f"dropped {bad - bad0} bad packets" + (f" ({kinds})" if kinds else ""))
        if refused > refused0:
            parts.append(f"rejected {refused - refused0} setpoints")
        if held > held0:
            parts.append(f"held back {held - held0} repeated STATUSTEXTs")
        return (f"link: {'; '.join(parts)} in the last {time_s - t0:.1f} s, {good - good0} good packets; "
                f"{bad} bad in all (SYS_STATUS errors_comm), drop rate {self.drop_rate_comm / 100:.2f} %")
