"""``Throttle``: at most one report per key and period and at most ``burst`` per period in all, counting
what it held back, so that a flood of bad setpoints or commands does not become a flood of STATUSTEXTs.
Pure: keys and simulation times in, decisions out.
"""

from __future__ import annotations

from collections import deque

MAX_THROTTLE_KEYS = 64    # keys a Throttle remembers; the longest quiet one is forgotten beyond this


class Throttle:
    """``allow(key, t)`` -> None (hold this report back) or the number of reports of that key held
    back since the last one that went out. Per key at most one per ``period_s``; in all at most
    ``burst`` per ``period_s``."""

    def __init__(self, period_s: float, burst: int = 4):
        self.period_s = period_s
        self.burst = burst
        self._last: dict[object, float] = {}
        self._held: dict[object, int] = {}
        self._recent: deque[float] = deque()

    def allow(self, key, time_s: float) -> int | None:
        recent = self._recent
        while recent and recent[0] <= time_s - self.period_s:
            recent.popleft()
        last = self._last.get(key)
        if (last is not None and time_s - last < self.period_s) or len(recent) >= self.burst:
            if key in self._held or len(self._held) < MAX_THROTTLE_KEYS:
                self._held[key] = self._held.get(key, 0) + 1
            return None
        self._last.pop(key, None)
        self._last[key] = time_s          # most recent last
        if len(self._last) > MAX_THROTTLE_KEYS:
            self._last.pop(next(iter(self._last)))
        recent.append(time_s)
        return self._held.pop(key, 0)
