"""The vehicle's flight logic: arming, PX4 flight modes, offboard setpoints, the failsafes.

Plain Python, no sockets and no clocks: commands and setpoints come in with the simulation time, a
SETPOINT row goes out to the core (``setpoint_row``), and what a pilot should be told is queued in
``events`` (the MAVLink side sends them as STATUSTEXT). ``update(t, out)`` hands it the core's
latest OUT row, from which it reads position, heading and ground contact.

Modes (PX4 custom modes, ``tiltsitl.mavlink.modes``):

* HOLD (AUTO.LOITER), the mode at start: hold the position and heading it was entered with, level.
* OFFBOARD: track the offboard targets (``setpoints``: the fully actuated rule); entered only while
  setpoints stream.
* TAKEOFF (AUTO.TAKEOFF): climb at MPC_TKO_SPEED to the takeoff altitude above home, then HOLD.
* LAND (AUTO.LAND): descend at MPC_LAND_SPEED; on touchdown disarm and return to HOLD.

Arming needs the vehicle on the ground, disarming too unless forced (PX4's magic 21196).

Failsafes (PX4's parameters; each says what happened in a STATUSTEXT, and the heartbeat shows
MAV_STATE_CRITICAL while one is in force):

* Offboard loss: in OFFBOARD, no setpoint of either kind for COM_OF_LOSS_T -> HOLD; after a further
  COM_FAIL_ACT_T in that HOLD, the action COM_OBL_RC_ACT (4 Land, 3 Return, 5 Hold: stay).
* GCS link loss: armed, a GCS has been heard (a HEARTBEAT of MAV_TYPE_GCS, ``gcs_heartbeat``) and
  none for COM_DL_LOSS_T -> HOLD, then after COM_FAIL_ACT_T the action NAV_DLL_ACT (3 Land, 2 Return,
  1 Hold: stay, 0 no failsafe). COM_DL_LOSS_T counts seconds of the link, which beats once a wall
  second: the vehicle waits ``link_time_scale`` (the shell's --speed, when above 1) times longer in
  its own time. A heartbeat again cancels the pending action (the vehicle stays in HOLD).
* Return: the vehicle has no RTL mode; Return lands where it is (and says so).
* A failsafe already landing goes on landing. The pending action is dropped when the pilot commands a
  mode (set mode, takeoff, land) or disarms, or when the vehicle is no longer in the failsafe's HOLD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import OUT, SETPOINT
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight import geofence, setpoints
from tiltsitl.sitl.flight.setpoints import AttitudeTarget, PositionTarget

SUPPORTED_MODES = (modes.HOLD, modes.OFFBOARD, modes.TAKEOFF, modes.LAND)
TAKEOFF_ACCEPT_M = 0.1             # takeoff is complete this close to its altitude
# Failsafe actions: PX4's values of COM_OBL_RC_ACT and NAV_DLL_ACT (those this vehicle has)
OBL_RETURN, OBL_LAND, OBL_HOLD = 3, 4, 5
DLL_NONE, DLL_HOLD, DLL_RETURN, DLL_LAND = 0, 1, 2, 3
OFFBOARD_LOSS, LINK_LOSS = "offboard loss", "GCS link loss"   # the failsafes, as ``Vehicle.failsafe`` names them
LAND_TARGET_BELOW_GROUND_M = 1.0   # the descent aims below the ground so that it touches down for sure

_POS = OUT["pos_ned_m"]
_QUAT = OUT["quat"]


@dataclass(frozen=True)
class Event:
    """A line for the pilot: MAV_SEVERITY_* and text."""

    severity: int
    text: str


@dataclass(frozen=True)
class PendingAction:
    """A failsafe's LAND, due at ``due_s`` unless cancelled; ``text`` is said when it happens."""

    cause: str
    due_s: float
    text: str


class Vehicle:
    """Arming, modes and targets of one vehicle. ``params`` has ``get(name) -> float`` (user units)."""

    def __init__(self, params):
        self._params = params
        self.armed = False
        self.mode = modes.HOLD
        self.position_target: PositionTarget | None = None   # the latest offboard targets
        self.attitude_target: AttitudeTarget | None = None
        self.events: list[Event] = []
        self._out: np.ndarray | None = None
        self._last_setpoint_s = -math.inf
        self._anchor = setpoints.hold((0.0, 0.0, 0.0), 0.0, 0.0)  # HOLD point; TAKEOFF/LAND start
        self._mode_start_s = 0.0
        self._takeoff_alt_m = 0.0
        self._row = np.zeros(SETPOINT.size)
        self._row_key: tuple | None = None
        # failsafes
        self.failsafe: str | None = None          # OFFBOARD_LOSS or LINK_LOSS while one is in force
        self.pending: PendingAction | None = None
        self.link_lost = False
        self.link_time_scale = 1.0                # simulation seconds per wall second of the link (>= 1)
        self._last_gcs_s: float | None = None     # the latest GCS HEARTBEAT (None: no GCS heard yet)

    # --- the state, as the core last reported it ----------------------------------------------

    def update(self, time_s: float, out: np.ndarray) -> None:
        """Take the core's OUT row of the step that ended at ``time_s``; run failsafe and mode progress."""
        self._out = out
        self._check_link(time_s)
        if self.mode == modes.OFFBOARD and not self.streaming(time_s):
            timeout = self._params.get("COM_OF_LOSS_T")
            self._fail_safe(time_s, OFFBOARD_LOSS, f"no offboard setpoint for {timeout:g} s (COM_OF_LOSS_T)",
                            _OBL_LANDS.get(int(self._params.get("COM_OBL_RC_ACT"))), "COM_OBL_RC_ACT")
        elif self.armed and self.mode == modes.TAKEOFF:
            goal = self._takeoff_goal_z_m()
            _, reached = self._ramp_z(time_s, goal, self._params.get("MPC_TKO_SPEED"))
            if reached and abs(self.pos_ned_m[2] - goal) < TAKEOFF_ACCEPT_M:
                x, y, _ = self._anchor.pos_ned_m
                self._switch(modes.HOLD, time_s, setpoints.hold((x, y, goal), self._anchor.yaw_rad, time_s))
                self._event(mavlink.MAV_SEVERITY_INFO, f"Takeoff complete at {-goal:.1f} m, holding")
        elif self.armed and self.mode == modes.LAND and self.landed:
            self._disarmed()
            self._switch(modes.HOLD, time_s)
            self._event(mavlink.MAV_SEVERITY_INFO, "Landing complete, disarmed")
        self._run_pending(time_s)

    @property
    def landed(self) -> bool:
        """The ground holds the vehicle (before the first step: it starts on the ground)."""
        return self._out is None or self._out[OUT.on_ground] != 0.0

    @property
    def pos_ned_m(self) -> np.ndarray:
        return np.zeros(3) if self._out is None else self._out[_POS]

    @property
    def yaw_rad(self) -> float:
        return 0.0 if self._out is None else setpoints.yaw_of(self._out[_QUAT])

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE_* for EXTENDED_SYS_STATE."""
        if self.armed and self.mode == modes.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.mode == modes.LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def system_status(self) -> int:
        if not self.armed:
            return mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_CRITICAL if self.failsafe else mavlink.MAV_STATE_ACTIVE

    def streaming(self, time_s: float) -> bool:
        """An offboard setpoint (of either kind) arrived within COM_OF_LOSS_T."""
        return time_s - self._last_setpoint_s <= self._params.get("COM_OF_LOSS_T")

    # --- commands: each returns a MAV_RESULT, and says why in ``events`` when it refuses ----------

    def arm(self, time_s: float, force: bool = False) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not (self.landed or force):
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Arming denied: not on the ground")
        self.armed = True
        self._enter(time_s)
        self._event(mavlink.MAV_SEVERITY_INFO, f"Armed in {modes.name_of(self.mode)}")
        return mavlink.MAV_RESULT_ACCEPTED

    def disarm(self, time_s: float, force: bool = False) -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not (self.landed or force):
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Disarm denied: in flight (force: param2 21196)")
        self._disarmed()
        if self.landed:
            self._event(mavlink.MAV_SEVERITY_INFO, "Disarmed")
        else:
            self._event(mavlink.MAV_SEVERITY_CRITICAL, "Disarmed in flight (forced)")
        return mavlink.MAV_RESULT_ACCEPTED

    def set_mode(self, time_s: float, mode: int) -> int:
        if mode not in SUPPORTED_MODES:
            names = " ".join(modes.name_of(m) for m in SUPPORTED_MODES)
            return self._refuse(mavlink.MAV_RESULT_UNSUPPORTED, f"Mode {modes.name_of(mode)} unsupported: {names}")
        if mode == modes.OFFBOARD and not self.streaming(time_s):
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                "Offboard rejected: stream setpoints first")
        self._pilot_took_over(mode)
        if mode == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if mode == modes.TAKEOFF:
            self._takeoff_alt_m = self._params.get("MIS_TAKEOFF_ALT")
        self._switch(mode, time_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def takeoff(self, time_s: float, altitude_m: float | None = None) -> int:
        """Climb to ``altitude_m`` above home (None: MIS_TAKEOFF_ALT); starts when armed."""
        alt = self._params.get("MIS_TAKEOFF_ALT") if altitude_m is None else float(altitude_m)
        if not alt > 0.0:
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"Takeoff denied: altitude {alt:g} m is not above home")
        self._takeoff_alt_m = alt
        self._pilot_took_over(modes.TAKEOFF)
        self._switch(modes.TAKEOFF, time_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def reanchor(self, time_s: float) -> None:
        """The simulator moved the vehicle (a reset): restart the current mode from where it is now."""
        self._enter(time_s)

    def land(self, time_s: float) -> int:
        self._pilot_took_over(modes.LAND)
        if self.mode != modes.LAND:
            self._switch(modes.LAND, time_s)
        return mavlink.MAV_RESULT_ACCEPTED

    # --- the GCS link ---------------------------------------------------------------------------

    def gcs_heartbeat(self, time_s: float) -> None:
        """A ground station's HEARTBEAT arrived (the link to the pilot is alive)."""
        self._last_gcs_s = time_s
        if not self.link_lost:
            return
        self.link_lost = False
        text = "GCS link regained"
        if self.pending is not None and self.pending.cause == LINK_LOSS:
            self.pending = None
            text += f", failsafe action cancelled: {modes.name_of(self.mode)}"
        if self.failsafe == LINK_LOSS:
            self.failsafe = self.pending.cause if self.pending is not None else None
        self._event(mavlink.MAV_SEVERITY_INFO, text)

    # --- offboard setpoints (raise setpoints.SetpointError when unusable) --------------------------

    def receive_position_target(self, msg, time_s: float) -> None:
        yaw_now = self.position_target.yaw_at(time_s) if self.position_target else self.yaw_rad
        target = setpoints.decode_position_target(msg, time_s, self.pos_ned_m, self.yaw_rad, yaw_now)
        geofence.check_target(target, self._params)  # a target beyond the fence is refused like a bad one
        self.position_target = target
        self._last_setpoint_s = time_s

    def receive_attitude_target(self, msg, time_s: float) -> None:
        self.attitude_target = setpoints.decode_attitude_target(msg, time_s)
        self._last_setpoint_s = time_s

    # --- what the core tracks ---------------------------------------------------------------------

    def setpoint_row(self, time_s: float) -> np.ndarray:
        """The SETPOINT row for the control steps from ``time_s`` (a buffer reused between calls)."""
        att = None
        if self.mode == modes.OFFBOARD:
            pos = self.position_target or self._anchor
            a = self.attitude_target
            if a is not None and time_s - a.time_s <= self._params.get("COM_OF_LOSS_T"):
                att = a
        elif self.mode == modes.TAKEOFF:
            pos = self._ramp(time_s, self._takeoff_goal_z_m(), self._params.get("MPC_TKO_SPEED"))
        elif self.mode == modes.LAND:
            pos = self._ramp(time_s, LAND_TARGET_BELOW_GROUND_M, self._params.get("MPC_LAND_SPEED"))
        else:
            pos = self._anchor
        key = (pos, att)
        if key != self._row_key or pos.yaw_rate_rad_s != 0.0:
            setpoints.setpoint_row(pos, att, time_s, self._row)
            self._row_key = key
        return self._row

    # --- internals --------------------------------------------------------------------------------

    def _switch(self, mode: int, time_s: float, anchor: PositionTarget | None = None) -> None:
        self.mode = mode
        self._enter(time_s, anchor)

    def _enter(self, time_s: float, anchor: PositionTarget | None = None) -> None:
        """(Re)start the current mode from where the vehicle is now (or from ``anchor``)."""
        self._anchor = anchor or setpoints.hold(self.pos_ned_m, self.yaw_rad, time_s)
        self._mode_start_s = time_s

    def _takeoff_goal_z_m(self) -> float:
        return -self._takeoff_alt_m  # home is the origin of local NED, on the ground

    def _ramp(self, time_s: float, goal_z_m: float, speed_m_s: float) -> PositionTarget:
        """The anchor with its height moving towards goal_z_m at speed_m_s since the mode started."""
        x, y, _ = self._anchor.pos_ned_m
        z, _ = self._ramp_z(time_s, goal_z_m, speed_m_s)
        return setpoints.hold((x, y, z), self._anchor.yaw_rad, self._anchor.time_s)

    def _ramp_z(self, time_s: float, goal_z_m: float, speed_m_s: float) -> tuple[float, bool]:
        """(height of the ramp from the anchor towards goal_z_m at time_s, whether it got there)."""
        z0 = self._anchor.pos_ned_m[2]
        reach = speed_m_s * max(time_s - self._mode_start_s, 0.0)
        if reach >= abs(goal_z_m - z0):
            return goal_z_m, True
        return z0 + math.copysign(reach, goal_z_m - z0), False

    def _check_link(self, time_s: float) -> None:
        """GCS link loss: armed, a GCS heard once, silent for COM_DL_LOSS_T (seconds of the link)."""
        if not self.armed or self.link_lost or self._last_gcs_s is None:
            return
        action = int(self._params.get("NAV_DLL_ACT"))
        timeout = self._params.get("COM_DL_LOSS_T")
        if action == DLL_NONE or time_s - self._last_gcs_s <= timeout * max(1.0, self.link_time_scale):
            return
        self.link_lost = True
        self._fail_safe(time_s, LINK_LOSS, f"no GCS heartbeat for {timeout:g} s (COM_DL_LOSS_T)",
                        _DLL_LANDS.get(action), "NAV_DLL_ACT")

    def _fail_safe(self, time_s: float, cause: str, what: str, lands: str | None, param: str) -> None:
        """HOLD now, and LAND after COM_FAIL_ACT_T when ``lands`` (None: hold; "return": a Return that
        lands here; "land"). A vehicle that is landing goes on landing."""
        self.failsafe = cause
        severity = mavlink.MAV_SEVERITY_CRITICAL
        lands = lands if self.armed else None  # disarmed: nothing to land
        if self.mode == modes.LAND:
            self._event(severity, f"Failsafe: {what}: landing goes on")
            return
        action = "LAND" if lands == "land" else "Return (no RTL: LAND here)"
        delay_s = self._params.get("COM_FAIL_ACT_T")
        if lands is not None and delay_s <= 0.0:
            self._switch(modes.LAND, time_s)
            self._event(severity, f"Failsafe: {what}: {action} ({param})")
            return
        if self.mode != modes.HOLD:
            self._switch(modes.HOLD, time_s)
        if lands is None:
            self._event(severity, f"Failsafe: {what}: HOLD ({param})")
            return
        if self.pending is not None:  # an earlier failsafe's action comes first
            self._event(severity, f"Failsafe: {what}: HOLD ({self.pending.cause} action pending)")
            return
        self.pending = PendingAction(cause, time_s + delay_s, f"Failsafe: {action} after {delay_s:g} s of HOLD "
                                                              f"(COM_FAIL_ACT_T, {param})")
        self._event(severity, f"Failsafe: {what}: HOLD, {action} in {delay_s:g} s ({param})")

    def _run_pending(self, time_s: float) -> None:
        p = self.pending
        if p is None or time_s < p.due_s:
            return
        self.pending = None
        if self.armed and self.mode == modes.HOLD:
            self._switch(modes.LAND, time_s)
            self._event(mavlink.MAV_SEVERITY_CRITICAL, p.text)

    def _pilot_took_over(self, mode: int) -> None:
        """An accepted mode command ends the failsafe in force (not the link watch) and its action."""
        if self.pending is not None:
            self._event(mavlink.MAV_SEVERITY_INFO, f"Failsafe action cancelled: {modes.name_of(mode)} commanded")
        self.pending = None
        self.failsafe = LINK_LOSS if self.link_lost and self.failsafe == LINK_LOSS else None

    def _disarmed(self) -> None:
        self.armed = False
        self.pending = None
        self.failsafe = None
        self.link_lost = False

    def _refuse(self, result: int, text: str) -> int:
        self._event(mavlink.MAV_SEVERITY_WARNING, text)
        return result

    def _event(self, severity: int, text: str) -> None:
        self.events.append(Event(severity, text))


_OBL_LANDS = {OBL_RETURN: "return", OBL_LAND: "land", OBL_HOLD: None}
_DLL_LANDS = {DLL_HOLD: None, DLL_RETURN: "return", DLL_LAND: "land"}
