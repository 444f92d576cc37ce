"""``tiltsitl serve``: its command line, read into a ``server.ServeConfig``, and the start of the one
shell (``server.Shell``) with every check done before anything flies.

Without ``--count``: one vehicle on its ``--endpoint`` URLs or PX4 SITL's three (``mavlink.ports``),
``--sysid``, ``--param NAME=VALUE``. With ``--count N``: N vehicles on PX4's multi-vehicle ports
(``--port-offset K`` moves them), vehicle i system 1 + i, spawned by ``--spawn`` (``world.grid`` or
``world.spawn_file``), each vehicle's local frame starting at its spawn point and its home
(SIM_HOME_LAT/LON) that point's, so GLOBAL_POSITION_INT puts them all in one world;
``--param I:NAME=VALUE`` sets a parameter of vehicle I (0-based) only.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from tiltsitl import core
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base import geodesy
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.base.params import lookup, validated
from tiltsitl.base.tomlfile import FileError
from tiltsitl.control import user
from tiltsitl.mavlink import ports
from tiltsitl.mavlink.endpoint import exposure_warning, parse_url
from tiltsitl.mavlink.signing import Signing
from tiltsitl.sitl import world
from tiltsitl.sitl.lifecycle import run_until_signal
from tiltsitl.sitl.protocol.logs import LogStore, add_arguments as add_log_arguments, prepare_log_dir, store_from
from tiltsitl.sitl.protocol.params import stability_check
from tiltsitl.sitl.server import ServeConfig, Shell
from tiltsitl.sitl.ulog_recorder import path_for
from tiltsitl.telemetry.tlog import TlogError, TlogWriter

DEFAULT_SPACING_M = 3.0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="run the vehicle as a MAVLink SITL (PX4-like: MAVSDK, MAVProxy, QGroundControl)",
        description="Simulate the vehicle in real time (x --speed) behind MAVLink endpoints. Without --endpoint: "
                    + ", ".join(ports.DEFAULT_ENDPOINTS) + " (as PX4 SITL).",
        epilog="Modes (PX4 custom modes): HOLD (AUTO.LOITER, at start), OFFBOARD, AUTO.TAKEOFF, AUTO.LAND, "
               "AUTO.MISSION (uploaded missions, MISSION_ITEM_INT), AUTO.RTL (RTL_RETURN_ALT, rally points), POSCTL "
               "(MANUAL_CONTROL; its s and t axes tilt the body), ALTCTL (MANUAL_CONTROL, PX4's altitude mode), "
               "POSCTL.ORBIT (DO_ORBIT), AUTO.FOLLOW_TARGET (FOLLOW_TARGET, FLW_TGT_*); DO_REPOSITION holds at a "
               "new place. A landing in any mode disarms after COM_DISARM_LAND. "
               "In OFFBOARD while positions stream the vehicle is fully actuated: SET_POSITION_TARGET_LOCAL_NED "
               "drives the position loop until replaced, SET_ATTITUDE_TARGET the attitude loop while it streams "
               "(else level with the position target's yaw) and its thrust is ignored; SET_ATTITUDE_TARGET alone "
               "flies its thrust as PX4's multicopter attitude offboard (MPC_THR_HOVER carries the weight). "
               "Failsafes: no setpoint for COM_OF_LOSS_T seconds in OFFBOARD, or no GCS "
               "heartbeat for COM_DL_LOSS_T while armed: HOLD, then after COM_FAIL_ACT_T the action "
               "COM_OBL_RC_ACT (default LAND) or NAV_DLL_ACT (default off, as in PX4). With --signing-key every packet sent is signed "
               "and only correctly signed packets are taken (make a key with `tiltsitl signing-key FILE`). "
               "Geofence around home: GF_MAX_HOR_DIST, GF_MAX_VER_DIST (100 m, 50 m; 0: off); setpoints, takeoffs "
               "and resets beyond it are refused, a vehicle that leaves it gets GF_ACTION (2 HOLD; 0: no fence). "
               "Bad packets are dropped and counted (SYS_STATUS errors_comm, drop_rate_comm, a console summary); "
               "bad setpoints are refused with a STATUSTEXT naming the field, the last good one kept.")
    p.add_argument("--endpoint", action="append", metavar="URL", default=[],
                   help="udpin:HOST:PORT (listen, reply to senders) or udpout:HOST:PORT (send to); repeatable; "
                        "also udpin://HOST:PORT")
    p.add_argument("--sysid", type=int, metavar="N", help="MAVLink system id (parameter MAV_SYS_ID, default 1)")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="simulation time per wall time (default 1)")
    p.add_argument("--airframe", metavar="FILE", help="airframe TOML file (default: the paper's vehicle)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", default=[],
                   help="set a parameter at start (repeatable); see the PARAM list for names")
    p.add_argument("--home", metavar="LAT,LON,ALT", help="home point, degrees and metres above sea level")
    user.add_argument(p)
    p.add_argument("--log", metavar="FILE.tlog",
                   help="write everything the vehicle sends to a .tlog (flushed twice a second; if it cannot be "
                        "written the vehicle flies on without it and says so)")
    p.add_argument("--ulog", metavar="FILE.ulg", help="write the vehicle's ULog (PX4's topics, for Flight Review, "
                   "PlotJuggler, pyulog; with --count one per vehicle, FILE-<system id>.ulg)")
    add_log_arguments(p)
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: the key file's passphrase (`tiltsitl signing-key FILE` makes one); "
                        "sign everything, drop what is not correctly signed")
    p.add_argument("--batch-datagrams", action="store_true",
                   help="pack several MAVLink packets into one UDP datagram (up to 1472 bytes; fewer system calls). "
                        "Default: one packet per datagram, as PX4 sends them (older MAVSDK releases' MavlinkDirect "
                        "read only the last 280 bytes of a datagram)")
    p.add_argument("--lockstep", action="store_true",
                   help="a client may hold the clock (LOCKSTEP_COMMAND): the simulation then advances only as far "
                        "as that client's setpoints name (docs/mavlink.md, Lockstep), as fast as it answers; "
                        "released after SIM_LOCKSTEP_TO wall seconds of its silence")
    p.add_argument("--count", type=int, metavar="N",
                   help="fly N vehicles in this one process (PX4's multi-vehicle ports: system 1+i sends to "
                        "14540+i, from i = 10 to 14549, and to 14550, and listens on 14580+i)")
    p.add_argument("--spawn", metavar="grid:SPACING_M|FILE",
                   help="with --count: where the vehicles start (default grid:3; FILE: TOML [[vehicle]] north_m, east_m)")
    p.add_argument("--port-offset", type=int, default=0, metavar="K",
                   help="with --count: add K to every port (several swarms on one machine)")
    p.set_defaults(func=run)


def configure(args: argparse.Namespace) -> ServeConfig:
    """Command-line arguments -> ServeConfig; ValueError (EndpointError, ParamError, FileError) says what
    is wrong."""
    if not (math.isfinite(args.speed) and args.speed > 0.0):
        raise ValueError(f"--speed must be a positive number, got {args.speed}")
    home = parse_home(args.home) if args.home is not None else {}
    ulog = getattr(args, "ulog", None)
    options = dict(speed=args.speed, airframe_path=args.airframe, signing_key_path=getattr(args, "signing_key", None),
                   log_path=args.log, batch_datagrams=getattr(args, "batch_datagrams", False), ulog_path=ulog)
    if getattr(args, "count", None) is None:
        params = dict(parse_assignment(a) for a in args.param)
        params.update(home)
        if args.sysid is not None:
            params["MAV_SYS_ID"] = args.sysid
        urls = tuple(parse_url(u) for u in (args.endpoint or ports.DEFAULT_ENDPOINTS))
        return ServeConfig([validated(params)], urls, logs=(store_from(args),),
                           lockstep=getattr(args, "lockstep", False), **options)
    n = args.count
    if getattr(args, "lockstep", False):
        raise ValueError("--lockstep serves one vehicle (not with --count)")
    if not 1 <= n <= ports.MAX_COUNT:
        raise ValueError(f"--count must be 1..{ports.MAX_COUNT} (MAVLink system ids), got {n}")
    if args.endpoint:
        raise ValueError("--count uses PX4's ports (14540 + i, 14550, 14580 + i; --port-offset moves them), "
                         "not --endpoint")
    if args.sysid is not None:
        raise ValueError("--sysid is not available with --count (vehicle i is system 1 + i)")
    offset = args.port_offset
    if not 0 <= ports.listen_port(n - 1, offset) <= 65535 or ports.OFFBOARD_PORT + offset < 1:
        raise ValueError(f"--port-offset {offset} puts the ports outside 1..65535")
    common: dict[str, float] = {}
    own: list[dict[str, float]] = [{} for _ in range(n)]
    for text in args.param:
        which, name, value = parse_vehicle_param(text, n)
        (common if which is None else own[which])[name] = value
    common.update(home)
    spawn = parse_spawn(args.spawn, n)
    base = validated(dict(common))
    home0 = geodesy.Home(*(base.get(k, float(lookup(k).default)) for k in ("SIM_HOME_LAT", "SIM_HOME_LON",
                                                                                "SIM_HOME_ALT")))
    lat, lon, _ = geodesy.ned_to_geodetic(spawn, home0)
    params = [validated({**common, "MAV_SYS_ID": 1 + i, "SIM_HOME_LAT": float(lat[i]), "SIM_HOME_LON": float(lon[i]),
                         "SIM_HOME_ALT": home0.alt_m, **own[i]}) for i in range(n)]
    logs = tuple(vehicle_logs(ulog, getattr(args, "log_dir", None), i, n) for i in range(n))
    return ServeConfig(params, (), spawn, port_offset=offset, origin=home0, logs=logs, **options)


def vehicle_logs(ulog: str | None, log_dir: str | None, i: int, count: int) -> LogStore:
    """Vehicle i's (0-based) logs of a swarm: its own ULog (``path_for``) and its own ``log_dir/i``, as
    PX4 SITL's instance i keeps ``rootfs/i/log`` (``Tools/simulation/gazebo-classic/sitl_multiple_run.sh``);
    made if missing, ValueError says what is wrong."""
    return LogStore(files=(str(path_for(ulog, 1 + i, count)),) if ulog else (),
                    log_dir=prepare_log_dir(os.path.join(log_dir, str(i))) if log_dir is not None else None)


def parse_assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ValueError(f"--param expects NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise ValueError(f"--param {name.strip()}: expected a number, got {value!r}") from None


def parse_vehicle_param(text: str, count: int) -> tuple[int | None, str, float]:
    """'NAME=VALUE' (every vehicle: None) or 'I:NAME=VALUE' (vehicle I, 0-based). ValueError."""
    index, sep, rest = text.partition(":")
    which = None
    if sep and "=" not in index:
        if not index.strip().isdigit() or not 0 <= int(index) < count:
            raise ValueError(f"--param {text!r}: the vehicle index must be 0..{count - 1}")
        which, text = int(index), rest
    if "=" not in text or not text.partition("=")[0].strip():
        raise ValueError(f"--param expects NAME=VALUE or I:NAME=VALUE, got {text!r}")
    return (which, *parse_assignment(text))


def parse_home(text: str) -> dict[str, float]:
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--home expects LAT,LON,ALT (degrees, degrees, metres), got {text!r}") from None
    return {"SIM_HOME_LAT": lat, "SIM_HOME_LON": lon, "SIM_HOME_ALT": alt}


def parse_spawn(text: str | None, count: int):
    """``grid:SPACING_M`` or a TOML file of [[vehicle]] north_m, east_m (one per vehicle). ValueError."""
    if text is None:
        return world.grid(count, DEFAULT_SPACING_M)
    if text.startswith("grid"):
        _, sep, spacing = text.partition(":")
        try:
            spacing_m = float(spacing) if sep else DEFAULT_SPACING_M
        except ValueError:
            spacing_m = -1.0
        if not (math.isfinite(spacing_m) and spacing_m > 0.0):
            raise ValueError(f"--spawn grid:SPACING_M needs a positive spacing in metres, got {text!r}")
        return world.grid(count, spacing_m)
    return world.spawn_file(text, count)


def run(args: argparse.Namespace) -> int:
    """``tiltsitl serve``: every check (arguments, files, ports) before anything flies."""
    try:
        controller = user.for_many(args, "tiltsitl serve")   # its parameters registered before --param names them
        controller = user.load(controller) if controller else None
        cfg = configure(args)
        af = airframe_mod.load(cfg.airframe_path)
        fleet = core.Fleet.create(af, cfg.params, controller=controller)
        if controller is not None:   # its kernel compiled (or loaded) before anything listens, not in the loop
            core.Fleet.create(af, cfg.params[0], controller=controller).advance_each(0.001, core.hold_setpoint()[None])
        check = stability_check()
        if check is not None:
            check(fleet.row[0])
        signing = Signing.from_file(cfg.signing_key_path, time.time()) if cfg.signing_key_path else None
    except (ValueError, FileError) as e:  # ParamError, EndpointError and SigningError are ValueErrors
        print(f"tiltsitl serve: {e}", file=sys.stderr)
        return EXIT_USAGE
    if signing is None:
        for url in cfg.endpoints:
            warning = exposure_warning(url)
            if warning:
                print(f"tiltsitl serve: warning: {warning}; sign the link with --signing-key FILE", file=sys.stderr)
    tlog, log_error = None, None
    if cfg.log_path:
        try:
            tlog = TlogWriter(cfg.log_path)
        except TlogError as e:  # the simulation is worth more than its log: fly on, and say so
            log_error = str(e)
            print(f"tiltsitl serve: error: {log_error}; flying without a log", file=sys.stderr)
    try:
        shell = Shell(cfg, fleet, signing, tlog, log_error)
    except OSError as e:   # (the shell has closed what it opened, the log too)
        if cfg.endpoints:
            print(f"tiltsitl serve: cannot open {e}", file=sys.stderr)
            return EXIT_FAILURE
        print(f"tiltsitl serve: cannot open the ports of {cfg.count} vehicles: {e}", file=sys.stderr)
        return EXIT_USAGE

    def ready() -> None:
        print(shell.banner(af.name), flush=True)
        shell.kernels.warm_others()   # the variants a runtime change may need, compiled while it flies

    run_until_signal(shell, ready)
    return EXIT_OK
