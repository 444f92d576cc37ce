"""Pacing the simulation against the wall clock, and saying so when it cannot keep up.

Simulation time runs at ``speed`` times the wall clock from an anchor (wall, sim). ``Pacer`` tells
the shell how far the simulation is ahead of (wait) or behind (step at once) that schedule. When it
falls behind by more than LAG_LIMIT_WALL_S it re-anchors (the simulation slows down; it never races
to catch up) and ``check`` reports the speed actually achieved over the last window, and reports
again every REPEAT_WALL_S while it stays behind, and once it keeps up. Time is passed in, so the arithmetic is testable without a clock.
"""

from __future__ import annotations

from dataclasses import dataclass

LAG_LIMIT_WALL_S = 0.2   # behind schedule by more than this: the machine cannot keep up
WINDOW_WALL_S = 2.0      # achieved speed is measured over windows of this length
REPEAT_WALL_S = 10.0     # while it stays behind, the report is repeated this often


@dataclass
class _Window:
    wall_s: float
    sim_s: float


def chunk_steps(speed: float, control_rate_hz: float, least: int, longest: int, chunk_wall_s: float) -> int:
    """Control periods one step of the loop may hold: those of ``chunk_wall_s`` of wall time at ``speed``
    (a fast run must not look at its sockets thousands of times a simulated second), at least ``least``
    and at most ``longest`` (one period of the fast telemetry: its OUT rows are those at the ends of chunks)."""
    return max(least, min(int(chunk_wall_s * speed * control_rate_hz), longest))


class Pacer:
    def __init__(self, speed: float, wall_s: float, sim_s: float):
        if not speed > 0.0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.speed = speed
        self._anchor = _Window(wall_s, sim_s)
        self._window = _Window(wall_s, sim_s)
        self._start = _Window(wall_s, sim_s)
        self.lagging = False
        self._lagged_in_window = False
        self._reported_wall_s = wall_s

    def ahead_wall_s(self, sim_s: float, wall_s: float) -> float:
        """Wall seconds until the simulation time ``sim_s`` is due (negative: behind)."""
        return self._anchor.wall_s + (sim_s - self._anchor.sim_s) / self.speed - wall_s

    def check(self, sim_s: float, wall_s: float) -> str | None:
        """Call once per loop: re-anchors when too far behind; returns a message when the
        simulation falls behind, stays behind (every REPEAT_WALL_S) or keeps up again."""
        if -self.ahead_wall_s(sim_s, wall_s) > LAG_LIMIT_WALL_S:
            self._anchor = _Window(wall_s, sim_s)
            self._lagged_in_window = True
        if wall_s - self._window.wall_s < WINDOW_WALL_S:
            return None
        achieved = self.achieved(sim_s, wall_s, self._window)
        lagged, self._lagged_in_window = self._lagged_in_window, False
        self._window = _Window(wall_s, sim_s)
        if lagged and (not self.lagging or wall_s - self._reported_wall_s >= REPEAT_WALL_S):
            self.lagging = True
            self._reported_wall_s = wall_s
            return f"Cannot keep up with speed x{self.speed:g}: running at x{achieved:.2f}"
        if not lagged and self.lagging:
            self.lagging = False
            return f"Keeping up with speed x{self.speed:g} again"
        return None

    def achieved(self, sim_s: float, wall_s: float, since: _Window | None = None) -> float:
        """Simulation seconds per wall second since ``since`` (default: the start)."""
        w = since or self._start
        return (sim_s - w.sim_s) / (wall_s - w.wall_s) if wall_s > w.wall_s else 0.0

