"""What each MAVSDK example script intends, for ``python -m bench.mavsdk_examples``: whether it applies to
this vehicle (and why not), the arguments it wants, its natural run time at ``--speed 1``, and how to tell
that it did what it is for when its exit code alone says nothing (the lines it prints, the vehicle's state
seen on a second MAVLink endpoint).

Two example trees, told apart by the API a script uses (``bench.mavsdk_examples.flavour``):
- ``GRPC``: MAVSDK-Python's own ``examples/`` (github mavlink/MAVSDK-Python, tag 3.15.3, the last of the
  gRPC wrapper that was ``mavsdk`` < 4; it lives on as the PyPI package ``mavsdk-grpc``, imported as
  ``mavsdk_grpc``). These are the scripts the issue counted (45, 30 of them applicable).
- ``NATIVE``: the examples of the native binding, the installed ``mavsdk`` 4.x (github mavlink/MAVSDK,
  ``py/mavsdk/examples/`` with the synchronous API and ``py/mavsdk/examples/asyncio/`` with
  ``mavsdk.asyncio``; in the stored snapshot the asyncio tree is on branch ``pr-python-merge-asyncio``,
  the commit that merged the asyncio wrapper into the ``mavsdk`` package; on ``main`` of that snapshot it
  is still ``py/aiomavsdk/examples/``, importing ``aiomavsdk``).

No example is special-cased in the server: an example that fails here names a behaviour the vehicle lacks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

GRPC, NATIVE = "grpc", "native"

# the placeholders an argument may hold: the vehicle's connection URL, and the run directory
URL, RUN_DIR = "{url}", "{dir}"

# input file for upload_params.py, in QGroundControl's .params format (vehicle, component, name, value,
# MAV_PARAM_TYPE: 9 REAL32, 6 INT32), as a user saves it from QGroundControl: one float and one integer
# parameter of PX4's, at PX4's defaults (src/modules/mc_pos_control/multicopter_autonomous_params.yaml:
# MPC_XY_CRUISE float 5.0 m/s, range 3..20; src/modules/commander/commander_params.c: NAV_DLL_ACT INT32 0)
QGC_PARAMS = ("# Onboard parameters for Vehicle 1\n"
              "1\t1\tMPC_XY_CRUISE\t5.000000000000000000\t9\n"
              "1\t1\tNAV_DLL_ACT\t0\t6\n")

# a log for logfile_download.py to list and download: 30 001 bytes, three of MAVSDK's 11 520-byte chunks and
# not a multiple of LOG_DATA's 90 (any bytes do: the server serves files as they are)
LOG_NAME = "log/2026-01-02/03_04_05.ulg"
LOG_FILE = "".join(f"{i:07d} a line of a log file that is not a ULog\n" for i in range(700))[:30_001]


@dataclass(frozen=True)
class Spec:
    """One run of one example script.

    ``script``: its path under the examples directory, without ``.py`` (``mission``, ``asyncio/mission``);
    ``name``: the row's name (``script`` unless one script is run several ways, ``params[set]``).
    ``args``: its command line, with ``{url}`` for the vehicle's URL and ``{dir}`` for the run directory.
    ``flight_s``: its natural run time in wall seconds at ``--speed 1`` (connecting included); the run is
    stopped after ``flight_s`` times the runner's margin, plus time to connect. ``runs_forever``: it never
    exits by itself (a telemetry printer): stopped after ``flight_s``, judged by what it printed.
    ``expect``: regular expressions its standard output must match (each anywhere, multi-line).
    ``climb_m``: the vehicle must have risen at least this far above home. ``modes``: PX4 modes the vehicle
    must have been in, named as pymavlink's ``interpret_px4_mode`` names them (a client's naming, not this
    project's: ``FOLLOWME`` is AUTO.FOLLOW_TARGET), and ``POSCTL.ORBIT`` for PX4's orbit. ``lands``: the
    vehicle must be disarmed again within the runner's grace time after the example ends (it landed).
    ``files``: input files to write into the run directory first (name -> text; a name may hold directories).
    ``server_args``: more arguments for ``tiltsitl serve`` (``{dir}`` the run directory). ``copies``: files
    the example must have written into the run directory (a glob pattern), each byte-identical to one of
    ``files`` (pattern -> name)."""

    script: str
    applicable: bool = True
    why_not: str = ""
    name: str = ""
    args: tuple[str, ...] = ()
    flight_s: float = 30.0
    runs_forever: bool = False
    expect: tuple[str, ...] = ()
    climb_m: float | None = None
    modes: tuple[str, ...] = ()
    lands: bool = False
    files: dict[str, str] = field(default_factory=dict)
    server_args: tuple[str, ...] = ()
    copies: dict[str, str] = field(default_factory=dict)

    @property
    def row(self) -> str:
        return self.name or self.script


def not_applicable(script: str, why: str) -> Spec:
    return Spec(script, applicable=False, why_not=why)


# why an example does not apply to this vehicle (a quadrotor with tilting rotors, no payload, no camera)
NO_CLIENT_CIRCLE = ("uploads a circle of radius 0 at 0 deg, 0 deg as its 'no circle', which mavsdk_server 4.x refuses "
                    "itself (INVALID_ARGUMENT) before any MAVLink goes out; the vehicle stores such a circle as PX4 "
                    "does (tests/sitl/protocol/test_px4_checks.py)")
NO_CAMERA = "needs a MAVLink camera (MAV_COMP_ID_CAMERA); this vehicle carries none"
NO_GIMBAL = "needs a gimbal (gimbal protocol v2 device); this vehicle carries none"
NO_GRIPPER = "needs a gripper payload (MAV_CMD_DO_GRIPPER); this airframe has none"
NO_WINCH = "needs a winch payload (MAV_CMD_DO_WINCH); this airframe has none"
NO_RTK = "needs an RTK base station (a u-blox receiver on a serial port) feeding GPS_RTCM_DATA"
NO_TRANSPONDER = "needs an ADS-B transponder (ADSB_VEHICLE from traffic); none is simulated"
NO_TUNE = "plays a tune on the flight controller's buzzer (PLAY_TUNE_V2); there is no buzzer"
NO_CALIBRATION = ("calibrates the sensors: the accelerometer step needs the vehicle turned through six "
                  "orientations and the magnetometer step a full rotation by hand; the simulated sensors have "
                  "no calibration to find (PX4 SITL cannot finish it unattended either)")
NO_SHELL = "opens PX4's NuttX shell (SERIAL_CONTROL) and reads commands from the keyboard; no NuttX here"
NO_EV = ("drives PX4's EKF2 external-vision fusion (EKF2_EV_CTRL, ODOMETRY in) and waits for key presses; "
         "EKF2's internals are not modelled")
NO_VEHICLE = "shows MAVSDK's own debug output for a connection that cannot open; no vehicle takes part"
NO_BOARD_FILE = ("downloads /etc/extras/px4_io-v2_default.bin, the IO co-processor's firmware on a Pixhawk's "
                 "flash; a SITL has no such file (PX4 SITL neither)")

GRPC_SPECS: tuple[Spec, ...] = (
    # --- no flight: connecting, parameters, telemetry printers, uploads ---
    Spec("all_params", flight_s=20, expect=(r"(?m)^MPC_XY_CRUISE: ", r"(?m)^NAV_DLL_ACT: ")),
    Spec("firmware_version", flight_s=15, expect=(r"flight_sw_major",)),
    Spec("telemetry_status_text", flight_s=10, runs_forever=True, expect=(r"-- Connected to drone!",)),
    Spec("telemetry_flight_mode", flight_s=10, runs_forever=True, expect=(r"FlightMode: HOLD",)),
    Spec("telemetry_is_armed_is_in_air", flight_s=10, runs_forever=True,
         expect=(r"Is_armed: False", r"Is_in_air: False")),
    Spec("telemetry", flight_s=12, runs_forever=True,   # a battery with a charge (MAVSDK says -1 for none)
         # mavsdk_grpc prints a position as "Position: [latitude_deg: ...]", the older gRPC "Position(...)"
         expect=(r"Battery: (?!-1\.0)\d", r"GPS info: ", r"In air: False", r"Position(\(|: \[)")),
    Spec("highres_imu", flight_s=10, runs_forever=True,
         # at rest on the ground the accelerometer reads the ground's reaction: -g on z (FRD)
         expect=(r"Z Acceleration \(m/s\^2\): -9\.[6-9]",)),
    Spec("mavlink_direct_receive", flight_s=12, runs_forever=True, expect=(r"ATTITUDE from 1/1",)),
    Spec("mavlink_direct_send", flight_s=15, expect=(r"Sending airspeed 19",)),
    Spec("send_status_message", flight_s=10, expect=(r"-- Connected to drone!",)),
    Spec("mission_import", flight_s=20, expect=(r"Mission uploaded",)),
    Spec("mission_raw", flight_s=15, expect=(r"-- Done",)),
    # the server keeps a log as PX4 SITL keeps them (rootfs log/YYYY-MM-DD/HH_MM_SS.ulg); the script lists it and
    # downloads it into ./log-DATE.ulog, which must be the served file byte for byte (mavsdk_grpc's stream ends
    # at SUCCESS without a progress of 1: the script's last line is the last chunk's percentage, not 100 %)
    Spec("logfile_download", flight_s=20, server_args=("--log-dir", f"{RUN_DIR}/log"),
         files={LOG_NAME: LOG_FILE}, copies={"log-*.ulog": LOG_NAME},
         expect=(r"-- Connected to drone!", r"Log 0 from \d{4}-\d\d-\d\dT", r"Downloading: log 0 ")),
    Spec("ftp_list_dir", flight_s=15, expect=(r"directory list",)),
    Spec("upload_params", args=(URL, f"{RUN_DIR}/vehicle.params"), flight_s=30, expect=(r"Params uploaded!",),
         files={"vehicle.params": QGC_PARAMS}),
    # --- flights ---
    Spec("takeoff_and_land", flight_s=25, climb_m=2.0, lands=True),
    Spec("telemetry_takeoff_and_land", flight_s=45, climb_m=8.0, lands=True),
    Spec("goto", flight_s=75, runs_forever=True, climb_m=15.0),
    Spec("do_orbit", flight_s=85, climb_m=8.0, modes=("POSCTL.ORBIT",)),
    Spec("mission", flight_s=120, climb_m=8.0, modes=("MISSION",), lands=True),
    Spec("failure_injection", flight_s=50, climb_m=5.0, expect=(r"-- Disabling failure injection",)),
    # its target flies at 480 m above sea level with FLW_TGT_ALT_M 2 (the target's altitude) and 8 m up: 488 m,
    # home's altitude; PX4's emergency ascent keeps the vehicle at 1 m above home there, here as on PX4
    Spec("follow_me_example", flight_s=45, climb_m=2.0, modes=("FOLLOWME",)),
    Spec("manual_control", flight_s=30, runs_forever=True, climb_m=1.0, modes=("POSCTL",)),
    Spec("offboard_attitude", flight_s=20, climb_m=1.0, modes=("OFFBOARD",)),
    Spec("offboard_position_ned", flight_s=55, climb_m=4.0, modes=("OFFBOARD",)),
    Spec("offboard_position_velocity_ned", flight_s=45, climb_m=8.0, modes=("OFFBOARD",)),
    Spec("offboard_velocity_body", flight_s=65, climb_m=3.0, modes=("OFFBOARD",)),
    Spec("offboard_velocity_ned", flight_s=35, climb_m=4.0, modes=("OFFBOARD",)),
    Spec("offboard_from_csv/offboard_from_csv", flight_s=150, climb_m=5.0, modes=("OFFBOARD",), lands=True),
    # --- not for this vehicle ---
    not_applicable("camera", NO_CAMERA),
    not_applicable("camera_params", NO_CAMERA),
    not_applicable("gimbal", NO_GIMBAL),
    not_applicable("gripper", NO_GRIPPER),
    not_applicable("winch", NO_WINCH),
    not_applicable("rtcm", NO_RTK),
    not_applicable("rtk_base_ublox", NO_RTK),
    not_applicable("transponder", NO_TRANSPONDER),
    not_applicable("tune", NO_TUNE),
    not_applicable("calibration", NO_CALIBRATION),
    not_applicable("shell", NO_SHELL),
    not_applicable("geofence", NO_CLIENT_CIRCLE),
    not_applicable("px4_ev_automation", NO_EV),
    not_applicable("px4_ev_automation_keyboard", NO_EV),
    not_applicable("show_debug_output", NO_VEHICLE),
    not_applicable("ftp_download_file", NO_BOARD_FILE),
)

NO_CAMERA_SERVER = "is a MAVLink camera (camera server component) and its client; no camera here"

_NATIVE_EACH_API: tuple[Spec, ...] = (
    # it lands 2 s after the takeoff command: part way up to MIS_TAKEOFF_ALT (2.5 m)
    Spec("takeoff_and_land", flight_s=20, climb_m=1.0, lands=True, expect=(r"Mission complete!",)),
    Spec("telemetry", flight_s=40, climb_m=2.0, lands=True, expect=(r"Mission complete!",)),
    Spec("mission", args=(URL,), flight_s=120, climb_m=8.0, modes=("MISSION",), lands=True,
         expect=(r"Disarmed, exiting\.",)),
    Spec("params", name="params[get_all]", args=(URL, "get_all"), flight_s=25,
         expect=(r"Int params:", r"(?m)^NAV_DLL_ACT: 0$", r"(?m)^MPC_XY_CRUISE: ")),
    # PX4's default MPC_XY_CRUISE 5.0 (src/modules/mc_pos_control/multicopter_autonomous_params.yaml)
    Spec("params", name="params[get]", args=(URL, "get", "MPC_XY_CRUISE"), flight_s=15,
         expect=(r"MPC_XY_CRUISE: 5\.0",)),
    Spec("params", name="params[set_int]", args=(URL, "set", "NAV_DLL_ACT", "0"), flight_s=15,
         expect=(r"Setting 0 as integer\.\.\.Ok",)),
    Spec("params", name="params[set_float]", args=(URL, "set", "MPC_XY_CRUISE", "4.5"), flight_s=15,
         expect=(r"Setting 4\.5 as float\.\.\.Ok",)),
    not_applicable("calibration", NO_CALIBRATION),
    not_applicable("camera-client", NO_CAMERA_SERVER),
    not_applicable("camera-server", NO_CAMERA_SERVER),
)


def _in(prefix: str, specs: tuple[Spec, ...]) -> tuple[Spec, ...]:
    """The same specs for the scripts of another directory (``asyncio/``)."""
    return tuple(Spec(**{**s.__dict__, "script": prefix + s.script, "name": s.name and prefix + s.name})
                 for s in specs)


# the synchronous examples (py/mavsdk/examples/) and the asyncio ones (py/mavsdk/examples/asyncio/) are
# the same seven programs written twice
NATIVE_SPECS: tuple[Spec, ...] = _NATIVE_EACH_API + _in("asyncio/", _NATIVE_EACH_API)

SPECS: dict[str, tuple[Spec, ...]] = {GRPC: GRPC_SPECS, NATIVE: NATIVE_SPECS}


def specs_for(script: str, flavour: str) -> list[Spec]:
    """The runs of ``script`` (path without ``.py``) for its API; one default run (applicable, judged by
    its exit code alone) when no spec names it, so that a newer example tree still runs."""
    found = [s for s in SPECS.get(flavour, ()) if s.script == script]
    return found or [Spec(script, flight_s=60.0)]
