"""What the actuators can no longer do: allocation saturation and a failed motor, told to the pilot.

``ActuatorMonitor.update(time_s, out, failed_motor)`` reads the core's OUT row after every advance and
returns the ``Event``s to send as STATUSTEXT; ``healthy`` is false while the actuators saturate or a
motor is failed (SYS_STATUS then clears its MOTOR_OUTPUTS health bit). Plain Python, simulation time.

* Saturation (OUT ``saturated``: the allocation clipped a motor speed or a tilt). An episode begins at
  the first saturated row and ends after SAT_CLEAR_S without one. Its start is told with the wrench
  lost at that moment (OUT ``lost_force_frd_n``, ``lost_moment_frd_nm``: commanded minus applied), at
  most once every SAT_REPEAT_S (episodes in between are counted and the next told start says how
  many); the end of a told episode is told with its duration and the peak lost wrench.
* A failed motor (SIM_MOT_FAIL 1..4: the core stops that motor and allocates on the other three): at
  once "Motor k failed", and MOTOR_REPORT_S later how the three rotors hold: whether the allocation
  reached the commanded wrench all along, the peak lost force and moment, the share of saturated
  rows, the peak position and attitude errors. "Motor k restored" when SIM_MOT_FAIL goes back to 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import OUT
from tiltsitl.base.math3d import attitude_error_rad
from tiltsitl.sitl.flight.vehicle import Event

SAT_CLEAR_S = 0.5        # an episode of saturation ends after this long without
SAT_REPEAT_S = 10.0      # the start of an episode is told at most this often
MOTOR_REPORT_S = 2.0     # after a motor fails, how the other three hold is told after this long
ROTORS = 4

_LOST_F = OUT["lost_force_frd_n"]
_LOST_M = OUT["lost_moment_frd_nm"]
_POS, _SP_POS = OUT["pos_ned_m"], OUT["sp_pos_ned_m"]
_QUAT, _SP_QUAT = OUT["quat"], OUT["sp_quat"]


def lost_wrench(out: np.ndarray) -> tuple[float, float]:
    """(|lost force| N, |lost moment| N m) of an OUT row."""
    return float(np.linalg.norm(out[_LOST_F])), float(np.linalg.norm(out[_LOST_M]))


def tracking_errors(out: np.ndarray) -> tuple[float, float]:
    """(position error m, attitude error deg) against the targets of an OUT row; NaN where the mode
    tracks no position (velocity, acceleration) or no attitude (rates)."""
    e_pos = float(np.linalg.norm(out[_POS] - out[_SP_POS]))
    e_att = math.degrees(float(attitude_error_rad(out[_QUAT], out[_SP_QUAT])))
    return e_pos, e_att


@dataclass
class _Episode:
    start_s: float
    last_s: float        # the latest saturated row
    peak_f_n: float
    peak_m_nm: float
    told: bool


@dataclass
class _MotorWatch:
    motor: int
    since_s: float
    rows: int = 0
    saturated_rows: int = 0
    peak_f_n: float = 0.0
    peak_m_nm: float = 0.0
    peak_pos_m: float = 0.0
    peak_att_deg: float = 0.0
    told: bool = False


class ActuatorMonitor:
    def __init__(self):
        self.failed_motor = 0
        self._episode: _Episode | None = None
        self._last_told_s = -math.inf
        self._untold = 0
        self._watch: _MotorWatch | None = None

    @property
    def saturated(self) -> bool:
        """In an episode of saturation."""
        return self._episode is not None

    @property
    def healthy(self) -> bool:
        return not self.saturated and self.failed_motor == 0

    def update(self, time_s: float, out: np.ndarray, failed_motor: int) -> list[Event]:
        events: list[Event] = []
        self._motor(time_s, failed_motor, events)
        saturated = out[OUT.saturated] != 0.0
        if saturated or self._watch is not None:
            lost_f, lost_m = lost_wrench(out)
        if self._watch is not None:
            self._observe(time_s, out, saturated, lost_f, lost_m, events)
        ep = self._episode
        if saturated:
            if ep is None:
                self._start(time_s, lost_f, lost_m, events)
            else:
                ep.last_s = time_s
                ep.peak_f_n, ep.peak_m_nm = max(ep.peak_f_n, lost_f), max(ep.peak_m_nm, lost_m)
        elif ep is not None and time_s - ep.last_s >= SAT_CLEAR_S:
            self._episode = None
            if ep.told:
                events.append(Event(mavlink.MAV_SEVERITY_INFO,
                                    f"Actuators within limits again after {ep.last_s - ep.start_s:.1f} s saturated "
                                    f"(lost up to |F| {ep.peak_f_n:.2f} N, |M| {ep.peak_m_nm:.3f} N m)"))
            else:
                self._untold += 1
        return events

    def _start(self, time_s: float, lost_f: float, lost_m: float, events: list[Event]) -> None:
        told = time_s - self._last_told_s >= SAT_REPEAT_S
        self._episode = _Episode(time_s, time_s, lost_f, lost_m, told)
        if not told:
            return
        self._last_told_s = time_s
        more = f" ({self._untold} more episodes since the last report)" if self._untold else ""
        self._untold = 0
        events.append(Event(mavlink.MAV_SEVERITY_WARNING,
                            f"Actuators saturated: lost |F| {lost_f:.2f} N, |M| {lost_m:.3f} N m{more}"))

    def _motor(self, time_s: float, failed: int, events: list[Event]) -> None:
        if failed == self.failed_motor:
            return
        if self.failed_motor:
            events.append(Event(mavlink.MAV_SEVERITY_INFO, f"Motor {self.failed_motor} restored: allocating on "
                                                           f"{ROTORS} rotors"))
        self.failed_motor = failed
        self._watch = None
        if failed:
            others = ", ".join(str(i) for i in range(1, ROTORS + 1) if i != failed)
            events.append(Event(mavlink.MAV_SEVERITY_CRITICAL,
                                f"Motor {failed} failed (SIM_MOT_FAIL): allocating on rotors {others}"))
            self._watch = _MotorWatch(failed, time_s)

    def _observe(self, time_s: float, out: np.ndarray, saturated: bool, lost_f: float, lost_m: float,
                 events: list[Event]) -> None:
        w = self._watch
        w.rows += 1
        w.saturated_rows += bool(saturated)
        w.peak_f_n, w.peak_m_nm = max(w.peak_f_n, lost_f), max(w.peak_m_nm, lost_m)
        e_pos, e_att = tracking_errors(out)
        w.peak_pos_m = max(w.peak_pos_m, e_pos) if math.isfinite(e_pos) else w.peak_pos_m
        w.peak_att_deg = max(w.peak_att_deg, e_att) if math.isfinite(e_att) else w.peak_att_deg
        if time_s - w.since_s < MOTOR_REPORT_S:
            return
        self._watch = None
        errors = f"position error up to {w.peak_pos_m:.3f} m, attitude error up to {w.peak_att_deg:.2f} deg"
        head = f"Motor {w.motor} out, {time_s - w.since_s:.1f} s on 3 rotors:"
        if w.saturated_rows == 0:
            events.append(Event(mavlink.MAV_SEVERITY_INFO, f"{head} commanded wrench held; {errors}"))
        else:
            share = 100.0 * w.saturated_rows / w.rows
            events.append(Event(mavlink.MAV_SEVERITY_CRITICAL,
                                f"{head} cannot hold the commanded wrench: lost |F| up to {w.peak_f_n:.3g} N, "
                                f"|M| up to {w.peak_m_nm:.3g} N m, saturated {share:.0f} % of the time; {errors}"))
