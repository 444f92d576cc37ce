"""The lockstep clock of ``tiltsitl serve --lockstep`` (docs/mavlink.md, "Lockstep"): the simulation
advances only as far as its clock holder has answered.

One client holds the clock: the system/component (on its link) whose LOCKSTEP_COMMAND (``wire.LOCKSTEP_COMMAND``,
param1 1) was accepted. Each of its setpoints names a time (time_boot_ms of SET_POSITION_TARGET_LOCAL_NED,
SET_POSITION_TARGET_GLOBAL_INT, SET_ATTITUDE_TARGET; the time of an exact setpoint,
``wire.exact_setpoint``): it is held back until the simulation reaches that time and handled then, so it
is in force from the first control step that starts at or after it; and it grants the simulation the control
steps that start up to that time plus the holder's ``hold_ms``. Without a grant the simulation waits. A reset
(``wire.RESET_POSE_COMMAND``) from the holder takes back what was granted and not yet run, with the setpoints
still held back: the vehicle then waits at the reset's time for the holder's answers from there on. Other
clients are served as ever (telemetry, commands, parameters), but their packets never move the clock.
A holder silent for SIM_LOCKSTEP_TO wall seconds, or that gives the clock back (param1 0), releases it: the
shell then runs at its --speed again.

``Gate`` is that bookkeeping, with the wall time passed in (testable without sockets or clocks); ``turn`` is
the one hook in the serve loop.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.mavlink import wire
from tiltsitl.sitl.clock import Pacer
from tiltsitl.telemetry import messages as telemetry

MS_PER_S = 1000.0
STEP_EPS = 1e-3          # of a control period: a step "starts at" a named millisecond within this
WAIT_WALL_S = 0.05       # longest single wait for the holder (a packet ends it at once)
HEARTBEAT_WALL_S = 1.0   # while the clock is held a HEARTBEAT goes out at least this often (wall), as at any --speed
TIMED_SETPOINTS = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                             "SET_ATTITUDE_TARGET"})
COMMANDS = frozenset({"COMMAND_LONG", "COMMAND_INT"})


@dataclass(frozen=True)
class Holder:
    """A client: its system and component ids and the link it speaks on (QGroundControl and tilt-gcs both
    default to system 255 component 190; each has its own link)."""

    system_id: int
    component_id: int
    link: str = ""

    def __str__(self) -> str:
        return f"system {self.system_id} component {self.component_id}"


def source(msg, channel) -> Holder:
    """Who sent ``msg`` on ``channel`` (a Channel, or None)."""
    return Holder(msg.get_srcSystem(), msg.get_srcComponent(), getattr(channel, "name", ""))


def named_time_ms(msg) -> int | None:
    """The time_boot_ms a setpoint names (None: the message is no setpoint that names a time)."""
    if msg.get_type() in TIMED_SETPOINTS:
        return int(msg.time_boot_ms)
    if wire.is_exact_setpoint(msg):
        return wire.exact_setpoint_of(msg)[0]
    return None


class Gate:
    """Who holds the clock, what it has granted, the setpoints it named held back until their time."""

    def __init__(self, timeout_s: Callable[[], float]):
        self.timeout_s = timeout_s          # SIM_LOCKSTEP_TO, read when needed: the holder's silence that releases it
        self.holder: Holder | None = None
        self.hold_ms = 0.0
        self.granted_ms: float | None = None   # steps starting at or before this may run (None: none)
        self._queue: list[tuple[int, int, object, object]] = []   # (time ms, arrival, msg, channel)
        self._arrivals = 0
        self._heard_wall_s: float | None = None
        self.released = False               # the clock came free (``pop_released``: the pacer re-anchors)
        self._heartbeat_wall_s = -math.inf

    @property
    def held(self) -> bool:
        return self.holder is not None

    # --- the holder ---------------------------------------------------------------------------------

    def request(self, params: list, who: Holder, time_s: float) -> tuple[int, str]:
        """LOCKSTEP_COMMAND from ``who`` at simulation time ``time_s``: (MAV_RESULT, text for the pilot)."""
        take, hold_ms = params[0], params[1]
        if take == wire.LOCKSTEP_RELEASE:
            if who != self.holder:
                return mavlink.MAV_RESULT_DENIED, f"Lockstep: {who} does not hold the clock"
            self._release()
            return mavlink.MAV_RESULT_ACCEPTED, f"Lockstep: {who} gave the clock back"
        hold_ms = 0.0 if math.isnan(hold_ms) else hold_ms
        if take != wire.LOCKSTEP_TAKE or not (math.isfinite(hold_ms) and 0.0 <= hold_ms <= 1e6):
            return mavlink.MAV_RESULT_DENIED, "Lockstep: param1 must be 1 (take) or 0 (give back), param2 a hold of 0..1e6 ms"
        if self.holder is not None and who != self.holder:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, f"Lockstep: the clock is held by {self.holder}"
        retake = who == self.holder
        self.holder, self.hold_ms = who, float(hold_ms)
        if not retake:
            self.granted_ms = None
            self._queue.clear()
            self._heard_wall_s = None   # stamped at the next ``expire``
        return mavlink.MAV_RESULT_ACCEPTED, f"Lockstep: {who} holds the clock at t = {time_s:.3f} s"

    def offer(self, msg, channel, wall_s: float) -> bool:
        """A received message: True when the gate keeps it (a timed setpoint of the holder, handled at its
        time by ``due``); a reset of the holder takes back the grant (and is handled at once)."""
        if self.holder is None or source(msg, channel) != self.holder:
            return False
        self._heard_wall_s = wall_s
        t_ms = named_time_ms(msg)
        if t_ms is not None:
            self._arrivals += 1
            bisect.insort(self._queue, (t_ms, self._arrivals, msg, channel), key=lambda e: (e[0], e[1]))
            grant = t_ms + self.hold_ms
            self.granted_ms = grant if self.granted_ms is None else max(self.granted_ms, grant)
            return True
        if msg.get_type() in COMMANDS and msg.command == wire.RESET_POSE_COMMAND:
            self.granted_ms = None
            self._queue.clear()
        return False

    def expire(self, wall_s: float) -> str | None:
        """Release the clock of a holder silent for ``timeout_s`` (wall): the text that says so, else None."""
        if self.holder is None:
            return None
        if self._heard_wall_s is None:
            self._heard_wall_s = wall_s
        silent, timeout = wall_s - self._heard_wall_s, self.timeout_s()
        if silent <= timeout:
            return None
        who = self.holder
        self._release()
        return f"Lockstep: {who} silent for {silent:.1f} s (SIM_LOCKSTEP_TO {timeout:g} s): clock released"

    def heartbeat_due(self, wall_s: float) -> bool:
        """True once per HEARTBEAT_WALL_S of wall time while the clock is held: the simulation may run slower
        than the wall clock (or wait for the holder), and a HEARTBEAT on its clock would then come too rarely."""
        if wall_s - self._heartbeat_wall_s < HEARTBEAT_WALL_S:
            return False
        self._heartbeat_wall_s = wall_s
        return True

    def pop_released(self) -> bool:
        released, self.released = self.released, False
        return released

    def _release(self) -> None:
        self.holder, self.granted_ms = None, None
        self._queue.clear()
        self.released = True

    # --- the simulation ------------------------------------------------------------------------------

    def due(self, t_s: float, rate_hz: float) -> list[tuple[object, object]]:
        """The held-back (message, channel) pairs in force at the step starting at ``t_s``, in the order of
        their times (and arrival), taken out of the queue."""
        limit = t_s * MS_PER_S + STEP_EPS * MS_PER_S / rate_hz
        n = bisect.bisect_right(self._queue, limit, key=lambda e: e[0])
        taken, self._queue = self._queue[:n], self._queue[n:]
        return [(msg, ch) for _, _, msg, ch in taken]

    def steps(self, t_s: float, rate_hz: float, most: int) -> int:
        """Control steps (at ``rate_hz``) that may run from ``t_s``: those granted, ending before the next
        held-back setpoint's time (it must be handled at its step), at most ``most``; 0: wait."""
        if self.granted_ms is None:
            return 0
        period_ms = MS_PER_S / rate_hz
        t_ms = t_s * MS_PER_S
        granted = math.floor((self.granted_ms - t_ms) / period_ms + STEP_EPS) + 1   # steps starting <= granted
        if self._queue:
            before_next = math.ceil((self._queue[0][0] - t_ms) / period_ms - STEP_EPS)  # steps before it
            granted = min(granted, max(1, before_next))
        return max(0, min(granted, most))


def logic_steps(t_s: float, rate_hz: float, logic_s: float) -> int:
    """Control steps from ``t_s`` up to the one that starts at ``logic_s`` (when the vehicle's logic and
    telemetry are due next: it ends the chunk, so its OUT row is the one sent, on the same grid of times as a
    headless log's rows), at least 1, at most a period of the fast telemetry."""
    longest = max(1, int(rate_hz / telemetry.FAST_RATE_HZ))
    if not math.isfinite(logic_s):
        return longest
    return max(1, min(math.floor((logic_s - t_s) * rate_hz + STEP_EPS) + 1, longest))


def turn(shell, wall_s: float) -> bool:
    """The serve loop's lockstep turn (``shell``: server.Shell of one vehicle): False when no client holds
    the clock (the loop paces itself by --speed, from a fresh anchor after a release); else the held-back
    setpoints now due handed to the vehicle and, once a wall second, a HEARTBEAT. How far the simulation
    then goes is the gate's (``Shell._steps_allowed``), how long it waits for the holder too (``_sleep_s``)."""
    gate = shell.lockstep
    text = gate.expire(wall_s)
    if text:
        shell.autopilot.statustext(mavlink.MAV_SEVERITY_WARNING, f"{text}; running at x{shell.speed:g}")
        shell._send([0])
    if not gate.held:
        if gate.pop_released():
            shell.pacer = Pacer(shell.speed, wall_s, shell.fleet.t)
        return False
    due = gate.due(shell.fleet.t, shell.rate_hz)
    for msg, ch in due:
        shell.autopilot.handle(msg, ch)
    if due:
        shell.woken([0])
    if gate.heartbeat_due(wall_s):   # the watching clients drop a link after ~3 s without one, whatever the pace
        for msg in shell.autopilot.stream_now("HEARTBEAT"):
            shell.autopilot.broadcast(msg)
        shell._send([0])
    return True
