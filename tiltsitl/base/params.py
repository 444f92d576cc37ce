"""The parameter registry: every tunable number of the controller and of the simulated world.

One table serves the PARAM protocol (``tiltsitl serve``), mission files (``[params]``), and
sweeps (``--vary NAME=...``), so a name means the same thing everywhere. Names follow PX4
and ArduPilot habits (at most 16 characters, ``SIM_`` for the simulated world). Values are
floats on the wire; ``scale`` converts the user's unit (degrees, say) into the SI value the
core uses. Defaults are the paper's (Tables 1 and 2) unless noted.

A parameter with ``column`` set lives in the per-vehicle parameter row that the compiled
core reads (see ``ROW``, which ends with the runtime columns: armed, disturbance clock); the others
belong to the imperative shell (the SITL's failsafes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tiltsitl.base.layout import layout


class ParamError(ValueError):
    """An unknown parameter name or a value outside its range."""


@dataclass(frozen=True)
class Param:
    name: str
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str
    integer: bool = False
    scale: float = 1.0          # internal SI value = user value * scale
    in_row: bool = True         # lives in the core's parameter row
    unset: bool = False         # UNSET (-1) is allowed besides the range: "the preset's value" (SIM_SENS_PRESET)
    slot: int = -1              # a user controller's parameter: its place in the row's ctl_param block

    def check(self, value: float) -> float:
        """Return ``value`` as float, or raise ParamError saying what was expected."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{self.name}: expected a number, got {value!r}") from None
        if not math.isfinite(v):
            raise ParamError(f"{self.name}: value must be finite, got {v}")
        if self.unset and v == UNSET:
            return v
        if not (self.minimum <= v <= self.maximum):
            preset = f" (or {UNSET:g}: the SIM_SENS_PRESET value)" if self.unset else ""
            raise ParamError(
                f"{self.name}: {v:g} is out of range [{self.minimum:g}, {self.maximum:g}] {self.unit}".rstrip() + preset
            )
        if self.integer and v != round(v):
            raise ParamError(f"{self.name}: expected a whole number, got {v:g}")
        return v


def _axes(prefix: str, default: float, lo: float, hi: float, unit: str, what: str) -> list[Param]:
    return [Param(f"{prefix}_{a}", default, lo, hi, unit, f"{what}, {a.lower()} axis") for a in "XYZ"]


def _sensor(name: str, maximum: float, unit: str, description: str, scale: float = 1.0) -> Param:
    """A sensor or estimator value: by default (UNSET) the SIM_SENS_PRESET's, else at least 0."""
    return Param(name, UNSET, 0.0, maximum, unit, description + " (-1: the preset's)", scale=scale, unset=True)


UNSET = -1.0  # a sensor parameter left to SIM_SENS_PRESET
# Disturbance profiles of SIM_DIST_TYPE
DIST_NONE, DIST_PAPER, DIST_CONSTANT, DIST_GUST = 0, 1, 2, 3
CTL_ESO_PD, CTL_PID = 0, 1
ALLOC_LINEAR, ALLOC_CONSTRAINED = 0, 1

# A list, not a tuple: a user controller's parameters are appended to it when its file is loaded (``register``).
PARAMS: list[Param] = list(
    _axes("POS_K", 2.0, 0.0, 50.0, "1/s", "position loop gain k (eq. 15)")
    + [Param("ATT_K_Q", 3.8, 0.0, 50.0, "rad/s", "attitude loop gain k_q (eq. 23)")]
    + _axes("VEL_KP", 8.0, 0.0, 500.0, "1/s", "velocity loop proportional gain K_v,p (eq. 16)")
    + _axes("VEL_KD", 0.8, 0.0, 50.0, "", "velocity loop derivative gain K_v,d (eq. 16)")
    + _axes("RATE_KP", 8.0, 0.0, 500.0, "1/s", "rate loop proportional gain K_w,p (eq. 24)")
    + _axes("RATE_KD", 0.8, 0.0, 50.0, "", "rate loop derivative gain K_w,d (eq. 24)")
    + [
        Param("ESO_F_B1", 300.0, 0.0, 1e5, "1/s", "force observer gain beta_xi,1 (eq. 19, Table 1)"),
        Param("ESO_F_B2", 30000.0, 0.0, 1e9, "1/s^2", "force observer gain beta_xi,2 (eq. 19, Table 1)"),
        Param("ESO_M_B1", 300.0, 0.0, 1e5, "1/s", "moment observer gain beta_zeta,1 (eq. 27, Table 1)"),
        Param("ESO_M_B2", 30000.0, 0.0, 1e9, "1/s^2", "moment observer gain beta_zeta,2 (eq. 27, Table 1)"),
        # The paper gives no PID gains. These keep the PID's undisturbed z step clean (2.6 % overshoot, attitude
        # settled to 0.003 deg); a rate-loop integral much weaker than 20 lets case c's moments tumble the vehicle.
        Param("PID_VEL_KI", 2.0, 0.0, 500.0, "1/s", "baseline PID: integral gain of the velocity loop"),
        Param("PID_RATE_KI", 20.0, 0.0, 500.0, "1/s", "baseline PID: integral gain of the rate loop"),
        Param("CTL_TYPE", CTL_ESO_PD, 0, 1, "", "controller: 0 ESO-PD (the paper), 1 baseline cascade PID", True),
        Param("CTL_FF_VEL", 0, 0, 1, "", "1: feed the reference velocity forward into v_d (off in the paper)", True),
        Param("CTL_FF_RATE", 0, 0, 1, "", "1: feed the reference body rate forward into omega_d (off in the paper)", True),
        Param("CTL_RATE_HZ", 1000.0, 20.0, 20000.0, "Hz", "controller and observer rate"),
        Param("SIM_PHYS_MULT", 1, 1, 50, "", "RK4 physics steps per control step", True),
        Param("SIM_MASS_SCALE", 1.0, 0.2, 5.0, "", "true mass / the controller's nominal mass"),
        Param("SIM_J_SCALE", 1.0, 0.1, 10.0, "", "true inertia / the controller's nominal inertia (case d)"),
        Param("SIM_DIST_TYPE", DIST_NONE, 0, 3, "",
              "disturbance: 0 none, 1 paper case c (eqs. 55-56), 2 constant SIM_DIST_F*/M*, 3 1-cos gusts", True),
        Param("SIM_DIST_SCALE", 1.0, 0.0, 100.0, "", "multiplies the whole disturbance"),
        Param("SIM_DIST_FX", 0.0, -1e3, 1e3, "N", "constant disturbance force, north (world)"),
        Param("SIM_DIST_FY", 0.0, -1e3, 1e3, "N", "constant disturbance force, east (world)"),
        Param("SIM_DIST_FZ", 0.0, -1e3, 1e3, "N", "constant disturbance force, down (world)"),
        Param("SIM_DIST_MX", 0.0, -1e2, 1e2, "N m", "constant disturbance moment, body x"),
        Param("SIM_DIST_MY", 0.0, -1e2, 1e2, "N m", "constant disturbance moment, body y"),
        Param("SIM_DIST_MZ", 0.0, -1e2, 1e2, "N m", "constant disturbance moment, body z"),
        Param("SIM_GUST_AMP", 0.0, 0.0, 1e3, "N", "gust peak force (SIM_DIST_TYPE 3)"),
        Param("SIM_GUST_PER", 10.0, 0.1, 1e4, "s", "time from one gust start to the next"),
        Param("SIM_GUST_LEN", 2.0, 0.01, 1e3, "s", "duration of one 1-cos gust"),
        Param("SIM_GUST_DIR", 0.0, -360.0, 360.0, "deg", "direction the gust blows towards, from north",
              scale=math.pi / 180.0),
        Param("SIM_MOT_TC", 0.0, 0.0, 1.0, "s", "motor first-order time constant (0: ideal)"),
        Param("SIM_SRV_TC", 0.0, 0.0, 1.0, "s", "tilt servo first-order time constant (0: ideal)"),
        Param("SIM_MOT_FAIL", 0, 0, 4, "", "failed motor 1..4 (0: none); allocation re-solves without it", True),
        # The allocation's parameters come last of the core's: adding them moved no other column of the row
        # (numba's cache does not see a column move in another module's compiled code).
        # 1 by default: where the pseudo-inverse's answer fits the limits, 1 is that answer bit for bit (the core
        # solves the cone program on a saturated step only), so only a saturating run differs, and there 0 flips
        # the vehicle (case c at 600 rad/s: 3.08 m, 179 deg with 0; 1.5 mm, 0.65 deg with 1; docs/control.md)
        Param("CTL_ALLOC", ALLOC_CONSTRAINED, 0, 1, "", "allocation: 0 pseudo-inverse with per-rotor clipping (the "
              "paper, eq. 35), 1 rotor limits as constraints, moment before force (allocation/constrained.py)", True),
        # Attitude before position: a moment error weighs CTL_ALLOC_WM / CTL_ALLOC_WF times a force error (in
        # N per N m); 100 keeps the moment error of a saturated step under 1 % of the moment asked for.
        Param("CTL_ALLOC_WF", 1.0, 1e-3, 1e3, "1/N", "constrained allocation: weight of the body-force error"),
        Param("CTL_ALLOC_WM", 100.0, 1e-3, 1e4, "1/(N m)", "constrained allocation: weight of the moment error"),
        # Actuators and sensors beyond the paper, each off by default (docs/sensors.md). Appended after the allocation's
        # so that no earlier column of the row moves.
        Param("SIM_SRV_RATE", 0.0, 0.0, 1e5, "deg/s", "tilt servo slew-rate limit on top of SIM_SRV_TC (0: none)",
              scale=math.pi / 180.0),
        Param("SIM_SENS_PRESET", 0, 0, 2, "", "sensors and state estimator: 0 none (the controllers see the truth), "
              "1 motion capture, 2 GNSS (plant/sensors.py)", True),
        Param("SIM_SENS_SEED", 0, 0, 2**31 - 1, "", "seed of the sensor noise (with the vehicle's index and the "
              "step)", True),
        _sensor("SIM_GYR_ND", 10.0, "deg/s/sqrt(Hz)", "gyroscope white-noise density", math.pi / 180.0),
        _sensor("SIM_GYR_BIAS", 100.0, "deg/s", "gyroscope turn-on bias, standard deviation per axis",
                math.pi / 180.0),
        _sensor("SIM_ACC_ND", 10.0, "m/s^2/sqrt(Hz)", "accelerometer white-noise density"),
        _sensor("SIM_ACC_BIAS", 10.0, "m/s^2", "accelerometer turn-on bias, standard deviation per axis"),
        _sensor("SIM_POS_ND", 10.0, "m/sqrt(Hz)", "external position measurement white-noise density"),
        _sensor("SIM_ATT_ND", 10.0, "deg/sqrt(Hz)", "external attitude measurement white-noise density",
                math.pi / 180.0),
        _sensor("SIM_POS_DELAY", 0.5, "s", "delay of the external position and attitude measurement"),
        _sensor("EST_POS_W", 1e4, "rad/s", "estimator: crossover of the position filter (damping 0.707)"),
        _sensor("EST_ATT_W", 1e4, "rad/s", "estimator: crossover of the attitude filter"),
        # one knob for the observers' bandwidth (the noise tables sweep it): the ESOs' characteristic roots scale
        # with it, so beta_1 scales as s and beta_2 as s^2 (eqs. 19, 27)
        Param("ESO_BW_SCALE", 1.0, 0.01, 10.0, "", "scales both observers' bandwidth: beta_1 by s, beta_2 by s^2"),
        Param("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "offboard setpoint loss timeout before failsafe HOLD",
              in_row=False),
        # failsafes after PX4's (sitl/flight/failsafes.py): HOLD for COM_FAIL_ACT_T, then the action
        Param("COM_OBL_RC_ACT", 4, 3, 5, "", "offboard loss action after the hold: 3 Return (AUTO.RTL), 4 Land, "
              "5 Hold", True, in_row=False),
        Param("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "s", "failsafe HOLD before the action (0: act at once)", in_row=False),
        Param("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "s", "GCS heartbeat loss timeout (wall-clock seconds of the link)",
              in_row=False),
        Param("NAV_DLL_ACT", 0, 0, 3, "", "GCS link loss action: 0 none (PX4's default), 1 Hold, 2 Return (AUTO.RTL), 3 Land",
              True, in_row=False),
        # --- the SITL shell (tiltsitl serve); PX4's names where PX4 has the parameter ---
        Param("MAV_SYS_ID", 1, 1, 254, "", "MAVLink system id of the vehicle", True, in_row=False),
        Param("MIS_TAKEOFF_ALT", 2.5, 0.1, 100.0, "m", "takeoff altitude above home (AUTO.TAKEOFF)", in_row=False),
        Param("MPC_TKO_SPEED", 1.5, 0.1, 10.0, "m/s", "climb rate of AUTO.TAKEOFF", in_row=False),
        Param("MPC_LAND_SPEED", 0.7, 0.1, 10.0, "m/s", "descent rate of AUTO.LAND", in_row=False),
        # missions and the navigator (sitl/flight/navigator.py), PX4's names and meanings; MPC_XY_CRUISE and
        # MPC_XY_VEL_MAX PX4's defaults (src/modules/mc_pos_control/multicopter_autonomous_params.c, 5 m/s;
        # multicopter_position_control_limits_params.c, 12 m/s)
        Param("MPC_XY_CRUISE", 5.0, 0.1, 20.0, "m/s", "horizontal cruise speed of missions, go-to and RTL",
              in_row=False),
        Param("MPC_XY_VEL_MAX", 12.0, 0.1, 20.0, "m/s", "highest horizontal speed a mission may ask for",
              in_row=False),
        # PX4's defaults too (multicopter_autonomous_params.c: 3 m/s, 1.5 m/s, 3 m/s^2)
        Param("MPC_Z_V_AUTO_UP", 3.0, 0.1, 10.0, "m/s", "climb speed of missions and RTL", in_row=False),
        Param("MPC_Z_V_AUTO_DN", 1.5, 0.1, 10.0, "m/s", "descent speed of missions and RTL", in_row=False),
        Param("MPC_ACC_HOR", 3.0, 0.1, 20.0, "m/s^2", "acceleration limit of mission paths", in_row=False),
        Param("MPC_JERK_AUTO", 4.0, 0.1, 100.0, "m/s^3", "jerk limit of mission paths", in_row=False),
        Param("MPC_XY_TRAJ_P", 0.5, 0.1, 1.0, "", "share of MPC_ACC_HOR a pass-through waypoint's corner may take "
              "(its speed: sqrt(MPC_XY_TRAJ_P MPC_ACC_HOR NAV_ACC_RAD tan(alpha / 2)))", in_row=False),
        Param("NAV_ACC_RAD", 0.5, 0.05, 100.0, "m", "waypoint acceptance radius (an item's param2 overrides it)",
              in_row=False),
        # PX4's (navigator/mission_params.c)
        Param("MIS_YAW_ERR", 12.0, 0.5, 90.0, "deg", "heading error within which a yaw goal counts as reached",
              in_row=False),
        Param("MIS_TILT_MAX", 30.0, 0.0, 80.0, "deg", "body tilt limit of ROI pointing and attitude-hold items "
              "(the vehicle is fully actuated: tilting the body does not move it)", in_row=False),
        # PX4's 60 m (src/modules/navigator/rtl_params.c); the geofence is off by default as in PX4
        Param("RTL_RETURN_ALT", 60.0, 0.0, 1000.0, "m", "RTL climbs to this height above home before returning",
              in_row=False),
        Param("RTL_MIN_DIST", 5.0, 0.0, 1000.0, "m", "RTL within this distance of home returns at the current "
              "height", in_row=False),
        # PX4's (mc_pos_control/multicopter_position_control_params.c: 10 m/s, 150 deg/s)
        Param("MPC_VEL_MANUAL", 10.0, 0.1, 20.0, "m/s", "POSCTL: horizontal speed at full stick", in_row=False),
        Param("MPC_MAN_Y_MAX", 150.0, 1.0, 400.0, "deg/s", "POSCTL: yaw rate at full stick", in_row=False),
        Param("MPC_HOLD_DZ", 0.1, 0.0, 0.5, "", "POSCTL: stick deadzone (share of full deflection)", in_row=False),
        Param("COM_RC_LOSS_T", 0.5, 0.1, 35.0, "s", "POSCTL: MANUAL_CONTROL older than this counts as centred "
              "sticks (the vehicle holds)", in_row=False),
        Param("LNDMC_Z_VEL_MAX", 0.25, 0.01, 5.0, "m/s", "land detector: vertical speed below this", in_row=False),
        Param("LNDMC_XY_VEL_MAX", 1.5, 0.01, 10.0, "m/s", "land detector: horizontal speed below this", in_row=False),
        Param("LNDMC_THR_FRAC", 0.7, 0.05, 1.0, "", "land detector: upward force asked for below this share of the "
              "weight", in_row=False),
        Param("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s", "land detector: how long maybe landed lasts before landed",
              in_row=False),
        Param("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "disarm this long after the land detector says landed, "
              "in every mode (AUTO.LAND, MISSION, RTL, OFFBOARD, POSCTL...); 0 or less: never (PX4)",
              in_row=False),
        Param("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "s", "disarm when armed on the ground this long without "
              "taking off (-1: never)", in_row=False),
        # geofence around home (sitl/geofence.py), PX4's names, meanings and defaults (src/modules/navigator/
        # geofence_params.c: GF_ACTION 2 Hold, both limits 0: off)
        Param("GF_ACTION", 2, 0, 5, "", "geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return "
              "(AUTO.RTL), 4 Terminate (motors off), 5 Land; 0 also accepts setpoints beyond the fence", True,
              in_row=False),
        Param("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "geofence: horizontal distance from home (0: none)",
              in_row=False),
        Param("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "geofence: height above home (0: none)", in_row=False),
        # the shared world of a swarm (tiltsitl serve --count N, sitl/world.py): a vehicle is a sphere of this
        # radius; two touch when their centres are closer than the sum of their radii
        Param("SIM_COL_RADIUS", 0.5, 0.0, 100.0, "m", "swarm: radius of the vehicle's collision sphere (0: none)",
              in_row=False),
        Param("SIM_COL_ACTION", 0, 0, 1, "", "swarm: on a collision 0 report it and fly on, 1 stop (motors off)",
              True, in_row=False),
        Param("SIM_ADSB_RATE", 1.0, 0.0, 50.0, "Hz", "swarm: ADSB_VEHICLE of every other vehicle on this "
              "vehicle's offboard and listening links (0: none)", in_row=False),
        # home point, the origin of local NED (default PX4 SITL's, as geodesy.Home); float32 on the wire
        Param("SIM_HOME_LAT", 47.397742, -90.0, 90.0, "deg", "home latitude (WGS-84)", in_row=False),
        Param("SIM_HOME_LON", 8.545594, -180.0, 180.0, "deg", "home longitude (WGS-84)", in_row=False),
        Param("SIM_HOME_ALT", 488.0, -500.0, 9000.0, "m", "home altitude above mean sea level", in_row=False),
        # --- PX4 parameters of the parameter protocol and QGroundControl (RTL_TYPE, CAL_*, SENS_*, SYS_*...) ---
        #
        # PX4's INT32 parameters are integer=True (INT32 on the wire). Defaults, ranges and units are PX4's
        # (src/modules/navigator/rtl_params.c, commander/commander_params.c, mc_pos_control/
        # multicopter_position_control_params.c, sensors/sensor_params*.c and module.yaml,
        # lib/systemlib/system_params.c); the calibration values are those PX4 SITL starts with
        # (ROMFS/px4fmu_common/init.d-posix/rcS: a calibrated vehicle to QGroundControl).
        Param("RTL_TYPE", 0, 0, 0, "", "return type: 0 home via the direct path (PX4's default; PX4's 1-3, mission "
              "landing and rally points, are not modelled here)", True, in_row=False),
        Param("COM_RCL_EXCEPT", 0, 0, 31, "", "modes in which manual control loss is ignored (bits: 0 Mission, "
              "1 Auto modes, 2 Offboard, 3 External, 4 Altitude cruise); this vehicle has no manual control loss "
              "failsafe (COM_RC_LOSS_T only centres the sticks), so every mode behaves as excepted", True,
              in_row=False),
        # PX4's horizontal position gain (PX4 default 0.95, 0..2): here the paper's position loop gain k, so
        # it reads POS_K_X and sets POS_K_X and POS_K_Y (``ALIASES``); its default is theirs (2.0)
        Param("MPC_XY_P", 2.0, 0.0, 2.0, "1/s", "horizontal position gain: POS_K_X and POS_K_Y (eq. 15)",
              in_row=False),
        Param("SENS_BAR_AUTOCAL", 1, 0, 1, "", "barometer auto calibration to the GNSS height (PX4 boolean); the "
              "sensor model here has no barometer bias to calibrate, so no height step follows either value",
              True, in_row=False),
        Param("SYS_PARAM_VER", 1, 0, 2**31 - 1, "", "parameter version (PX4: the compatibility set of the "
              "parameters; ground stations show it)", True, in_row=False),
        # QGroundControl's airframe setup is complete when SYS_AUTOSTART is non-zero (src/AutoPilotPlugins/PX4/
        # AirframeComponent.cc); PX4 has no airframe number for this tilt-rotor: 4001, PX4 SITL's generic
        # quadcopter (gz_x500), stands for "set up"
        Param("SYS_AUTOSTART", 4001, 0, 9999999, "", "airframe number (QGroundControl's airframe setup); "
              "4001 PX4 SITL's generic quadcopter, this simulator's vehicle being none of PX4's", True,
              in_row=False),
        # device ids of the simulated sensors as PX4 SITL reports them; QGroundControl's sensor setup is
        # complete when CAL_GYRO0_ID, CAL_ACC0_ID and CAL_MAG0_ID are non-zero (SensorsComponent.cc)
        Param("CAL_ACC0_ID", 1310988, -2**31, 2**31 - 1, "", "accelerometer 0 device id (1310988: "
              "DRV_IMU_DEVTYPE_SIM, bus 1, address 1, simulation)", True, in_row=False),
        Param("CAL_GYRO0_ID", 1310988, -2**31, 2**31 - 1, "", "gyroscope 0 device id (1310988: "
              "DRV_IMU_DEVTYPE_SIM, bus 1, address 1, simulation)", True, in_row=False),
        *(Param(f"CAL_MAG{i}_ID", mag_id, -2**31, 2**31 - 1, "", f"magnetometer {i} device id"
                + (f" ({mag_id}: DRV_MAG_DEVTYPE_MAGSIM, bus {i + 3}, simulation)" if mag_id else " (0: none)"),
                True, in_row=False) for i, mag_id in enumerate((197388, 197644, 0, 0))),
        *(Param(f"CAL_MAG{i}_ROT", -1, -1, 40, "", f"magnetometer {i} rotation (-1: internal, the board's)",
                True, in_row=False) for i in range(4)),
        Param("SENS_BOARD_ROT", 0, -1, 40, "", "board rotation (0: none; PX4's table of rotations)", True,
              in_row=False),
        # PX4 SITL's 1e-6 deg (not 0) tells QGroundControl the level horizon was calibrated
        Param("SENS_BOARD_X_OFF", 1e-6, -180.0, 180.0, "deg", "board roll offset (the simulated sensors are "
              "aligned with the body: no rotation follows)", in_row=False),
        Param("SENS_BOARD_Y_OFF", 0.0, -180.0, 180.0, "deg", "board pitch offset (as SENS_BOARD_X_OFF)",
              in_row=False),
        Param("SENS_BOARD_Z_OFF", 0.0, -180.0, 180.0, "deg", "board yaw offset (as SENS_BOARD_X_OFF)",
              in_row=False),
        Param("SENS_DPRES_OFF", 0.001, -1e5, 1e5, "Pa", "differential pressure (airspeed) sensor offset; PX4 "
              "SITL's 0.001: calibrated (a multicopter without an airspeed sensor)", in_row=False),
        # --- battery (sitl/flight/battery.py): BAT_*, SIM_BAT_*, COM_LOW_BAT_ACT ---
        #
        # PX4 src/modules/simulation/battery_simulator/battery_simulator_params.c: SIM_BAT_ENABLE 1,
        # SIM_BAT_DRAIN 60 s (1..86400), SIM_BAT_MIN_PCT 50 % (0..100). Here SIM_BAT_DRAIN 0 (below PX4's range)
        # selects the power model and is the default; any value above 0 is PX4's timed drain.
        Param("SIM_BAT_ENABLE", 1, 0, 1, "", "simulated battery: 1 on, 0 off (no battery: SYS_STATUS and "
              "BATTERY_STATUS say unknown)", True, in_row=False),
        Param("SIM_BAT_DRAIN", 0.0, 0.0, 86400.0, "s", "simulated battery: > 0 drains from full to empty in this "
              "long while armed (PX4 SITL's timed drain); 0 drains with the rotors' electrical power", in_row=False),
        Param("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0, "%", "simulated battery: the state of charge never falls below "
              "this", in_row=False),
        # tiltsitl's own: the power model's losses (no PX4 counterpart)
        Param("SIM_BAT_EFF", 0.7, 0.05, 1.0, "", "simulated battery: motor and ESC efficiency (rotor mechanical "
              "power / electrical power)", in_row=False),
        Param("SIM_BAT_AVION_W", 5.0, 0.0, 1000.0, "W", "simulated battery: avionics and payload load while on",
              in_row=False),
        # PX4 src/lib/battery/module.yaml: BAT1_V_EMPTY 3.6 V, BAT1_V_CHARGED 4.05 V (PX4's defaults); BAT1_N_CELLS
        # (PX4: 0, unset), BAT1_CAPACITY (PX4: -1 mAh, unknown) and BAT1_R_INTERNAL (PX4: -1, use V_LOAD_DROP) are
        # set here for this airframe's 2.4 kW hover: a 6S 10 Ah pack of 5 mOhm cells (about 100 A, 6 min).
        Param("BAT1_N_CELLS", 6, 1, 16, "", "battery 1: cells in series", True, in_row=False),
        Param("BAT1_V_EMPTY", 3.6, 2.5, 4.5, "V", "battery 1: empty cell voltage", in_row=False),
        Param("BAT1_V_CHARGED", 4.05, 3.0, 4.5, "V", "battery 1: full cell voltage", in_row=False),
        Param("BAT1_CAPACITY", 10000.0, -1.0, 100000.0, "mAh", "battery 1: capacity (-1: unknown, the power model "
              "does not drain)", in_row=False),
        Param("BAT1_R_INTERNAL", 0.005, -1.0, 0.2, "Ohm", "battery 1: internal resistance per cell (negative: no "
              "sag)", in_row=False),
        # PX4 src/lib/battery/battery_params_common.c: BAT_LOW_THR 0.15, BAT_CRIT_THR 0.07, BAT_EMERGEN_THR 0.05
        # (norm). PX4 advises 0.12-0.4, 0.05-0.1, 0.03-0.07 but takes any value over MAVLink: so does this.
        Param("BAT_LOW_THR", 0.15, 0.0, 1.0, "norm", "state of charge below which the battery is low", in_row=False),
        Param("BAT_CRIT_THR", 0.07, 0.0, 1.0, "norm", "state of charge below which the battery is critical (arming "
              "refused)", in_row=False),
        Param("BAT_EMERGEN_THR", 0.05, 0.0, 1.0, "norm", "state of charge below which the battery is an emergency",
              in_row=False),
        # PX4 src/modules/commander/commander_params.c: COM_LOW_BAT_ACT 0; failsafe/failsafe.cpp
        # fromBatteryWarningActParam: 0 warn, 1 Return (critical and emergency), 2 Land, 3 Return at critical, Land at
        # emergency
        Param("COM_LOW_BAT_ACT", 0, 0, 3, "", "low battery action: 0 warning, 1 Return, 2 Land, 3 Return at critical, "
              "Land at emergency", True, in_row=False),
        # --- failure injection (MAV_CMD_INJECT_FAILURE): SYS_FAILURE_EN ---
        #
        # PX4 src/lib/systemlib/system_params.yaml: SYS_FAILURE_EN boolean, default 0
        Param("SYS_FAILURE_EN", 0, 0, 1, "", "1: MAV_CMD_INJECT_FAILURE takes effect (sitl/flight/failures.py); "
              "0: it is denied", True, in_row=False),
        # PX4 src/modules/control_allocator/module.yaml: CA_FAILURE_MODE enum, default 0
        Param("CA_FAILURE_MODE", 0, 0, 1, "", "motor failure: 0 ignore (the allocation keeps the failed motor), "
              "1 remove the first failed motor from the allocation", True, in_row=False),
        # PX4 src/modules/commander/commander_params.c: COM_ACT_FAIL_ACT enum, default 0
        Param("COM_ACT_FAIL_ACT", 0, 0, 4, "", "failsafe after a detected motor failure: 0 warning only, 1 Hold, "
              "2 Land, 3 Return (AUTO.RTL), 4 Terminate (motors off)", True, in_row=False),
        # --- modes: ALTCTL, AUTO.FOLLOW_TARGET (FLW_TGT_*) ---
        #
        # ALTCTL (sitl/flight/sticks.py), PX4's src/modules/mc_pos_control/multicopter_position_control_limits_params
        # .yaml (MPC_Z_VEL_MAX_*), multicopter_stabilized_mode_params.yaml (MPC_MAN_TILT_MAX), and
        # multicopter_position_mode_params.yaml (MPC_Z_MAN_EXPO)
        Param("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "ALTCTL: climb rate at full throttle stick", in_row=False),
        Param("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "ALTCTL: descent rate at zero throttle stick", in_row=False),
        Param("MPC_MAN_TILT_MAX", 35.0, 1.0, 70.0, "deg", "ALTCTL: tilt at full roll/pitch stick (a horizontal "
              "acceleration of g tan(MPC_MAN_TILT_MAX))", in_row=False),
        Param("MPC_Z_MAN_EXPO", 0.6, 0.0, 1.0, "", "ALTCTL: throttle stick expo, (1 - e) u + e u^3 past the "
              "deadzone MPC_HOLD_DZ", in_row=False),
        # PX4's multicopter_takeoff_land_params.yaml: near the ground the climb and descent rates of ALTCTL are
        # limited, between MPC_LAND_ALT1 and MPC_LAND_ALT2 interpolated, below it MPC_TKO_SPEED / MPC_LAND_SPEED
        Param("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", "ALTCTL: below this height above home the stick's climb and "
              "descent rates are limited towards MPC_TKO_SPEED / MPC_LAND_SPEED", in_row=False),
        Param("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m", "ALTCTL: below this height the climb rate is at most "
              "MPC_TKO_SPEED, the descent rate MPC_LAND_SPEED", in_row=False),
        # AUTO.FOLLOW_TARGET (sitl/flight/follow_target.py), PX4's src/modules/flight_mode_manager/tasks/
        # AutoFollowTarget/follow_target_params.yaml
        Param("FLW_TGT_HT", 8.0, 8.0, 1000.0, "m", "follow target: height above home (or above the target, "
              "FLW_TGT_ALT_M 2)", in_row=False),
        Param("FLW_TGT_DST", 8.0, 1.0, 1000.0, "m", "follow target: horizontal distance from the target",
              in_row=False),
        Param("FLW_TGT_FA", 180.0, -180.0, 180.0, "deg", "follow target: angle from the target's course, "
              "clockwise (0 in front, 90 right, 180 behind)", in_row=False),
        Param("FLW_TGT_ALT_M", 0, 0, 2, "", "follow target: altitude mode, 0 constant above home, 1 above the "
              "terrain (flat: as 0), 2 track the target's altitude", True, in_row=False),
        Param("FLW_TGT_MAX_VEL", 5.0, 0.0, 20.0, "m/s", "follow target: tangential speed limit of the orbit "
              "round the target when the follow angle changes", in_row=False),
        Param("FLW_TGT_RS", 0.1, 0.0, 1.0, "", "follow target: the estimator's responsiveness (lower: quicker "
              "to follow a change, less filtering of noise)", in_row=False),
        # attitude offboard with a scalar thrust (sitl/flight/setpoints.py), PX4's multicopter_position_control_params
        # .yaml: the normalised collective thrust that carries the weight. PX4's module default is 0.5, but PX4 SITL's
        # default vehicle, gz_x500 (ROMFS/px4fmu_common/init.d-posix/airframes/4001_gz_x500), sets 0.60, where its model
        # hovers: what a PX4 SITL user's script assumes (MAVSDK's offboard_attitude example: "Hover at 60% thrust")
        Param("MPC_THR_HOVER", 0.6, 0.1, 0.8, "", "SET_ATTITUDE_TARGET thrust (0..1) that carries the weight; the "
              "body-z force is thrust / MPC_THR_HOVER x m g", in_row=False),
        # --- actuator functions and payload outputs (PWM_MAIN_FUNCn, DO_SET_ACTUATOR) ---
        #
        # PX4's output functions (src/lib/mixer_module/output_functions.yaml): 0 disabled, 1 constant min, 2
        # constant max, 101..112 motors, 201..215 servos, 301..306 Offboard Actuator Set 1..6. Outputs 1-8 are
        # wired to this airframe's motors (101..104) and tilt servos (201..204): fixed (the compiled core drives
        # them); outputs 9-16 (PX4's mixer has MAX_ACTUATORS 16, mixer_module.hpp) are free for payloads
        # (sitl/flight/payload.py), every other function value there is not modelled and the output stays off.
        *(Param(f"PWM_MAIN_FUNC{k}", f, f, f, "", f"output {k} function: {what} (fixed: this airframe's wiring)",
                True, in_row=False)
          for k, f, what in [(k, 100 + k, f"motor {k}") for k in range(1, 5)]
          + [(k, 196 + k, f"tilt servo {k - 4}") for k in range(5, 9)]),
        *(Param(f"PWM_MAIN_FUNC{k}", 0, 0, 306, "", f"output {k} function: 0 disabled, 1 constant min, 2 "
                "constant max, 301..306 Offboard Actuator Set 1..6 (DO_SET_ACTUATOR param1..6)", True,
                in_row=False)
          for k in range(9, 17)),
        # PX4's COM_PREARM_MODE (src/modules/commander/commander_params.c, default 1): 0 disabled, 1 safety
        # button (SITL has none, so never prearmed), 2 always. Prearmed, the payload outputs follow their
        # commands while disarmed (mixer_module.cpp: armed or prearmed and allowPrearmControl)
        Param("COM_PREARM_MODE", 1, 0, 2, "", "payload outputs while disarmed: 0 disabled, 1 safety button "
              "(none here: off), 2 always (they follow DO_SET_ACTUATOR)", True, in_row=False),
        # --- lockstep ---
        # tiltsitl serve --lockstep (sitl/lockstep.py): a clock holder silent this long (wall clock) releases
        # the clock. PX4 has no such parameter (its lockstep simulator never goes silent); 3 s as tilt-gcs's
        # link loss (gcs/link.py LINK_LOST_S)
        Param("SIM_LOCKSTEP_TO", 3.0, 0.1, 600.0, "s", "lockstep: wall seconds without a packet from the clock "
              "holder before the clock is released (serve --lockstep)", in_row=False),
        # --- motorfail ---
        # Flying on after a motor failure (sitl/flight/motor_failure.py, docs/control.md "Three rotors").
        # The failure detector's ESC check, PX4 src/modules/commander/failure_detector/failure_detector_params.c
        # (FailureDetector::updateMotorStatus): a motor asked for more than FD_ACT_MOT_THR of its thrust whose ESC
        # draws less than throttle x FD_ACT_MOT_C2T amperes for FD_ACT_MOT_TOUT ms has failed. PX4's FD_ACT_EN 1 and
        # FD_ACT_MOT_TOUT 100 ms as they are; PX4's FD_ACT_MOT_THR 0.2 and FD_ACT_MOT_C2T 2 A are for a vehicle that
        # hovers near half thrust on small currents: this airframe hovers at 0.107 of full thrust (n_max = 1300
        # rad/s is 9.4 x hover thrust) and its rotors' drag (c_d = 0.181 m) draws about 25 A per ESC there (6 cells),
        # so the check would never arm at 0.2, and at 2 A a wrong ESC report (current x 0.1) would pass for healthy.
        Param("FD_ACT_EN", 1, 0, 1, "", "failure detector: 1 the ESC check finds failed motors (under-current), 0 off",
              True, in_row=False),
        Param("FD_ACT_MOT_THR", 0.05, 0.0, 1.0, "norm", "failure detector: the ESC check arms only above this "
              "throttle (the motor's share of its full thrust)", in_row=False),
        Param("FD_ACT_MOT_C2T", 100.0, 0.0, 1000.0, "A", "failure detector: a motor drawing less than throttle x "
              "this current (A per unit throttle) is failing", in_row=False),
        Param("FD_ACT_MOT_TOUT", 100, 10, 10000, "ms", "failure detector: how long throttle and current must be "
              "off before the motor is declared failed", True, in_row=False),
        # PX4 has nothing for a fully actuated vehicle that loses a rotor (it keeps the attitude and lets
        # COM_ACT_FAIL_ACT act). Here the attitude target moves to where the three rotors left share the load
        # (allocation/weight_sharing.py), at CA_MOTFAIL_RATE: the tilt servos (SIM_SRV_TC 20 ms) then lag by
        # about rate x time constant, 1.2 deg at 60 deg/s; the vehicle departs from a level hover on three rotors
        # about 0.9 s after the failure, so the 20 deg tilt (0.33 s at 60 deg/s) comes in time.
        Param("CA_MOTFAIL_TILT", 1, 0, 1, "", "after a detected motor failure: 1 the attitude target moves to the "
              "attitude at which the three rotors left share the load (fly on), 0 it stays level (PX4)", True,
              in_row=False),
        Param("CA_MOTFAIL_RATE", 60.0, 1.0, 1000.0, "deg/s", "after a detected motor failure: the rate at which the "
              "attitude target turns to the weight-sharing attitude", in_row=False),
        # --- edges ---
        # PX4's COM_HOME_EN (src/modules/commander/commander_params.c, default 1): 0 never sets a home (and
        # refuses DO_SET_HOME), so Return cannot run (HealthAndArmingChecks/checks/homePositionCheck.cpp:
        # home_position_invalid, a mode requirement of AUTO_RTL) and a failsafe's Return lands where it is
        Param("COM_HOME_EN", 1, 0, 1, "", "home position: 1 set automatically (from the first fix, SIM_HOME_*), "
              "0 none (Return refused; a failsafe's Return lands where it is)", True, in_row=False),
    ]
)

BY_NAME: dict[str, Param] = {p.name: p for p in PARAMS}

# PX4 names that stand for this vehicle's own parameters: reading one gives its first target's value,
# setting it sets every target (``validated``, the SITL's ParamStore)
ALIASES: dict[str, tuple[str, ...]] = {"MPC_XY_P": ("POS_K_X", "POS_K_Y")}

# Airframe columns: filled from the airframe file, not settable over the wire.
AIRFRAME_COLUMNS = (
    ("mass_kg", 1), ("inertia_kg_m2", 3), ("arm_m", 1), ("kf_n_s2", 1), ("cd_m", 1), ("gravity_m_s2", 1),
    ("motor_min_rad_s", 1), ("motor_max_rad_s", 1), ("tilt_min_rad", 1), ("tilt_max_rad", 1),
)

# Runtime columns: not parameters but the vehicle's situation, set by whoever drives the core.
RUNTIME_COLUMNS = (
    ("armed", 1),      # 1.0 armed, 0.0 disarmed (motors stopped, observers reset)
    ("dist_t0_s", 1),  # s, the simulation time at which the disturbance profile's clock reads zero
    ("noise_index", 1),  # the vehicle's number that keys its sensor noise (with SIM_SENS_SEED): its place
                         # in the fleet, or in the whole sweep, so that chunking never changes a draw
    # injected failures (MAV_CMD_INJECT_FAILURE, sitl/flight/failures.py); appended so that no column moves
    ("motor_removed", 1),      # motor 1..4 the allocation re-solves without (CA_FAILURE_MODE 1), 0 none
    ("motor_hold_rad_s", 4),   # rad/s a failed motor turns at whatever it is commanded (off: 0; stuck), NaN: none
    ("tilt_hold_rad", 4),      # rad a stuck tilt servo holds whatever it is commanded, NaN: none
    ("sens_fail", 4),          # gyro, accelerometer, external position, external attitude: FAIL_* (plant/sensors.py)
    ("held_gyro_rad_s", 3),    # the reading a stuck gyroscope keeps giving, body
    ("held_accel_m_s2", 3),    # the specific force a stuck accelerometer keeps giving, body
    ("held_pos_ned_m", 3),     # the position a stuck external fix keeps giving, world
    ("held_quat", 4),          # the attitude a stuck external attitude keeps giving
)
NO_HOLD = math.nan  # motor_hold_rad_s, tilt_hold_rad: the actuator follows its command
# A user controller's parameters (control/user.py), in the order its file declares them: the contract's
# ``params``. After the runtime columns, so that no built-in column moves (the paper cases stay bit-identical).
CTL_PARAM_SLOTS = 16
CONTROLLER_COLUMNS = (("ctl_param", CTL_PARAM_SLOTS),)

ROW = layout("ROW", *AIRFRAME_COLUMNS, *((p.name, 1) for p in PARAMS if p.in_row), *RUNTIME_COLUMNS,
             *CONTROLLER_COLUMNS)


def column(p: Param) -> int:
    """The parameter row's column of an in-row parameter: its own, or a user controller's slot."""
    return ROW.ctl_param + p.slot if p.slot >= 0 else getattr(ROW, p.name)


def register(declared: list[Param]) -> None:
    """Add a user controller's parameters (control/user.py) to the registry, each in the row slot its
    ``slot`` names, so that the PARAM protocol, --param, --vary and mission [params] know them as they know
    the built-in ones. A name the registry holds already (a built-in, or another controller's with a
    different meaning) is refused; registering the same parameters again changes nothing."""
    for p in declared:
        old = BY_NAME.get(p.name)
        if old is not None and old != p:
            what = "a built-in parameter" if old.slot < 0 else "another controller's parameter"
            raise ParamError(f"controller parameter {p.name}: the name is taken by {what} ({old.description})")
    for p in declared:
        if p.name not in BY_NAME:
            PARAMS.append(p)
            BY_NAME[p.name] = p


def lookup(name: str) -> Param:
    """The Param called ``name`` (case-insensitive), or ParamError listing near names."""
    p = BY_NAME.get(name.upper())
    if p is None:
        import difflib

        near = difflib.get_close_matches(name.upper(), BY_NAME, n=3)
        hint = f"; did you mean {', '.join(near)}?" if near else ""
        raise ParamError(f"unknown parameter {name!r}{hint}")
    return p


def defaults() -> dict[str, float]:
    """User-unit default of every parameter."""
    return {p.name: float(p.default) for p in PARAMS}


def validated(values: dict[str, float]) -> dict[str, float]:
    """Check names and ranges of ``values``; return them with canonical (upper-case) names."""
    out: dict[str, float] = {}
    for k, v in values.items():   # an alias first, so that a target named on its own wins
        p = lookup(k)
        out[p.name] = p.check(v)
        for target in ALIASES.get(p.name, ()):
            out.setdefault(target, BY_NAME[target].check(out[p.name]))
    for k, v in values.items():
        p = lookup(k)
        if p.name not in ALIASES:
            out[p.name] = p.check(v)
    return out


class Derived:
    """Values read from a parameter store (``get(name)``), read again only after the store's ``changes``
    count moved: the flight logic reads its thresholds every 20 ms in every vehicle, and they change
    only with a PARAM_SET. A store without a change count is read every time."""

    def __init__(self, params, names: tuple[str, ...]):
        self.params, self._names = params, names
        self._at: int | None = None
        self._values: tuple[float, ...] = ()

    def values(self) -> tuple[float, ...]:
        changes = getattr(self.params, "changes", None)
        if changes is None or changes != self._at:
            get = self.params.get
            self._values = tuple(get(name) for name in self._names)
            self._at = changes
        return self._values
