"""Flying on after a motor fails: the failure detector's ESC check, then the attitude that lets three rotors fly.

What the vehicle knows, not the simulator's ground truth: a real flight controller learns of a failed motor
from its ESC telemetry (PX4 src/modules/commander/failure_detector/FailureDetector.cpp, updateMotorStatus). So
does this one. ``EscCheck`` is PX4's under-current check: a motor asked for more than FD_ACT_MOT_THR of its full
thrust whose ESC draws less than throttle x FD_ACT_MOT_C2T amperes for FD_ACT_MOT_TOUT ms has failed (latched
while armed, as PX4's mask). Its inputs are what the vehicle has: the throttle it asks of each motor (the
allocation, eq. 35, of the wrench its controller commands: on four rotors, PX4's actuator_motors, until a
failure is found, then without that motor), and the current each ESC reports (``esc_currents_a``: the
rotor's drag power k_m n^3 at the speed the ESC measures, over SIM_BAT_EFF, at the pack's voltage; a wrong
report, FAILURE_TYPE_WRONG, x 0.1 as PX4 SITL's FailureInjector::manipulateEscStatus). A motor stopped by
SIM_MOT_FAIL (the core stops it and, its own shortcut, allocates on the other three at once) or by
MAV_CMD_INJECT_FAILURE OFF draws nothing while it is still asked for thrust, and is found FD_ACT_MOT_TOUT
later; an injected OFF or WRONG is also reported by the failure injection itself at once
(``failures.Failures``), which counts as the same detection.

Then (``FlyOn``): with CA_MOTFAIL_TILT 1 the attitude target of every mode that flies level (HOLD, TAKEOFF,
LAND, MISSION, RTL, OFFBOARD positions without an attitude target) turns, at CA_MOTFAIL_RATE, to the attitude at
which the three rotors left share the load equally (``allocation.weight_sharing``): the wanted force is the
weight less the observer's disturbance force (OUT ``eso_force_ned_n``), the wanted moment cancels its disturbance
moment (``eso_moment_frd_nm``), so the attitude follows what the rotors must carry, not only the weight. The mode
goes on (the position loop is untouched: the vehicle is fully actuated). The reaction PX4 has, COM_ACT_FAIL_ACT
(2 Land, 4 Terminate, ...), acts on the same detection (``failures.Failures.motor_detected``); landing, the
tilted attitude is kept down to the ground, and the touchdown disarms at once: three rotors cannot hold
the body level on the ground (the loops press against it and saturate), and PX4's land detector would wait
COM_DISARM_LAND for low thrust that never comes. A target the client sends itself (SET_ATTITUDE_TARGET, the
sticks' POSCTL) is its own business and is left alone. Only while the allocation does without the motor
(SIM_MOT_FAIL, CA_FAILURE_MODE 1): with CA_FAILURE_MODE 0 it allocates on four and the attitude stays level.

Plain Python, simulation time; ``update`` runs after each step of the core, ``attitude`` when the vehicle makes
its SETPOINT row.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.allocation import weight_sharing
from tiltsitl.allocation.linear import pseudo_inverses
from tiltsitl.base.airframe import ROTORS, Airframe
from tiltsitl.base.layout import ATT_MODE_ATTITUDE, OUT
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.base.params import Derived
from tiltsitl.sitl.flight import battery
from tiltsitl.sitl.flight.setpoints import AttitudeTarget, PositionTarget
from tiltsitl.telemetry.messages import FAST_RATE_HZ
from tiltsitl.sitl.flight.vehicle import Event

# the goal is found again at most this often (s): the flight logic's period on serve (streams.LOGIC_PERIOD_S),
# however often ``update`` is called (a Bench calls it every 2 ms)
GOAL_PERIOD_S = 1.0 / FAST_RATE_HZ
WRONG_CURRENT_SCALE = 0.1   # PX4 FailureInjector::manipulateEscStatus: a wrong ESC report's current x 0.1
PARAMS = ("FD_ACT_EN", "FD_ACT_MOT_THR", "FD_ACT_MOT_C2T", "FD_ACT_MOT_TOUT", "CA_MOTFAIL_TILT", "CA_MOTFAIL_RATE",
          "SIM_BAT_EFF", "BAT1_N_CELLS", "BAT1_V_CHARGED", "SIM_MOT_FAIL")
_CMD_F, _CMD_M, _EST_Q = OUT["cmd_force_ned_n"], OUT["cmd_moment_frd_nm"], OUT["est_quat"]
_MOTORS, _ESO_F, _ESO_M = OUT["motor_rad_s"], OUT["eso_force_ned_n"], OUT["eso_moment_frd_nm"]


# --- what the ESCs and the allocation say: pure functions ---------------------------------------------

def motor_throttles(pinv: np.ndarray, out: np.ndarray, f_max_n: float) -> list[float]:
    """Each motor's share of its full thrust in the allocation ``pinv`` (eq. 35: A^+ on four rotors, or
    without a failed one) of the wrench the controller commands in an OUT row: |N_k| / f_max with
    N = A^+ [R^T F_d; M_d] (R the attitude it saw). Plain floats for the rotation: it runs for every vehicle
    at every logic step."""
    qw, qx, qy, qz = out[_EST_Q].tolist()
    fx, fy, fz = out[_CMD_F].tolist()
    # R^T f = f + 2 w (f x u) + 2 u x (u x f) with u = (x, y, z): the conjugate's Euler-Rodrigues formula
    tx, ty, tz = 2.0 * (qz * fy - qy * fz), 2.0 * (qx * fz - qz * fx), 2.0 * (qy * fx - qx * fy)
    wrench = [fx + qw * tx - (qy * tz - qz * ty), fy + qw * ty - (qz * tx - qx * tz),
              fz + qw * tz - (qx * ty - qy * tx), *out[_CMD_M].tolist()]
    N = (pinv @ np.array(wrench)).tolist()
    return [math.hypot(N[2 * k], N[2 * k + 1]) / f_max_n for k in range(ROTORS)]


def esc_currents_a(motor_rad_s, kf_n_s2: float, cd_m: float, efficiency: float, voltage_v: float,
                   wrong=()) -> list[float]:
    """The current each ESC reports (A): its rotor's drag power k_m |n|^3 (k_m = c_d k_f, the battery's model,
    ``battery.rotor_power_w``) over the motor and ESC efficiency, at the pack voltage; motors in ``wrong``
    (1..4) report WRONG_CURRENT_SCALE of it."""
    k = cd_m * kf_n_s2 / (efficiency * voltage_v)
    current = [k * abs(n) ** 3 for n in np.asarray(motor_rad_s, dtype=float).tolist()]
    for m in wrong:
        current[m - 1] *= WRONG_CURRENT_SCALE
    return current


def turn_towards(q_from, q_to, max_angle_rad: float) -> tuple[float, float, float, float]:
    """The attitude ``max_angle_rad`` from ``q_from`` along the shortest turn to ``q_to`` (``q_to`` itself when
    nearer): a rate-limited step of the attitude target (spherical interpolation)."""
    a, b = np.asarray(q_from, dtype=float), np.asarray(q_to, dtype=float)
    if a @ b < 0.0:
        b = -b
    half = math.acos(min(1.0, float(a @ b)))
    if 2.0 * half <= max_angle_rad or half < 1e-12:
        return tuple(float(c) for c in b)
    s = max_angle_rad / (2.0 * half)
    q = (math.sin((1.0 - s) * half) * a + math.sin(s * half) * b) / math.sin(half)
    return tuple(float(c) for c in q / np.linalg.norm(q))


class EscCheck:
    """PX4's under-current check (FailureDetector::updateMotorStatus) over four ESCs: ``update`` takes the
    throttles and the reported currents of one instant and returns the motors (1..4) found failed now."""

    def __init__(self):
        self._low_since: list[float | None] = [None] * ROTORS
        self.failed: list[int] = []

    def reset(self) -> None:
        """Disarmed: PX4 clears the under-current timers and mask."""
        self._low_since = [None] * ROTORS
        self.failed = []

    def restart(self) -> None:
        """The allocation changed (a motor left out): the timers start again, the motors found stay found."""
        self._low_since = [None] * ROTORS

    def update(self, time_s: float, throttle, current_a, throttle_min: float, amps_per_throttle: float,
               timeout_s: float) -> list[int]:
        found = []
        for k in range(ROTORS):
            low = throttle[k] > throttle_min and current_a[k] < throttle[k] * amps_per_throttle
            if not low:
                self._low_since[k] = None
                continue
            if self._low_since[k] is None:
                self._low_since[k] = time_s
            if time_s - self._low_since[k] > timeout_s and k + 1 not in self.failed:
                self.failed.append(k + 1)   # never cleared while armed: the stopped motor is asked for nothing
                found.append(k + 1)
        return found


class FlyOn:
    """One vehicle's motor-failure watch and weight-sharing attitude. ``params``: its parameter store;
    ``airframe``: the rotors' geometry and coefficients; ``vehicle``: its ``vehicle.Vehicle`` (armed, landed,
    battery)."""

    def __init__(self, params, airframe: Airframe, vehicle):
        self._params, self._af, self._vehicle = params, airframe, vehicle
        self._derived = Derived(params, PARAMS)
        self._pinv = pseudo_inverses(airframe)   # A^+ on four rotors, and without each (the throttles asked)
        self._row_norms = [[(float(np.linalg.norm(P[2 * k: 2 * k + 2, :3], 2)),
                             float(np.linalg.norm(P[2 * k: 2 * k + 2, 3:], 2))) for k in range(ROTORS)]
                           for P in self._pinv]
        self._f_max_n = airframe.kf_n_s2 * airframe.motor_max_rad_s ** 2
        self.esc = EscCheck()
        self.failed = 0                  # the motor flown without, 1..4 (the first detected), 0 none
        self._inv: np.ndarray | None = None
        self._tilt: tuple[float, float] | None = None   # (roll, pitch) of the equal share last found
        self._goal: tuple | None = None   # (body direction, world force) of the weight-sharing attitude
        self._quat: tuple | None = None   # the attitude target in force (turning towards the goal)
        self._time_s: float | None = None
        self._goal_s: float | None = None   # when the goal was found
        self._airborne = False              # in the air with a motor out (a touchdown then disarms)
        self._sim_fail = 0                  # SIM_MOT_FAIL as last seen (its return to 0 repairs the motor)

    # --- after each step of the core -------------------------------------------------------------------

    def update(self, time_s: float, out: np.ndarray, failures) -> list[Event]:
        """Detection (the ESC check and the failure injection's ``failures.detected``), then the goal attitude
        from the observer's estimates in the OUT row. Returns what to say."""
        v = self._vehicle
        fd_on, thr_min, c2t, tout_ms, tilt_on, _, eff, cells, v_full, sim_fail = self._derived.values()
        if self._sim_fail and int(sim_fail) != self._sim_fail:   # the simulator repaired the motor it stopped
            failures.motor_restored(self._sim_fail)
        self._sim_fail = int(sim_fail)
        if self.failed and self.failed not in failures.detected:   # restored (FAILURE_TYPE_OK, the repair above)
            self._clear()
        if not v.armed:
            if self.failed or self.esc.failed:
                self._clear()
            return []
        events: list[Event] = []
        if fd_on and not v.landed:
            volts = v.battery.state.voltage_v or battery.open_circuit_v(1.0, int(cells), v_full, v_full)
            wrong = [k for k, s in failures.motors.items() if s == mavlink.FAILURE_TYPE_WRONG]
            current = esc_currents_a(out[_MOTORS], self._af.kf_n_s2, self._af.cd_m, eff, volts, wrong)
            # the allocation in force as the vehicle knows it: without the motor CA_FAILURE_MODE removed, or
            # without the one it found (SIM_MOT_FAIL's core does without it from the start), else on four
            alloc = failures.removed or (self.failed if int(sim_fail) == self.failed else 0)
            found = []
            if self._suspect(alloc, out, current, c2t):
                throttle = motor_throttles(self._pinv[alloc], out, self._f_max_n)
                found = [k for k in self.esc.update(time_s, throttle, current, thr_min, c2t, tout_ms * 1e-3)
                         if k not in failures.detected]
            else:
                self.esc.restart()   # no motor draws too little for any throttle the wrench can ask of it
            if found:   # the one drawing the least for its throttle: on three rotors, the one opposite the
                # failed motor is asked for little and may lag its four-rotor throttle for as long
                k = min(found, key=lambda j: current[j - 1] / throttle[j - 1])
                events += failures.motor_detected(k, time_s)
                self.esc.restart()   # the allocation now does without it: the throttles change
        if not self.failed and failures.detected:
            self.failed = failures.detected[0]
            self._inv, self._tilt = weight_sharing.inverse_map(self._af, self.failed), None
            if tilt_on and self.failed in (failures.removed, int(sim_fail)):
                r, p = weight_sharing.sharing_tilt(self._af, self.failed)
                events.append(Event(mavlink.MAV_SEVERITY_CRITICAL,
                                    f"Flying on 3 rotors without motor {self.failed}: tilting to roll "
                                    f"{math.degrees(r):.1f}, pitch {math.degrees(p):.1f} deg (CA_MOTFAIL_TILT)"))
        if self.failed and v.landed and self._airborne:
            self._airborne = False   # touched down on three rotors: they cannot sit it level (module docstring)
            v.disarm(time_s, force=True)
            events.append(Event(mavlink.MAV_SEVERITY_INFO, f"Touchdown on 3 rotors (motor {self.failed} out): "
                                                           f"disarmed"))
            return events
        self._airborne = bool(self.failed) and not v.landed
        # the weight-sharing attitude is that of three rotors: only while the allocation does without the motor
        # (CA_FAILURE_MODE 0 keeps allocating on four, the observer carrying the loss: level is better there)
        if self.failed and self.failed not in (failures.removed, int(sim_fail)):
            self._goal = None
        elif self.failed and tilt_on and (self._goal_s is None or time_s - self._goal_s >= GOAL_PERIOD_S - 1e-9):
            self._goal, self._goal_s = self._sharing(out), time_s
        return events

    @property
    def quiet(self) -> bool:
        """Nothing for ``update`` to find or turn: no motor stopped by the simulator (SIM_MOT_FAIL 0) or flown
        without, no ESC under-current timer running. A swarm's array pass (``fleet_logic``) may skip the
        vehicle's logic only then."""
        return (not self.failed and not self.esc.failed and self._sim_fail == 0
                and int(self._params.get("SIM_MOT_FAIL")) == 0 and all(s is None for s in self.esc._low_since))

    def _suspect(self, alloc: int, out: np.ndarray, current, c2t: float) -> bool:
        """Some motor might draw less than its throttle x FD_ACT_MOT_C2T: its current below c2t times the
        most the commanded wrench can ask of it, (||P_k^F|| |F_d| + ||P_k^M|| |M_d|) / f_max with P_k its two
        rows of A^+ (2-norms of their force and moment columns): a few float operations instead of the
        allocation, which the check runs for every vehicle at every logic step."""
        f = math.sqrt(sum(v * v for v in out[_CMD_F].tolist()))
        m = math.sqrt(sum(v * v for v in out[_CMD_M].tolist()))
        c = c2t / self._f_max_n
        return any(current[k] < c * (nf * f + nm * m) for k, (nf, nm) in enumerate(self._row_norms[alloc]))

    def _clear(self) -> None:
        """No motor flown without (disarmed, or the failed motor repaired): level again, the ESC check afresh."""
        self.esc.reset()
        self.failed, self._quat, self._time_s, self._goal, self._goal_s = 0, None, None, None, None

    def _sharing(self, out: np.ndarray):
        """(body direction, world force) of the weight-sharing attitude for the wrench the rotors must make now:
        the weight less the observed disturbance force, the observed moment cancelled; the equal share solved
        from the last one found (a continuation: the nearest to level at the failure)."""
        weight = self._af.mass_kg * self._af.gravity_m_s2
        force_ned = np.array([0.0, 0.0, -weight]) - out[_ESO_F]
        moment_frd = -out[_ESO_M]
        size = float(np.linalg.norm(force_ned))
        start = self._tilt or weight_sharing.sharing_tilt(self._af, self.failed)
        tilt = weight_sharing.equal_share(self._inv, size, moment_frd, start) if size > 0.0 else None
        self._tilt = tilt or start
        return weight_sharing.direction_of(*self._tilt), force_ned

    # --- when the vehicle makes its SETPOINT row -----------------------------------------------------------

    @property
    def active(self) -> bool:
        """A motor is out and the attitude flies on it (CA_MOTFAIL_TILT 1), armed."""
        v = self._vehicle
        if self._goal is None or not v.armed or v.landed:   # down, the ground holds it level
            self._quat = None
            return False
        return int(self._derived.values()[4]) == 1   # CA_MOTFAIL_TILT

    def attitude(self, position: PositionTarget, time_s: float) -> AttitudeTarget:
        """The attitude target in place of level at the position target's heading: turned by at most
        CA_MOTFAIL_RATE since the last call towards the weight-sharing attitude with that heading."""
        direction, force_ned = self._goal
        goal = weight_sharing.sharing_attitude(direction, force_ned, position.yaw_at(time_s))
        if self._quat is None:   # from the attitude the vehicle flies now (level, at its heading)
            self._quat = quat_from_euler(0.0, 0.0, position.yaw_at(time_s))
            self._time_s = time_s
        rate = math.radians(self._derived.values()[5])
        self._quat = turn_towards(self._quat, goal, rate * max(time_s - self._time_s, 0.0))
        self._time_s = time_s
        return AttitudeTarget(ATT_MODE_ATTITUDE, self._quat, (0.0, 0.0, position.yaw_rate_rad_s), time_s)
