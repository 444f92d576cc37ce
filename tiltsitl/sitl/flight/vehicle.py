"""The vehicle's flight logic: arming, PX4 flight modes, offboard setpoints.

Plain Python, no sockets and no clocks: commands and setpoints come in with the simulation time, a
SETPOINT row goes out to the core (``setpoint_row``), and what a pilot should be told is queued in
``events`` (the MAVLink side sends them as STATUSTEXT). ``update(t, out)`` hands it the core's
latest OUT row, from which it reads position, heading and ground contact.

Modes (PX4 custom modes, ``tiltsitl.mavlink.modes``):

* HOLD (AUTO.LOITER), the mode at start: hold the position and heading it was entered with, level.
* OFFBOARD: track the offboard targets (``setpoints``: the fully actuated rule while positions stream,
  else an attitude target's thrust flies as PX4's attitude offboard); entered only while setpoints stream.
* TAKEOFF (AUTO.TAKEOFF): climb at MPC_TKO_SPEED to the takeoff altitude above home, then HOLD.
* LAND (AUTO.LAND): descend at MPC_LAND_SPEED; landed and disarmed (below), it returns to HOLD.
* MISSION (AUTO.MISSION), RTL (AUTO.RTL): the navigator's targets (``navigator.AutoModes``); MISSION
  needs a mission on board and may be entered on the ground (it starts when armed: QGroundControl's
  PX4 flow); RTL needs the vehicle armed (also the failsafes' and the geofence's Return).
* ORBIT (POSCTL.ORBIT, DO_ORBIT) and POSCTL (MANUAL_CONTROL sticks, ``sticks.Sticks``).
* FOLLOW_TARGET (AUTO.FOLLOW_TARGET): follow what FOLLOW_TARGET messages report (``follow_target``),
  from FLW_TGT_DST at FLW_TGT_FA, FLW_TGT_HT up; armed only, as RTL.
* ALTCTL: the sticks as PX4's altitude mode reads them (``sticks.Sticks.altitude``): the height held, the
  place not; when the sticks are lost (COM_RC_LOSS_T) it switches to HOLD, which holds the place too.

Arming needs the vehicle on the ground, disarming too unless forced (PX4's magic 21196). Disarming
after a landing has one path for every mode: the land detector's ``auto_disarm``, COM_DISARM_LAND s
after it says landed (0 or less: it stays armed); a mode that lands (LAND, a mission's landing, RTL)
only names the landing in the text said then.

The failsafes (offboard loss, GCS link loss, low battery) are ``failsafes.Failsafes``, run from ``update``;
the pack they watch is ``battery.Battery``, drained in ``update`` by the OUT row's motor speeds. Arming is
refused while the battery is critical or worse (PX4's batteryCheck.cpp).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.airframe import ROTORS, Airframe
from tiltsitl.base.layout import OUT, SETPOINT
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight import battery, geofence, navigator, setpoints, sticks
from tiltsitl.sitl.flight.battery import Battery
from tiltsitl.sitl.flight.failsafes import Failsafes
from tiltsitl.sitl.flight.follow_target import FollowTarget
from tiltsitl.sitl.flight.land_detector import LandDetector
from tiltsitl.sitl.flight.navigator import AutoModes
from tiltsitl.sitl.flight.setpoints import AttitudeTarget, PositionTarget
from tiltsitl.sitl.flight.sticks import Sticks

SUPPORTED_MODES = (modes.HOLD, modes.OFFBOARD, modes.TAKEOFF, modes.LAND, modes.MISSION, modes.RTL, modes.POSCTL,
                   modes.ALTCTL, modes.FOLLOW_TARGET)
STICK_MODES = (modes.POSCTL, modes.ALTCTL)   # flown on MANUAL_CONTROL
AUTO_MODES = (modes.MISSION, modes.RTL)
NO_HOME_LAND = "Failsafe activated: switching to Land (no home to return to: COM_HOME_EN 0)"  # PX4's framework.cpp
TAKEOFF_ACCEPT_M = 0.1             # takeoff is complete this close to its altitude
LAND_TARGET_BELOW_GROUND_M = 1.0   # the descent aims below the ground so that it touches down for sure
# Down, a landing mode holds where it touched, this far into the ground (the descent itself aims
# LAND_TARGET_BELOW_GROUND_M down). The observer takes the ground's reaction for a disturbance and winds
# against it whatever the target; pressing in by 1 m it reaches the rotors' limits at once and loses up to
# 20 N of commanded force before COM_DISARM_LAND, by 0.02 m only 0.01 N, about 1.7 s after touchdown (PX4
# lowers its thrust once landed; that needs the kernel to know of the ground contact).
GROUND_PUSH_M = 0.02

_POS = OUT["pos_ned_m"]
_MOTORS = OUT["motor_rad_s"]
_QUAT = OUT["quat"]


@dataclass(frozen=True)
class Event:
    """A line for the pilot: MAV_SEVERITY_* and text."""

    severity: int
    text: str


class Vehicle:
    """Arming, modes and targets of one vehicle. ``params`` has ``get(name) -> float`` (user units); ``airframe``
    (base/airframe.py) gives the weight, gravity and thrust that scale the land detector, thrust setpoints and
    the battery's rotor load."""

    def __init__(self, params, airframe: Airframe):
        self._params = params
        self.armed = False
        self.mode = modes.HOLD
        self.position_target: PositionTarget | None = None   # the latest offboard targets
        self.attitude_target: AttitudeTarget | None = None
        self._exact: tuple | None = None   # (position, attitude, SETPOINT row) of the latest exact setpoint
        self.events: list[Event] = []
        self._out: np.ndarray | None = None
        self._last_setpoint_s = -math.inf
        self._last_position_s = -math.inf       # the last SET_POSITION_TARGET_* (the fully actuated rule's)
        self._anchor = setpoints.hold((0.0, 0.0, 0.0), 0.0, 0.0)  # HOLD point; TAKEOFF/LAND start
        self._mode_start_s = 0.0
        self._takeoff_alt_m = 0.0
        self._row = np.zeros(SETPOINT.size)
        self._row_key: tuple | None = None
        self.auto = AutoModes(params)             # AUTO.MISSION and AUTO.RTL
        self.land_detector = LandDetector(params)
        self.sticks = Sticks(params)              # MANUAL_CONTROL in POSCTL and ALTCTL
        self.follow = FollowTarget(params)        # FOLLOW_TARGET in, AUTO.FOLLOW_TARGET
        self.weight_n = airframe.mass_kg * airframe.gravity_m_s2   # m g (the land detector's scale)
        self.gravity_m_s2 = airframe.gravity_m_s2
        self.max_thrust_n = ROTORS * airframe.kf_n_s2 * airframe.motor_max_rad_s ** 2   # thrust_body's scale
        self.failsafes = Failsafes(params, self)
        self.battery = Battery(params, airframe.kf_n_s2, airframe.cd_m)
        self._touchdown: str | None = None        # what a mode's landing says ("Landing complete"), once down
        self._ground: PositionTarget | None = None   # then: where it sits, pressed GROUND_PUSH_M into the ground
        self._descent: PositionTarget | None = None  # LAND without a position: PX4's Descend (``descend``)
        self.fly_on = None   # a motor_failure.FlyOn (the Autopilot's): the attitude on three rotors, when active

    # --- the state, as the core last reported it ----------------------------------------------

    def update(self, time_s: float, out: np.ndarray) -> None:
        """Take the core's OUT row of the step that ended at ``time_s``; run failsafe and mode progress."""
        self._out = out
        self.land_detector.update(time_s, out, self.weight_n, self.armed)
        self.failsafes.check_battery(time_s, self.battery.update(time_s, out[_MOTORS], self.armed).warning)
        self.failsafes.check_link(time_s)
        if not self.failsafes.check_offboard(time_s):  # when it acts, the mode makes no progress this step
            self._progress(time_s)
        if self.mode in STICK_MODES and self.armed and not self.sticks.fresh(time_s) and not self.sticks.lost_said:
            self.sticks.lost_said = True
            timeout = self._params.get("COM_RC_LOSS_T")
            self.tell(mavlink.MAV_SEVERITY_WARNING, f"Manual control lost for {timeout:g} s (COM_RC_LOSS_T): holding")
            if self.mode == modes.ALTCTL:   # nothing in ALTCTL holds the place: HOLD does
                self.switch(modes.HOLD, time_s)
        reason = self.land_detector.auto_disarm(time_s, self._touchdown or "Landed") if self.armed else None
        if reason is not None:   # every mode, one path (PX4's COM_DISARM_LAND, COM_DISARM_PRFLT)
            self._disarmed()
            if self.mode == modes.LAND:
                self.switch(modes.HOLD, time_s)
            self.tell(mavlink.MAV_SEVERITY_INFO, reason)
        self.failsafes.run_pending(time_s)

    def _progress(self, time_s: float) -> None:
        """TAKEOFF reaching its altitude (then HOLD), LAND touching down, an orbit done (then HOLD), MISSION
        and RTL flown by the navigator (a touchdown that ends them is named in ``_touchdown``)."""
        if not self.landed:
            self._touchdown = self._ground = None
        if self.armed and self.mode == modes.TAKEOFF:
            goal = self._takeoff_goal_z_m()
            _, reached = self._ramp_z(time_s, goal, self._params.get("MPC_TKO_SPEED"))
            if reached and abs(self.pos_ned_m[2] - goal) < TAKEOFF_ACCEPT_M:
                x, y, _ = self._anchor.pos_ned_m
                self.switch(modes.HOLD, time_s, setpoints.hold((x, y, goal), self._anchor.yaw_rad, time_s))
                self.tell(mavlink.MAV_SEVERITY_INFO, f"Takeoff complete at {-goal:.1f} m, holding")
        elif self.armed and self.mode == modes.LAND and self.landed:
            if self._touchdown is None:
                self._touched_down("Landing complete", time_s)
        elif self.armed and self.mode == modes.ORBIT and self.auto.orbit_done(time_s):
            self.switch(modes.HOLD, time_s)
            self.tell(mavlink.MAV_SEVERITY_INFO, "Orbit complete, holding")
        elif self.armed and self.mode in AUTO_MODES:
            done = self.auto.update(self.mode, time_s, self.pos_ned_m, self.yaw_rad, self.landed)
            if done is not None:
                self._touched_down(done, time_s)

    def _touched_down(self, what: str, time_s: float) -> None:
        """A mode's landing reached the ground: said now; the land detector disarms (``update``), or, with
        COM_DISARM_LAND 0 or less, the vehicle says it stays armed."""
        self._touchdown = what
        x, y, z = (float(v) for v in self.pos_ned_m)
        self._ground = setpoints.hold((x, y, z + GROUND_PUSH_M), self.yaw_rad, time_s)
        delay = self._params.get("COM_DISARM_LAND")
        if delay <= 0.0:
            self.tell(mavlink.MAV_SEVERITY_INFO, f"{what}, armed on the ground (COM_DISARM_LAND {delay:g}: "
                                                 f"no auto-disarm)")
        else:
            self.tell(mavlink.MAV_SEVERITY_INFO, what)

    @property
    def landed(self) -> bool:
        """The ground holds the vehicle (before the first step: it starts on the ground)."""
        return self._out is None or self._out[OUT.on_ground] != 0.0

    @property
    def at_rest(self) -> bool:
        """Disarmed and held by the ground, not in OFFBOARD (whose setpoint stream is timed): until a
        packet comes, nothing of the logic can change (no mode progresses, no failsafe or land-detector
        timer runs), so it need not run between telemetry messages."""
        return not self.armed and self.landed and self.mode != modes.OFFBOARD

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
        detector = self.land_detector
        if detector.landed:       # the detector's word, as PX4 reports it (a touchdown is not yet landed)
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.armed and (self.mode == modes.LAND or self.auto.landing(self.mode) or detector.maybe_landed
                           or self._touchdown is not None):
            return mavlink.MAV_LANDED_STATE_LANDING   # maybe landed has no state of its own: still landing
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def system_status(self) -> int:
        if not self.armed:
            return mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_CRITICAL if self.failsafes.in_force else mavlink.MAV_STATE_ACTIVE

    def streaming(self, time_s: float) -> bool:
        """An offboard setpoint (of either kind) arrived within COM_OF_LOSS_T."""
        return time_s - self._last_setpoint_s <= self._params.get("COM_OF_LOSS_T")

    # --- commands: each returns a MAV_RESULT, and says why in ``events`` when it refuses ----------

    def arm(self, time_s: float, force: bool = False) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not (self.landed or force):
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Arming denied: not on the ground")
        state = self.battery.state
        if state.enabled and state.warning >= battery.WARNING_CRITICAL and not force:
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"Arming denied: Low battery level ({state.soc:.0%}, "
                                                           f"below BAT_CRIT_THR)")
        self.armed = True
        self._enter(time_s)
        self.tell(mavlink.MAV_SEVERITY_INFO, f"Armed in {modes.name_of(self.mode)}")
        return mavlink.MAV_RESULT_ACCEPTED

    def disarm(self, time_s: float, force: bool = False) -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not (self.landed or force):
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Disarm denied: in flight (force: param2 21196)")
        self._disarmed()
        if self.landed:
            self.tell(mavlink.MAV_SEVERITY_INFO, "Disarmed")
        else:
            self.tell(mavlink.MAV_SEVERITY_CRITICAL, "Disarmed in flight (forced)")
        return mavlink.MAV_RESULT_ACCEPTED

    def set_mode(self, time_s: float, mode: int) -> int:
        if mode not in SUPPORTED_MODES:
            names = " ".join(modes.name_of(m) for m in SUPPORTED_MODES)
            return self._refuse(mavlink.MAV_RESULT_UNSUPPORTED, f"Mode {modes.name_of(mode)} unsupported: {names}")
        if mode == modes.OFFBOARD and not self.streaming(time_s):
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                "Offboard rejected: stream setpoints first")
        if mode == modes.MISSION and not self.auto.mission.items:
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Mission rejected: no mission uploaded")
        if mode in STICK_MODES and not self.sticks.fresh(time_s):
            what = "Position" if mode == modes.POSCTL else "Altitude"
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                f"{what} mode rejected: no MANUAL_CONTROL (sticks) received")
        if mode == modes.RTL and not self.armed:
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Return rejected: not armed")
        if mode == modes.RTL and not self.has_home:
            # PX4 Commander.cpp (VEHICLE_CMD_NAV_RETURN_TO_LAUNCH, printRejectMode): AUTO_RTL cannot run
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                "Switching to AUTO_RTL is currently not available (no home: COM_HOME_EN 0)")
        if mode == modes.FOLLOW_TARGET and not self.armed:
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Follow target rejected: not armed")
        self.failsafes.pilot_took_over(mode)
        if mode == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if mode == modes.TAKEOFF:
            self._takeoff_alt_m = self._params.get("MIS_TAKEOFF_ALT")
        self.switch(mode, time_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def takeoff(self, time_s: float, altitude_m: float | None = None) -> int:
        """Climb to ``altitude_m`` above home (None: MIS_TAKEOFF_ALT); starts when armed."""
        alt = self._params.get("MIS_TAKEOFF_ALT") if altitude_m is None else float(altitude_m)
        if not alt > 0.0:
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"Takeoff denied: altitude {alt:g} m is not above home")
        self._takeoff_alt_m = alt
        self.failsafes.pilot_took_over(modes.TAKEOFF)
        self.switch(modes.TAKEOFF, time_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def reanchor(self, time_s: float) -> None:
        """The simulator moved the vehicle (a reset): restart the current mode from where it is now."""
        self._enter(time_s)

    def land(self, time_s: float) -> int:
        self.failsafes.pilot_took_over(modes.LAND)
        if self.mode != modes.LAND:
            self.switch(modes.LAND, time_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def descend(self, time_s: float, target: PositionTarget) -> None:
        """PX4's Descend (shown as AUTO.LAND): LAND tracking ``target`` (no position: an acceleration down,
        level), until the land detector disarms or a mode is commanded; nothing is said."""
        self.switch(modes.LAND, time_s)
        self._descent = target

    @property
    def has_home(self) -> bool:
        """A valid home to return to (``navigator.has_home``)."""
        return navigator.has_home(self._params)

    def return_to_launch(self, time_s: float) -> None:
        """A failsafe's or the geofence's Return: AUTO.RTL from here (armed only; the caller says why).
        Unlike ``set_mode`` the failsafe in force stays in force. Without a home, LAND where it is, as PX4's
        failsafe does with a Return that cannot run (commander/failsafe/framework.cpp getSelectedAction)."""
        if not self.armed:
            return
        if self.has_home:
            self.switch(modes.RTL, time_s)
        else:
            self.switch(modes.LAND, time_s)
            self.tell(mavlink.MAV_SEVERITY_CRITICAL, NO_HOME_LAND)

    def reposition(self, time_s: float, target_ned, speed_m_s: float | None, yaw_rad: float | None) -> int:
        """DO_REPOSITION: HOLD, flying from the hold point (or from here) to ``target_ned``."""
        if not self.armed or self.landed:
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Reposition rejected: not flying")
        if self.mode == modes.HOLD:   # from the point held, or from where an earlier reposition has got to
            start = self._anchor.pos_ned_m if self.auto.goto is None else self.auto.goto.position(time_s).pos_ned_m
        else:
            start = self.pos_ned_m
        self.failsafes.pilot_took_over(modes.HOLD)
        if self.mode != modes.HOLD:
            self.switch(modes.HOLD, time_s)
        yaw = self.yaw_rad if yaw_rad is None else yaw_rad
        self.auto.reposition(time_s, start, yaw, target_ned, speed_m_s)
        return mavlink.MAV_RESULT_ACCEPTED

    def start_orbit(self, time_s: float, center_ned, radius_m: float, speed_m_s: float, yaw_behaviour: int,
                    orbits: float) -> int:
        """DO_ORBIT: the ORBIT mode (POSCTL.ORBIT) round ``center_ned``."""
        if not self.armed or self.landed:
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Orbit rejected: not flying")
        self.failsafes.pilot_took_over(modes.ORBIT)
        self.switch(modes.ORBIT, time_s)
        self.auto.orbit = navigator.Orbit.start(self._params, self.auto.home, self.pos_ned_m, self.yaw_rad, time_s,
                                                center_ned, radius_m, speed_m_s, yaw_behaviour, orbits)
        return mavlink.MAV_RESULT_ACCEPTED

    def set_heading(self, time_s: float, yaw_rad: float) -> int:
        """CONDITION_YAW as a command: the heading of HOLD (a reposition's too), MISSION or RTL."""
        auto = self.auto
        guidance = {modes.MISSION: auto.mission.guidance, modes.RTL: auto.rtl.guidance if auto.rtl else None,
                    modes.HOLD: auto.goto}.get(self.mode)
        if not self.armed or self.mode not in (modes.HOLD, modes.MISSION, modes.RTL):
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                f"Condition yaw rejected in {modes.name_of(self.mode)} (HOLD, MISSION, RTL take it)")
        if guidance is not None:
            guidance.yaw_rad = yaw_rad
        elif self.mode == modes.HOLD:
            self._anchor = setpoints.hold(self._anchor.pos_ned_m, yaw_rad, time_s)
        return mavlink.MAV_RESULT_ACCEPTED

    # --- offboard setpoints (raise setpoints.SetpointError when unusable) --------------------------

    def receive_position_target(self, msg, time_s: float) -> None:
        yaw_now = self.position_target.yaw_at(time_s) if self.position_target else self.yaw_rad
        target = setpoints.decode_position_target(msg, time_s, self.pos_ned_m, self.yaw_rad, yaw_now)
        geofence.check_target(target, self._params)  # a target beyond the fence is refused like a bad one
        outside = self.auto.zone_refusal(target.pos_ned_m) if target.pos_mode == 0 else None
        if outside is not None:
            raise setpoints.SetpointError(f"x, y {outside}", "x, y")
        self.position_target = target
        self._last_setpoint_s = self._last_position_s = time_s

    def receive_attitude_target(self, msg, time_s: float) -> None:
        target = setpoints.decode_attitude_target(msg, time_s)
        quat_now = self._out[_QUAT] if self._out is not None else setpoints.IDENTITY
        force = setpoints.thrust_body_target(msg, target, quat_now, time_s, self.weight_n / self.gravity_m_s2,
                                             self.gravity_m_s2, self.max_thrust_n, self.yaw_rad)
        if force is None and time_s - self._last_position_s > self._params.get("COM_OF_LOSS_T"):
            # no positions streaming: the scalar thrust flies, as PX4's multicopter attitude offboard
            force = setpoints.scalar_thrust_target(msg, target, quat_now, time_s, self._params.get("MPC_THR_HOVER"),
                                                   self.gravity_m_s2, self.yaw_rad)
        self.attitude_target = target
        if force is not None:   # thrust_body or the scalar thrust: a force replaces the position target
            self.position_target = force
        self._last_setpoint_s = time_s

    def receive_exact_setpoint(self, row, time_s: float) -> None:
        """An exact setpoint (``wire.exact_setpoint``): both targets at once, and in OFFBOARD, while they are
        the targets in force, its SETPOINT row itself (omega_dot included, nothing rounded)."""
        position, attitude = setpoints.decode_exact(row, time_s)
        geofence.check_target(position, self._params)
        outside = self.auto.zone_refusal(position.pos_ned_m) if position.pos_mode == 0 else None
        if outside is not None:
            raise setpoints.SetpointError(f"x, y {outside}", "x, y")
        self.position_target, self.attitude_target = position, attitude
        self._exact = (position, attitude, np.array(row, dtype=float))
        self._last_setpoint_s = self._last_position_s = time_s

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
        elif self.mode == modes.POSCTL and self.armed:
            pos, att = self.sticks.target(time_s)
        elif self.mode == modes.FOLLOW_TARGET and self.armed:
            pos = self.follow.target(time_s, self.pos_ned_m, self.yaw_rad)
        elif self.mode == modes.ALTCTL and self.armed:
            lead = 0.0 if self.landed else sticks.LEAD_M   # on the ground: held where it sits, not pressed in
            pos, att = self.sticks.altitude(time_s, float(self.pos_ned_m[2]), self.gravity_m_s2, lead)
        else:
            auto = self.auto.target(self.mode, time_s) if self.armed else None
            pos, att = auto if auto is not None else (self._anchor, None)
        if self._ground is not None and self.mode != modes.OFFBOARD:
            pos, att = self._ground, None
        if self._descent is not None and self.mode == modes.LAND:   # no position to hold on the ground either
            pos, att = self._descent, None
        if att is None and self.fly_on is not None and self.fly_on.active:   # a motor out: not level (motor_failure)
            att = self.fly_on.attitude(pos, time_s)
        exact = self._exact
        if exact is not None and self.mode == modes.OFFBOARD and pos is exact[0] and att is exact[1]:
            return exact[2]
        key = (pos, att)
        if key != self._row_key or pos.yaw_rate_rad_s != 0.0:
            setpoints.setpoint_row(pos, att, time_s, self._row)
            self._row_key = key
        return self._row

    # --- what the failsafes (and the vehicle itself) do ------------------------------------------------

    def switch(self, mode: int, time_s: float, anchor: PositionTarget | None = None) -> None:
        """Into ``mode`` now, from where the vehicle is (or from ``anchor``); no checks, nothing said."""
        if mode != self.mode:
            self.auto.leave(self.mode)
        self.mode = mode
        self._touchdown = self._ground = self._descent = None   # a mode commanded on the ground starts afresh
        self._enter(time_s, anchor)

    def tell(self, severity: int, text: str) -> None:
        """Queue a line for the pilot (``events``)."""
        self.events.append(Event(severity, text))

    # --- internals --------------------------------------------------------------------------------

    def _enter(self, time_s: float, anchor: PositionTarget | None = None) -> None:
        """(Re)start the current mode from where the vehicle is now (or from ``anchor``)."""
        self._anchor = anchor or setpoints.hold(self.pos_ned_m, self.yaw_rad, time_s)
        self._mode_start_s = time_s
        if self.mode in STICK_MODES:
            self.sticks.start(self.pos_ned_m, self.yaw_rad, time_s)
        if self.mode == modes.FOLLOW_TARGET:
            self.follow.start(self.pos_ned_m, self.yaw_rad, time_s)
        if self.armed and self.mode in AUTO_MODES:
            self.auto.enter(self.mode, time_s, self.pos_ned_m, self.yaw_rad, self.landed)
        else:
            self.auto.goto = None   # a reposition ends where the mode is (re)entered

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

    def _disarmed(self) -> None:
        self.armed = False
        self._touchdown = self._ground = None
        self.failsafes.disarmed()

    def _refuse(self, result: int, text: str) -> int:
        self.tell(mavlink.MAV_SEVERITY_WARNING, text)
        return result

