"""``tiltsitl serve``: the imperative shell around the simulation and its MAVLink side.

It owns what the rest does not touch: sockets (``endpoint``), the wall clock (``clock.Pacer``), the
.tlog file, signals and the console. The loop: read whatever packets are waiting (never blocking),
advance the core by one or two control periods with the vehicle's SETPOINT row, let the autopilot
run its logic and queue the telemetry when the next message is due (at the latest every 20 ms of
simulated time: its logic is not worth running every control period), send what is waiting; then wait, listening, until the next
control period is due in wall time x --speed. A setpoint is thus used within MAX_CHUNK_STEPS control
periods of its arrival (in a fast run, within CHUNK_WALL_S of wall time; see chunk_steps). The OUT-row
telemetry of all links is framed in one vectorised pass (``telemetry.batch_encoder``); in a fast run
that pass gathers the rows of several steps. If the machine cannot keep up, the console and a STATUSTEXT say so with
the speed achieved.
"""

from __future__ import annotations

import argparse
import math
import select
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl import core
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.base.params import ROW, validated
from tiltsitl.base.tomlfile import FileError
from tiltsitl.mavlink.endpoint import Endpoint, EndpointUrl, exposure_warning, parse_url
from tiltsitl.mavlink.signing import Signing
from tiltsitl.sitl import clock, lockstep, swarm
from tiltsitl.sitl.clock import Pacer
from tiltsitl.sitl.lifecycle import READY_LINE, close_links, run_until_signal, warm_other_kernels
from tiltsitl.sitl.protocol import streams
from tiltsitl.sitl.protocol.autopilot import Autopilot
from tiltsitl.sitl.protocol.channel import Channel
from tiltsitl.sitl.protocol.logs import LogStore, add_arguments as add_log_arguments, store_from
from tiltsitl.sitl.protocol.params import ParamStore, stability_check
from tiltsitl.telemetry import messages as telemetry
from tiltsitl.sitl.ulog_recorder import UlogRecorder
from tiltsitl.telemetry.tlog import TlogError, TlogWriter

# PX4 SITL's: telemetry to a GCS (QGroundControl) and to the offboard API (MAVSDK), and a listening port
DEFAULT_ENDPOINTS = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540", "udpin:127.0.0.1:14580")
MAX_CHUNK_STEPS = 2       # control periods advanced between two looks at the sockets
INPUT_SHARE = 0.5         # behind schedule, a look at the sockets takes at most this share of a chunk's wall time
PACKETS_PER_TURN = 8      # packets handled from one socket before the next one's turn
# Fast runs: a chunk may hold as many control periods as take CHUNK_WALL_S of wall time at --speed (a
# setpoint waits at most that long, in wall time), and from BATCH_MIN_SPEED on the OUT-row telemetry
# of the steps of PACK_WALL_S is framed in one pass (it leaves at most that much later). Below, a step
# is as at x1: MAX_CHUNK_STEPS periods, its telemetry sent at once.
CHUNK_WALL_S = 2e-4
BATCH_MIN_SPEED = 20.0
PACK_WALL_S = 2e-3
TIME_EPS_S = streams.TIME_EPS_S


@dataclass
class ServeConfig:
    endpoints: list[EndpointUrl]
    speed: float = 1.0
    airframe_path: str | None = None
    params: dict[str, float] = field(default_factory=dict)
    log_path: str | None = None
    ulog_path: str | None = None    # the vehicle's ULog (sitl/ulog_recorder.py)
    signing_key_path: str | None = None
    batch_datagrams: bool = False   # several packets to a UDP datagram (default: one, as PX4)
    logs: LogStore = field(default_factory=LogStore)   # the log files served over MAVLink (protocol/logs.py)
    lockstep: bool = False          # the simulation advances only as far as its clock holder answers


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="run the vehicle as a MAVLink SITL (PX4-like: MAVSDK, MAVProxy, QGroundControl)",
        description="Simulate the vehicle in real time (x --speed) behind MAVLink endpoints. Without --endpoint: "
                    + ", ".join(DEFAULT_ENDPOINTS) + " (as PX4 SITL).",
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
    """Command-line arguments -> ServeConfig; ValueError (EndpointError, ParamError) says what is wrong."""
    if not (math.isfinite(args.speed) and args.speed > 0.0):
        raise ValueError(f"--speed must be a positive number, got {args.speed}")
    params = dict(parse_assignment(a) for a in args.param)
    if args.home is not None:
        params.update(parse_home(args.home))
    if args.sysid is not None:
        params["MAV_SYS_ID"] = args.sysid
    urls = [parse_url(u) for u in (args.endpoint or DEFAULT_ENDPOINTS)]
    return ServeConfig(urls, args.speed, args.airframe, validated(params), args.log, getattr(args, "ulog", None),
                       getattr(args, "signing_key", None), getattr(args, "batch_datagrams", False),
                       store_from(args), getattr(args, "lockstep", False))


def parse_assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ValueError(f"--param expects NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise ValueError(f"--param {name.strip()}: expected a number, got {value!r}") from None


def parse_home(text: str) -> dict[str, float]:
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--home expects LAT,LON,ALT (degrees, degrees, metres), got {text!r}") from None
    return {"SIM_HOME_LAT": lat, "SIM_HOME_LON": lon, "SIM_HOME_ALT": alt}


def run(args: argparse.Namespace) -> int:
    if getattr(args, "count", None) is not None:
        for option, given in (("--lockstep", getattr(args, "lockstep", False)),
                              ("--log-dir", getattr(args, "log_dir", None) is not None)):
            if given:   # one vehicle's: a swarm has neither a clock holder nor a log store per vehicle yet
                print(f"tiltsitl serve: {option} serves one vehicle (not with --count)", file=sys.stderr)
                return EXIT_USAGE
        try:
            home = parse_home(args.home) if args.home is not None else {}
        except ValueError as e:
            print(f"tiltsitl serve: {e}", file=sys.stderr)
            return EXIT_USAGE
        return swarm.run(args, home)
    try:
        cfg = configure(args)
        af = airframe_mod.load(cfg.airframe_path)
        fleet = core.Fleet.create(af, cfg.params)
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
    store = ParamStore(fleet.row[0], cfg.params)
    endpoints: list[Endpoint] = []
    try:
        for url in cfg.endpoints:
            endpoints.append(Endpoint(url, cfg.batch_datagrams))
    except OSError as e:
        print(f"tiltsitl serve: cannot open {cfg.endpoints[len(endpoints)]}: {e}", file=sys.stderr)
        for ep in endpoints:
            ep.close()
        return EXIT_FAILURE
    tlog, log_error = None, None
    if cfg.log_path:
        try:
            tlog = TlogWriter(cfg.log_path)
        except TlogError as e:  # the simulation is worth more than its log: fly on, and say so
            log_error = str(e)
            print(f"tiltsitl serve: error: {log_error}; flying without a log", file=sys.stderr)
    shell = Shell(fleet, store, endpoints, tlog, cfg.speed, signing=signing, log_error=log_error,
                  ulog=UlogRecorder(cfg.ulog_path, store, fleet) if cfg.ulog_path else None,
                  lockstep_clock=cfg.lockstep)
    shell.autopilot.logs.store = cfg.logs
    shell.print_banner(af.name, cfg.log_path if tlog else None)
    warm_other_kernels()   # the process ends by itself
    run_until_signal(shell)
    return EXIT_OK


def chunk_steps(speed: float, control_rate_hz: float) -> int:
    """Control periods a chunk may hold: MAX_CHUNK_STEPS, or those of CHUNK_WALL_S at ``speed``, but
    never more than one period of the fast telemetry (its OUT rows are those at the ends of chunks)."""
    fast = max(MAX_CHUNK_STEPS, int(control_rate_hz / telemetry.FAST_RATE_HZ))
    return clock.chunk_steps(speed, control_rate_hz, MAX_CHUNK_STEPS, fast, CHUNK_WALL_S)


class Shell:
    """Sockets, clock and log around one Autopilot; ``run()`` until ``request_stop``."""

    def __init__(self, fleet: core.Fleet, store: ParamStore, endpoints: list[Endpoint], tlog: TlogWriter | None,
                 speed: float, *, signing: Signing | None = None, log_error: str | None = None,
                 ulog: UlogRecorder | None = None, lockstep_clock: bool = False):
        self.fleet = fleet
        self.endpoints = endpoints
        self.tlog = tlog
        self.speed = speed
        self.start_unix_s = time.time()
        sysid = int(store.get("MAV_SYS_ID"))
        self.channels = [Channel(str(ep.url), streams.link_rates_hz(speed), sysid) for ep in endpoints]
        self.log_channel = Channel("log", streams.DEFAULT_RATE_HZ, sysid) if tlog is not None else None
        self.ulog = ulog
        every = self.channels + ([self.log_channel] if self.log_channel else []) + ([ulog] if ulog else [])
        self.autopilot = Autopilot(fleet, store, every, start_unix_s=self.start_unix_s, console=self.console)
        # signing: every network link (the .tlog is not a link, and stays unsigned)
        self.signing = signing
        self.autopilot.signing = signing
        if signing is not None:
            for ch in self.channels:
                ch.use_signing(signing)
        self.autopilot.vehicle.failsafes.link_time_scale = max(1.0, speed)  # GCS heartbeats come once a wall second
        self.log_error = log_error   # why the .tlog stopped (or never started), told once
        self._channel_of = dict(zip(self.endpoints, self.channels))
        self.pacer: Pacer | None = None
        self._unfinished: dict[Endpoint, Iterator] = {}   # a datagram's packets not yet handled, per endpoint
        self._stop = False
        self._wall_start = time.monotonic()
        self._rate_col = ROW.CTL_RATE_HZ
        self.chunk_steps = chunk_steps(speed, float(fleet.row[0, self._rate_col]))
        self.autopilot.defer_rows = speed >= BATCH_MIN_SPEED
        self._rows_flushed = time.monotonic()
        self._next_logic_s = 0.0        # OUT-row time at which the vehicle's logic runs next
        # --lockstep: the clock gate (None: paced by --speed alone); the autopilot answers LOCKSTEP_COMMAND with it
        self.lockstep = lockstep.Gate(lambda: store.get("SIM_LOCKSTEP_TO")) if lockstep_clock else None
        self.autopilot.lockstep = self.lockstep

    @property
    def received_packets(self) -> int:
        """Good packets received on the links (each channel counts them, dropped parsers' included)."""
        return sum(ch.good_packets for ch in self.channels)

    def request_stop(self, *_signal) -> None:
        self._stop = True

    def console(self, text: str) -> None:
        print(f"[{self.fleet.t:10.3f}] {text}", flush=True)

    def print_banner(self, airframe_name: str, log_path: str | None) -> None:
        rate = self.fleet.row[0, self._rate_col]
        lines = [f"tiltsitl serve: system {self.autopilot.system_id}, "
                 f"airframe {airframe_name!r}, control {rate:g} Hz, speed x{self.speed:g}"]
        lines += [f"  {ep.describe()}" for ep in self.endpoints]
        if log_path:
            lines.append(f"  logging to {log_path}")
        if self.lockstep is not None:
            lines.append("  lockstep: a client holding the clock (LOCKSTEP_COMMAND) paces the simulation")
        if self.signing is not None:
            lines.append("  MAVLink 2 signing: everything sent is signed; packets not correctly signed are dropped")
        lines.append(f"  {READY_LINE}")  # the launcher waits for this line
        print("\n".join(lines), flush=True)

    def run(self) -> None:
        fleet = self.fleet
        unopened = self.log_error   # a log that could not be opened: told once the vehicle has a state
        self._step(1)  # the OUT row describes the vehicle from here on (a log failing on it is told by _send)
        if unopened:
            self._log_failed(unopened)
        self.pacer = pacer = Pacer(self.speed, time.monotonic(), fleet.t)
        row = fleet.row[0]
        while not self._stop:
            now = time.monotonic()
            if self.lockstep is not None and lockstep.turn(self, now):   # held: the holder's answers pace it
                continue
            pacer = self.pacer   # a fresh anchor after the lockstep clock was released
            note = pacer.check(fleet.t, now)
            if note:
                self.autopilot.statustext(mavlink.MAV_SEVERITY_WARNING if pacer.lagging else mavlink.MAV_SEVERITY_INFO,
                                          note)
            ahead = pacer.ahead_wall_s(fleet.t, now)
            if ahead > 0.0:
                self._receive(ahead)
                continue
            self._receive(0.0)
            behind_steps = int(-ahead * self.speed * row[self._rate_col])
            self._step(min(self.chunk_steps, 1 + behind_steps))

    def _step(self, n_steps: int) -> None:
        fleet = self.fleet
        for ep, ch in zip(self.endpoints, self.channels):
            ch.active = ep.active
        setpoint = self.autopilot.vehicle.setpoint_row(fleet.t)
        rate = fleet.row[0, self._rate_col]
        fleet.advance(n_steps / rate, setpoint)
        t_out = fleet.t - 1.0 / rate     # the OUT row's time: the last step's start
        # the logic when due, not every control period (or sooner, when a request moved a message closer)
        if t_out + TIME_EPS_S >= min(self._next_logic_s, self.autopilot.next_due_s()):
            self.autopilot.after_step()
            self._next_logic_s = self.autopilot.next_logic_s(t_out)
        if self.ulog is not None:
            self.ulog.sample(self.autopilot)
        self._send()

    def _receive(self, timeout_s: float) -> None:
        """Handle what the sockets hold, waiting up to timeout_s for the first datagram. Handling goes
        on, packet by packet, until timeout_s is over or, behind schedule, for INPUT_SHARE of a chunk's
        wall time: a flood never stalls the loop (the rest of a datagram waits for the next look, the
        socket holds what comes after, and beyond the socket's buffer the kernel drops it, as UDP
        does), and the sockets take turns, so one flooded link does not starve another."""
        start = time.monotonic()
        busy = [ep for ep in self.endpoints if ep in self._unfinished]
        ready, _, _ = select.select(self.endpoints, [], [], 0.0 if busy else timeout_s)
        budget_s = INPUT_SHARE * MAX_CHUNK_STEPS / (self.fleet.row[0, self._rate_col] * self.speed)
        deadline = max(start + timeout_s, time.monotonic() + budget_s)
        waiting = list(dict.fromkeys(busy + ready))
        while waiting and time.monotonic() < deadline:
            waiting = [ep for ep in waiting if self._take_turn(ep, deadline)]
        if busy or ready:   # what came is seen at the next floor instant (Autopilot.next_logic_s)
            t_out = self.fleet.t - 1.0 / self.fleet.row[0, self._rate_col]
            self._next_logic_s = min(self._next_logic_s, self.autopilot.next_logic_s(t_out, woken=True))
            self._send()

    def _take_turn(self, ep: Endpoint, deadline: float) -> bool:
        """Handle up to PACKETS_PER_TURN packets from ``ep`` (before ``deadline``); False once its
        socket is empty."""
        ch = self._channel_of[ep]
        for _ in range(PACKETS_PER_TURN):
            packets = self._unfinished.get(ep)
            if packets is None:
                got = ep.receive(1)
                if not got:
                    return False
                packets = self._unfinished[ep] = self._packets(ep, ch, *got[0])
            msg = next(packets, None)
            if msg is None:
                del self._unfinished[ep]
            elif self.lockstep is None or not self.lockstep.offer(msg, ch, time.monotonic()):
                self.autopilot.handle(msg, ch)   # (a timed setpoint of the lockstep holder waits for its time)
            if time.monotonic() >= deadline:
                break
        return True

    def _packets(self, ep: Endpoint, ch: Channel, data: bytes, peer) -> Iterator:
        """The good packets of one datagram; a peer that sends one is answered from then on."""
        for k, msg in enumerate(ch.messages(data, peer)):
            if k == 0:
                ep.add_peer(peer)
            yield msg

    def _send(self) -> None:
        if self.signing is not None:
            self.signing.tick(time.time())
        if self.autopilot.defer_rows and time.monotonic() - self._rows_flushed >= PACK_WALL_S:
            self.autopilot.flush_rows()
            self._rows_flushed = time.monotonic()
        for ep, ch in zip(self.endpoints, self.channels):
            if ch.pending:
                ep.send(ch.take())
        if self.log_channel is not None and self.log_channel.pending:
            time_us = round((self.start_unix_s + self.fleet.t) * 1e6)
            try:
                for packet in self.log_channel.take():
                    self.tlog.write(packet, time_us)
            except TlogError as e:
                self._log_failed(str(e))

    def _log_failed(self, error: str) -> None:
        """The .tlog cannot be written (a full disk, a path that cannot be created): stop logging, fly on,
        and say so once (console and STATUSTEXT)."""
        self.log_error = error
        if self.log_channel in self.autopilot.channels:
            self.autopilot.channels.remove(self.log_channel)
        self.log_channel = None
        tlog, self.tlog = self.tlog, None
        if tlog is not None:
            try:
                tlog.close()
            except TlogError:
                pass  # the data it still held is what could not be written
        self.autopilot.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Logging stopped: {error}; flying on without a log")

    def close(self) -> None:
        if self.ulog is not None:
            self.ulog.close()
        close_links(self.endpoints, self.tlog)

    def summary(self) -> str:
        wall = time.monotonic() - self._wall_start
        achieved = self.pacer.achieved(self.fleet.t, time.monotonic()) if self.pacer else 0.0
        sent = sum(ep.sent_datagrams for ep in self.endpoints)
        return (f"tiltsitl serve: stopped at t = {self.fleet.t:.3f} s after {wall:.1f} s wall, speed x{achieved:.2f} "
                f"(asked x{self.speed:g}); {self.received_packets} packets received, "
                f"{self.autopilot.decode_errors} decode errors, {sent} datagrams sent"
                + (f"; signing dropped {self.signing.total_dropped} packets ({self.signing.describe()})"
                   if self.signing else "")
                + (f"; log stopped: {self.log_error}" if self.log_error else ""))
