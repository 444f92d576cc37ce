"""Failures injected with MAV_CMD_INJECT_FAILURE (MAVSDK ``Failure.inject``), taken as PX4 takes them, and
PX4's reactions to them. Plain Python, simulation time: ``inject`` answers one command, ``update`` runs after
every step of the core; what the core must know is written into the vehicle's parameter row (the failure
columns of ``params.RUNTIME_COLUMNS``).

The command (PX4 src/modules/mavlink/mavlink_receiver.cpp, MAV_CMD_INJECT_FAILURE): DENIED while SYS_FAILURE_EN
is 0 (MAVSDK then answers DISABLED itself, from the parameter); param1 a FAILURE_UNIT, param2 a FAILURE_TYPE,
param3 the instance (0: all, 1..: that one), each rounded as PX4 rounds them (``int(p + 0.5)``). A unit this
vehicle does not simulate, or a type PX4 SITL does not simulate for that unit, is UNSUPPORTED
(src/modules/simulation/failure_injection/failureInjection.cpp, src/modules/commander/failure_detector/
FailureInjector.cpp answer so too); an instance the vehicle does not have (motor 7, gyro 2) is DENIED. Every
refusal says why in a STATUSTEXT.

What takes effect:

* Motors 1..4 (FAILURE_UNIT_SYSTEM_MOTOR). OFF: the motor stops and stays stopped. WRONG: as PX4 SITL does it
  (FailureInjector::manipulateEscStatus), the motor runs on and only its ESC report goes wrong (voltage and
  current x 0.1, rpm x 10), which the failure detector takes for a failed motor. STUCK (not in PX4, whose
  answer is UNSUPPORTED): the motor holds the speed it had, whatever it is commanded. A motor that is off or
  reports wrong is detected at once ("Motor failure detected"; SYS_STATUS MOTOR_OUTPUTS unhealthy), then
  PX4's reaction: CA_FAILURE_MODE 1 removes the first failed motor from the allocation (it re-solves on the
  other three, as SIM_MOT_FAIL does), 0 keeps allocating on four; COM_ACT_FAIL_ACT (failsafe.cpp
  fromActuatorFailureActParam) 0 warning only, 1 Hold, 2 Land, 3 Return, 4 Terminate, after the failsafe's
  HOLD of COM_FAIL_ACT_T (``failsafes.Failsafes.engage``). A stuck motor is not detected (its ESC reports
  what it does).
* Tilt servos 1..4 (FAILURE_UNIT_SYSTEM_SERVO, this vehicle's own): STUCK holds the tilt it had.
* Sensors, only with the sensor model on (SIM_SENS_PRESET 1 or 2; at 0 the controllers see the truth and
  there is nothing to fail): the gyroscope and accelerometer (one of each), the GNSS position (preset 2:
  FAILURE_UNIT_SENSOR_GPS) and the attitude aid (preset 2: its AHRS heading, FAILURE_UNIT_SENSOR_MAG), motion
  capture (preset 1: FAILURE_UNIT_SENSOR_VIO, position and attitude). OFF and STUCK, as PX4 SITL has them for
  these units (plant/sensors.py FAIL_*): an IMU that is off or stuck leaves the controllers its last sample;
  an external fix that is off gives none (the estimator runs on the IMU alone), one that is stuck its last
  value. GPS WRONG: PX4 SITL moves the fix by 1 deg in latitude and longitude and 100 m up
  (failureInjection.cpp handle_gps_failure), a jump far beyond EKF2's innovation gate, which rejects every such
  sample: the estimator gets none, as with OFF (this estimator has no gate of its own to find that out). The
  failed sensor's SYS_STATUS health bit is cleared. Without a position fix for EKF2's no-aiding
  time (EKF2_NOAID_TOUT's default, 5 s) the position is lost and, flying, the vehicle falls back as PX4's
  commander does (failsafe.cpp checkModeFallback: no mode needing a position can run, RTL and Land neither):
  Descend, PX4's FlightTaskDescend without a vertical velocity, level at 0.3 m/s^2 down, until the land
  detector disarms.

The battery OFF reads the empty pack, as PX4's BatterySimulator does (``battery.Battery.force_empty``), and
the low-battery failsafe takes its emergency action.

FAILURE_TYPE_OK restores the unit (instance 0: every one). Not simulated here, UNSUPPORTED: the barometer,
optical flow, distance sensor, airspeed, avoidance, RC and MAVLink signal units, and GARBAGE, SLOW,
DELAYED, INTERMITTENT (PX4 SITL simulates none of these).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import OUT, POS_MODE_ACCELERATION
from tiltsitl.base.math3d import rotate_inv
from tiltsitl.base.params import NO_HOLD, ROW, Derived
from tiltsitl.mavlink import modes
from tiltsitl.plant import sensors
from tiltsitl.sitl.flight import geofence
from tiltsitl.sitl.flight.failsafes import LAND, RETURN
from tiltsitl.sitl.flight.setpoints import PositionTarget
from tiltsitl.sitl.flight.vehicle import Event

OK, OFF, STUCK, WRONG = (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_STUCK,
                         mavlink.FAILURE_TYPE_WRONG)
TYPE_NAMES = {mavlink.FAILURE_TYPE_OK: "ok", mavlink.FAILURE_TYPE_OFF: "off", mavlink.FAILURE_TYPE_STUCK: "stuck",
              mavlink.FAILURE_TYPE_GARBAGE: "garbage", mavlink.FAILURE_TYPE_WRONG: "wrong",
              mavlink.FAILURE_TYPE_SLOW: "slow", mavlink.FAILURE_TYPE_DELAYED: "delayed",
              mavlink.FAILURE_TYPE_INTERMITTENT: "intermittent"}
UNIT_NAMES = {mavlink.FAILURE_UNIT_SENSOR_GYRO: "gyro", mavlink.FAILURE_UNIT_SENSOR_ACCEL: "accel",
              mavlink.FAILURE_UNIT_SENSOR_MAG: "mag", mavlink.FAILURE_UNIT_SENSOR_BARO: "baro",
              mavlink.FAILURE_UNIT_SENSOR_GPS: "GPS", mavlink.FAILURE_UNIT_SENSOR_OPTICAL_FLOW: "optical flow",
              mavlink.FAILURE_UNIT_SENSOR_VIO: "vio", mavlink.FAILURE_UNIT_SENSOR_DISTANCE_SENSOR: "distance sensor",
              mavlink.FAILURE_UNIT_SENSOR_AIRSPEED: "airspeed", mavlink.FAILURE_UNIT_SYSTEM_BATTERY: "battery",
              mavlink.FAILURE_UNIT_SYSTEM_MOTOR: "motor", mavlink.FAILURE_UNIT_SYSTEM_SERVO: "servo",
              mavlink.FAILURE_UNIT_SYSTEM_AVOIDANCE: "avoidance", mavlink.FAILURE_UNIT_SYSTEM_RC_SIGNAL: "RC signal",
              mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: "MAVLink signal"}
MOTOR, SERVO = mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_UNIT_SYSTEM_SERVO
GYRO, ACCEL, MAG = mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_UNIT_SENSOR_ACCEL, mavlink.FAILURE_UNIT_SENSOR_MAG
GPS, VIO = mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_UNIT_SENSOR_VIO
BATTERY = mavlink.FAILURE_UNIT_SYSTEM_BATTERY
ACTUATORS = 4                       # motors and tilt servos, 1..4 each
# the failure types each modelled unit takes (besides OK)
TYPES = {MOTOR: (OFF, STUCK, WRONG), SERVO: (STUCK,), GYRO: (OFF, STUCK), ACCEL: (OFF, STUCK), MAG: (OFF, STUCK),
         GPS: (OFF, STUCK, WRONG), VIO: (OFF, STUCK),
         BATTERY: (OFF,)}   # PX4's BatterySimulator: OFF reads the empty cell voltage (battery.Battery.force_empty)
# the sensor channels (plant/sensors.py FAIL_*) a sensor unit fails, and the preset that has it (None: both)
CHANNELS = {GYRO: ((sensors.FAIL_GYRO,), None), ACCEL: ((sensors.FAIL_ACCEL,), None),
            GPS: ((sensors.FAIL_POS,), sensors.SENS_GNSS), MAG: ((sensors.FAIL_ATT,), sensors.SENS_GNSS),
            VIO: ((sensors.FAIL_POS, sensors.FAIL_ATT), sensors.SENS_MOCAP)}
PRESET_NAMES = {sensors.SENS_NONE: "no sensor model", sensors.SENS_MOCAP: "motion capture",
                sensors.SENS_GNSS: "GNSS"}
# SYS_STATUS health bits of what fails
HEALTH_BITS = {GYRO: mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, ACCEL: mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
               MAG: mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, GPS: mavlink.MAV_SYS_STATUS_SENSOR_GPS,
               VIO: mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION, MOTOR: mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
               SERVO: mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, BATTERY: mavlink.MAV_SYS_STATUS_SENSOR_BATTERY}
# With no sensor model (SIM_SENS_PRESET 0) the controllers see the truth: an ideal IMU, whose dead reckoning is
# exact. PX4 SITL's default vehicle has a GPS all the same, and a script that turns it off (MAVSDK's
# failure_injection example) expects the position to be lost: GPS off (and wrong, which EKF2 rejects as none)
# then takes the flight logic's position away after EKF2_NOAID_TOUT, as with the sensor model; stuck needs a
# sensor model (what the filter makes of a frozen fix).
IDEAL_GPS_TYPES = (OK, OFF, WRONG)
NOAID_TIMEOUT_S = 5.0               # PX4 EKF2_NOAID_TOUT default (5e6 us): dead reckoning before the position is lost
DESCEND_ACC_M_S2 = 0.3              # PX4 FlightTaskDescend.cpp: no vertical velocity, descend at 0.3 m/s^2
# COM_ACT_FAIL_ACT (PX4's values) as the geofence's actions (GF_ACTION values, ``geofence.act``)
ACT_WARN, ACT_HOLD, ACT_LAND, ACT_RETURN, ACT_TERMINATE = range(5)
_ACT_LANDS = {ACT_HOLD: None, ACT_LAND: LAND, ACT_RETURN: RETURN}
SEVERITY = mavlink.MAV_SEVERITY_CRITICAL
MOTOR_FAILURE = "motor failure"      # the failsafe's cause (``Failsafes.in_force``)


@dataclass(frozen=True)
class Answer:
    """MAV_RESULT of an INJECT_FAILURE and what is said about it (severity, text)."""

    result: int
    severity: int
    text: str


def decoded(p: list) -> tuple[int, int, int] | None:
    """(unit, type, instance) of params 1-3, rounded as PX4 rounds them; None when one is not a number."""
    if not all(isinstance(v, float | int) and math.isfinite(v) for v in p[:3]):
        return None
    return int(math.floor(p[0] + 0.5)), int(math.floor(p[1] + 0.5)), int(math.floor(p[2] + 0.5))


def specific_force_frd(out: np.ndarray, gravity_m_s2: float) -> tuple[float, float, float]:
    """What an accelerometer reads in an OUT row: R^T (a - g e_3), body (m/s^2)."""
    a = out[OUT["acc_ned_m_s2"]]
    return rotate_inv(tuple(float(q) for q in out[OUT["quat"]]), (float(a[0]), float(a[1]), float(a[2]) - gravity_m_s2))


class Failures:
    """The injected failures of one vehicle: ``row`` its parameter row (the failure columns are written),
    ``params`` its parameter store, ``vehicle`` its ``vehicle.Vehicle`` (modes and failsafes)."""

    def __init__(self, params, row: np.ndarray, vehicle, gravity_m_s2: float):
        self._params, self._row, self._vehicle, self._g = params, row, vehicle, gravity_m_s2
        self._derived = Derived(params, ("SYS_FAILURE_EN", "CA_FAILURE_MODE", "COM_ACT_FAIL_ACT", "SIM_SENS_PRESET"))
        self.motors: dict[int, int] = {}        # motor 1..4 -> OFF, STUCK or WRONG
        self.servos: set[int] = set()           # stuck tilt servos 1..4
        self.sensors: dict[int, int] = {}       # sensor unit -> OFF or STUCK
        self.detected: list[int] = []           # failed motors the failure detector reported, in order
        self._events: list[Event] = []
        self._fix_lost_s: float | None = None   # since when no position fix corrects the estimate
        self.position_lost = False
        self._descent: PositionTarget | None = None

    # --- the command ----------------------------------------------------------------------------------

    def inject(self, p: list, out: np.ndarray) -> Answer:
        """Answer MAV_CMD_INJECT_FAILURE with params ``p``; on ACCEPTED the failure is in force at the next step."""
        enabled, _, _, preset = self._derived.values()
        if not enabled:
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Failure injection disabled (SYS_FAILURE_EN 0)")
        args = decoded(p)
        if args is None:
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Failure injection denied: param1 (unit), param2 (type) "
                                                           "and param3 (instance) must be numbers")
        unit, type_, instance = args
        if unit not in UNIT_NAMES or type_ not in TYPE_NAMES:
            what = f"unit {unit}" if unit not in UNIT_NAMES else f"type {type_}"
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"Failure injection denied: no failure {what} in MAVLink")
        name, kind = UNIT_NAMES[unit], TYPE_NAMES[type_]
        if unit not in TYPES:
            return self._refuse(mavlink.MAV_RESULT_UNSUPPORTED, f"Failure {name} {kind} unsupported: this vehicle "
                                                                f"does not simulate its {name}")
        if type_ != OK and type_ not in TYPES[unit]:
            takes = ", ".join(TYPE_NAMES[t] for t in TYPES[unit])
            return self._refuse(mavlink.MAV_RESULT_UNSUPPORTED, f"Failure {name} {kind} unsupported: the {name} "
                                                                f"takes {takes}, ok")
        count = ACTUATORS if unit in (MOTOR, SERVO) else 1
        if not 0 <= instance <= count:
            have = f"{name}s 1-{count}" if count > 1 else f"one {name}"
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"Failure injection denied: no {name} {instance}: "
                                                           f"this vehicle has {have} (0: all)")
        if unit in CHANNELS and not (unit == GPS and int(preset) == sensors.SENS_NONE and type_ in IDEAL_GPS_TYPES):
            needs = CHANNELS[unit][1]
            if int(preset) == sensors.SENS_NONE or (needs is not None and int(preset) != needs):
                return self._refuse(mavlink.MAV_RESULT_UNSUPPORTED,
                                    f"Failure {name} {kind} unsupported: no {name} with SIM_SENS_PRESET "
                                    f"{int(preset)} ({PRESET_NAMES.get(int(preset), '?')})")
        which = range(1, count + 1) if instance == 0 else (instance,)
        if unit == MOTOR:
            self._motors(type_, which, out)
        elif unit == SERVO:
            self._servos(type_, which, out)
        elif unit == BATTERY:
            self._vehicle.battery.force_empty = type_ != OK
        else:
            self._sensor(unit, type_, out)
        self._apply()
        label = f"{name} {instance}" if count > 1 and instance else (f"all {name}s" if count > 1 else name)
        return Answer(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_SEVERITY_INFO if type_ == OK else SEVERITY,
                      f"Failure injected: {label} {kind}")

    def _refuse(self, result: int, text: str) -> Answer:
        return Answer(result, mavlink.MAV_SEVERITY_WARNING, text)

    def _motors(self, type_: int, which, out: np.ndarray) -> None:
        speeds = out[OUT["motor_rad_s"]]
        for k in which:
            if type_ == OK:
                self.motors.pop(k, None)
                if k in self.detected:
                    self.detected.remove(k)
            elif type_ == STUCK:
                self.motors[k] = STUCK
                self._row[ROW.motor_hold_rad_s + k - 1] = float(speeds[k - 1])
            else:
                self.motors[k] = type_

    def _servos(self, type_: int, which, out: np.ndarray) -> None:
        tilts = out[OUT["tilt_rad"]]
        for k in which:
            if type_ == OK:
                self.servos.discard(k)
            else:
                self.servos.add(k)
                self._row[ROW.tilt_hold_rad + k - 1] = float(tilts[k - 1])

    def _sensor(self, unit: int, type_: int, out: np.ndarray) -> None:
        if type_ == OK:
            self.sensors.pop(unit, None)
        else:
            self.sensors[unit] = type_
        if unit == GPS and type_ == WRONG:
            self._events.append(Event(mavlink.MAV_SEVERITY_WARNING, "GPS fix rejected: it jumped 1 deg and 100 m "
                                                                    "(beyond EKF2's innovation gate)"))
        # what a stuck sensor keeps giving: its reading at this step (the gyroscope's is in the row; the
        # others' noise-free value, a sample's worth from the reading)
        r = self._row
        if unit == GYRO:
            r[ROW["held_gyro_rad_s"]] = out[OUT["est_omega_frd_rad_s"]]
        if unit == ACCEL:
            r[ROW["held_accel_m_s2"]] = specific_force_frd(out, self._g)
        if unit in (GPS, VIO):
            r[ROW["held_pos_ned_m"]] = out[OUT["pos_ned_m"]]
        if unit in (MAG, VIO):
            r[ROW["held_quat"]] = out[OUT["quat"]]

    def _apply(self) -> None:
        """The failure columns of the row from the failures in force."""
        r = self._row
        for k in range(1, ACTUATORS + 1):
            state = self.motors.get(k)
            if state is None or state == WRONG:   # a wrong ESC report: the motor itself runs on
                r[ROW.motor_hold_rad_s + k - 1] = NO_HOLD
            elif state == OFF:
                r[ROW.motor_hold_rad_s + k - 1] = 0.0
            if k not in self.servos:
                r[ROW.tilt_hold_rad + k - 1] = NO_HOLD
        channels = [sensors.FAIL_NONE] * 4
        for unit, type_ in self.sensors.items():
            for ch in CHANNELS[unit][0]:   # a wrong fix: rejected by EKF2's gate, as none
                channels[ch] = sensors.FAIL_STUCK if type_ == STUCK else sensors.FAIL_OFF
        r[ROW["sens_fail"]] = channels
        self._remove_motor()

    def _remove_motor(self) -> None:
        """CA_FAILURE_MODE 1: the allocation without the first motor the failure detector reported."""
        _, mode, _, _ = self._derived.values()
        self._row[ROW.motor_removed] = self.detected[0] if int(mode) == 1 and self.detected else 0

    # --- after each step ----------------------------------------------------------------------------

    @property
    def timing(self) -> bool:
        """A timer of its own runs (a position fix off, the position not yet lost): what it will say is due at
        a time of its own, so the vehicle is not at rest (``Autopilot.at_rest``)."""
        return self._fix_lost_s is not None and not self.position_lost

    def update(self, time_s: float) -> list[Event]:
        """The failure detector and the position estimate after a step: PX4's reactions, and what to say."""
        if not (self.motors or self.sensors or self._events or self.position_lost or self._descent):
            return []   # nothing injected (every vehicle of a swarm runs this at each logic step)
        events, self._events = self._events, []
        v = self._vehicle
        for k in sorted(self.motors):
            if self.motors[k] in (OFF, WRONG) and k not in self.detected:
                self.detected.append(k)
                self._motor_failure(k, time_s, events)
        self._remove_motor()
        self._position(time_s, events)
        if self._descent is not None and (v.mode != modes.LAND or not v.armed):
            self._descent = None   # the pilot took over, or the descent ended
        return events

    def motor_detected(self, k: int, time_s: float) -> list[Event]:
        """Motor ``k`` found failed by the failure detector's ESC check (``motor_failure.EscCheck``: a SIM_MOT_FAIL
        motor, or an injected failure before the injection said so): PX4's reaction, as for an injected one."""
        events: list[Event] = []
        if k not in self.detected:
            self.detected.append(k)
            self._motor_failure(k, time_s, events)
            self._remove_motor()
        return events

    @property
    def removed(self) -> int:
        """The motor (1..4) the allocation does without (CA_FAILURE_MODE 1), 0 none."""
        return int(self._row[ROW.motor_removed])

    def motor_restored(self, k: int) -> None:
        """Motor ``k``, found failed by the ESC check, runs again (SIM_MOT_FAIL back to 0: the simulator's repair,
        as FAILURE_TYPE_OK is the injection's): no longer failed, back in the allocation."""
        if k in self.detected and k not in self.motors:
            self.detected.remove(k)
            self._remove_motor()

    def _motor_failure(self, k: int, time_s: float, events: list[Event]) -> None:
        _, mode, action, _ = self._derived.values()
        if int(mode) == 0:
            how = "the allocation keeps it (CA_FAILURE_MODE 0)"
        elif self.detected[0] == k:
            how = "the allocation does without it (CA_FAILURE_MODE 1)"
        else:
            how = f"the allocation keeps it (CA_FAILURE_MODE 1 removes motor {self.detected[0]}, the first)"
        events.append(Event(SEVERITY, f"Motor failure detected: motor {k}, {how}"))
        v = self._vehicle
        if not v.armed or v.landed:
            return
        action = int(action)
        if action == ACT_WARN:
            events.append(Event(mavlink.MAV_SEVERITY_WARNING, "Motor failure: warning only (COM_ACT_FAIL_ACT 0)"))
        elif action == ACT_TERMINATE:
            events.append(Event(SEVERITY, "Failsafe: motor failure: TERMINATE (motors off, COM_ACT_FAIL_ACT 4)"))
            geofence.act(geofence.TERMINATE, v, time_s)
        else:
            v.failsafes.engage(time_s, MOTOR_FAILURE, f"motor {k} failed", _ACT_LANDS[action], "COM_ACT_FAIL_ACT")

    def _position(self, time_s: float, events: list[Event]) -> None:
        """No position fix for NOAID_TIMEOUT_S: the position is lost; flying, Descend (PX4's mode fallback)."""
        fix_off = any(self.sensors.get(u) in (OFF, WRONG) for u in (GPS, VIO))
        if not fix_off:
            self._fix_lost_s = None
            if self.position_lost:
                self.position_lost = False
                events.append(Event(mavlink.MAV_SEVERITY_INFO, "Position fix regained: local position valid"))
            return
        if self._fix_lost_s is None:
            self._fix_lost_s = time_s
        if not self.position_lost and time_s - self._fix_lost_s >= NOAID_TIMEOUT_S:
            self.position_lost = True
            events.append(Event(SEVERITY, f"Local position lost: no position fix for {NOAID_TIMEOUT_S:g} s"))
        v = self._vehicle
        if self.position_lost and v.armed and not v.landed and self._descent is None:
            self._descent = PositionTarget(POS_MODE_ACCELERATION, (math.nan,) * 3, (0.0, 0.0, 0.0),
                                           (0.0, 0.0, DESCEND_ACC_M_S2), v.yaw_rad, 0.0, time_s)
            v.descend(time_s, self._descent)
            events.append(Event(SEVERITY, f"Failsafe: no local position: Descend at {DESCEND_ACC_M_S2:g} m/s^2 "
                                          f"(AUTO.LAND)"))

    # --- what SYS_STATUS shows ------------------------------------------------------------------------

    @property
    def unhealthy(self) -> int:
        """The MAV_SYS_STATUS_SENSOR_* bits of the failed units."""
        bits = 0
        for unit in self.sensors:
            bits |= HEALTH_BITS[unit]
        if self.detected or self.servos or any(s == STUCK for s in self.motors.values()):
            bits |= HEALTH_BITS[MOTOR]
        if self._vehicle.battery.force_empty:
            bits |= HEALTH_BITS[BATTERY]
        return bits
