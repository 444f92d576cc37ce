"""``tiltsitl serve --count N``: N independent vehicles in one process, stepped together by the batch core.

Each vehicle has its own Autopilot (modes, setpoints, parameters, failsafes, its links' sequence
numbers) over its own view of one ``core.Fleet``; one ``Fleet.advance_each`` call steps them all, each
on its own setpoint row, and the OUT-row telemetry of all of them is framed in one vectorised pass.

Ports follow PX4's multi-vehicle SITL: vehicle i (0-based) is MAVLink system 1 + i, sends to
14540 + i for its offboard client (vehicles from index 10 on all to 14549, as PX4 does to keep off
14550) and listens on 14580 + i; every vehicle also sends to 14550 (QGroundControl), here through one
shared socket: what comes back there goes to the vehicle it is addressed to (target_system), or to
all for what is addressed to nobody (a GCS heartbeat). ``--port-offset K`` moves every port by K.

Spawn: ``grid:SPACING_M`` (default 3 m) puts vehicle i at row i // C, column i % C of a grid of
C = ceil(sqrt(N)) columns, north and east; ``FILE`` (TOML, ``[[vehicle]]`` tables with ``north_m``,
``east_m``) one pose per vehicle. As in PX4, each vehicle's local frame starts at its spawn point and
its home (SIM_HOME_LAT/LON) is that point's, so GLOBAL_POSITION_INT puts them all in one world.
``--param I:NAME=VALUE`` sets a parameter of vehicle I (0-based) only.
"""

from __future__ import annotations

import argparse
import math
import random
import select
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl import core
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base import tomlfile
from tiltsitl.base.exitcodes import EXIT_OK, EXIT_USAGE
from tiltsitl.base.layout import SETPOINT, STATE
from tiltsitl.base.math3d import euler_from_quat
from tiltsitl.base.params import ROW, lookup, validated
from tiltsitl.mavlink.endpoint import DEFAULT_HOST, UDPIN, UDPOUT, Endpoint, EndpointUrl
from tiltsitl.mavlink.signing import Signing
from tiltsitl.sitl import clock, world
from tiltsitl.sitl.clock import Pacer
from tiltsitl.sitl.lifecycle import READY_LINE, close_links, run_until_signal, warm_other_kernels
from tiltsitl.sitl.protocol import streams
from tiltsitl.sitl.protocol.autopilot import Autopilot
from tiltsitl.sitl.protocol.channel import Channel
from tiltsitl.sitl.protocol.params import ParamStore
from tiltsitl.sitl.protocol.replies import BATCHED_STREAMS
from tiltsitl.telemetry import batch_encoder, tlog
from tiltsitl.telemetry import messages as telemetry
from tiltsitl.sitl.ulog_recorder import UlogRecorder, path_for
from tiltsitl.telemetry.tlog import TlogError, TlogWriter

MAX_COUNT = 254                  # MAVLink system ids 1..254 (255 is the ground station's)
OFFBOARD_PORT, GCS_PORT, LISTEN_PORT = 14540, 14550, 14580
PX4_SHARED_FROM, PX4_SHARED_OFFBOARD_PORT = 10, 14549
DEFAULT_SPACING_M = 3.0
# The loop (``Swarm.run``) sleeps until the next vehicle's logic instant or a packet, advances the core to
# the wall clock in as few calls as those instants allow, then hands the packets over (a setpoint is used
# from the next control period). ``_step`` (the first step, tests) goes by cycles of ``cycle_steps``: one
# control period below x10 at 1 kHz, those of CYCLE_WALL_S of wall time in a fast run, at most one period
# of the fast telemetry. Each vehicle's Python logic (modes, failsafes, telemetry) runs only when its next
# telemetry message is due, and at the latest every LOGIC_PERIOD_S (a vehicle at rest, disarmed on the
# ground, to which nothing came: every streams.REST_PERIOD_S, ``Autopilot.next_logic_s``); the shared
# world (collisions, ADSB) runs with the logic of any vehicle, at most every LOGIC_PERIOD_S.
CYCLE_WALL_S = 2e-4
LOGIC_PERIOD_S = streams.LOGIC_PERIOD_S
TIME_EPS_S = streams.TIME_EPS_S
DATAGRAMS_PER_LOOK = 64          # per socket and look
BROADCAST = 0


@dataclass(frozen=True)
class SwarmConfig:
    count: int
    spawn_ned_m: np.ndarray                  # (count, 3): spawn points, world NED about the first home
    params: list[dict[str, float]]           # per vehicle: its parameters (MAV_SYS_ID and home included)
    speed: float = 1.0
    port_offset: int = 0
    airframe_path: str | None = None
    signing_key_path: str | None = None
    origin: telemetry.Home = telemetry.Home()    # the shared frame's origin (spawn points are about it)
    log_path: str | None = None                   # one .tlog of every vehicle (read_tlog(path, system_id))
    ulog_path: str | None = None                  # a ULog per vehicle (ulog_recorder.path_for)
    batch_datagrams: bool = False                 # several packets to a UDP datagram (default: one, as PX4)


def offboard_port(i: int, offset: int = 0) -> int:
    """Where vehicle i sends its offboard link (PX4: 14540 + i, from instance 10 on 14549)."""
    return offset + (OFFBOARD_PORT + i if i < PX4_SHARED_FROM else PX4_SHARED_OFFBOARD_PORT)


def listen_port(i: int, offset: int = 0) -> int:
    return offset + LISTEN_PORT + i


def ephemeral_low() -> int:
    """The first port the kernel hands out to unbound sockets (Linux's ip_local_port_range; 32768 else)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port_offset(count: int, rng=None) -> int:
    """A port offset (from 1000) at which the GCS port and the listening ports of ``count`` vehicles are
    free now (several swarms on one machine, tests, the bench), every port below the kernel's ephemeral
    range: there, any socket's send (the swarm's own udpout links among them) may take one first."""
    rng = rng or random.Random()
    top = max(1010, ephemeral_low() - LISTEN_PORT - count)
    for _ in range(100):
        off = rng.randrange(1000, top, 10)
        socks = []
        try:
            for port in [GCS_PORT + off] + [listen_port(i, off) for i in range(count)]:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((DEFAULT_HOST, port))
            return off
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no free range of {count + 1} ports found")


def grid(count: int, spacing_m: float) -> np.ndarray:
    """(count, 3) spawn points on a square-ish grid, north and east, on the ground."""
    cols = math.ceil(math.sqrt(count))
    i = np.arange(count)
    return np.stack([(i // cols) * spacing_m, (i % cols) * spacing_m, np.zeros(count)], axis=1)


def parse_spawn(text: str | None, count: int) -> np.ndarray:
    """``grid:SPACING_M`` or a TOML file of [[vehicle]] north_m, east_m (one per vehicle). ValueError."""
    if text is None:
        return grid(count, DEFAULT_SPACING_M)
    if text.startswith("grid"):
        _, sep, spacing = text.partition(":")
        try:
            spacing_m = float(spacing) if sep else DEFAULT_SPACING_M
        except ValueError:
            spacing_m = -1.0
        if not (math.isfinite(spacing_m) and spacing_m > 0.0):
            raise ValueError(f"--spawn grid:SPACING_M needs a positive spacing in metres, got {text!r}")
        return grid(count, spacing_m)
    table = tomlfile.load(text)
    vehicles = table.tables("vehicle")
    if len(vehicles) != count:
        raise ValueError(f"{text}: {len(vehicles)} [[vehicle]] poses for --count {count}")
    points = []
    for v in vehicles:
        points.append((v.number("north_m"), v.number("east_m"), 0.0))
        v.done()
    table.done()
    return np.array(points, dtype=float)


def parse_vehicle_param(text: str, count: int) -> tuple[int | None, str, float]:
    """'NAME=VALUE' (every vehicle: None) or 'I:NAME=VALUE' (vehicle I, 0-based). ValueError."""
    index, sep, rest = text.partition(":")
    which = None
    if sep and "=" not in index:
        if not index.strip().isdigit() or not 0 <= int(index) < count:
            raise ValueError(f"--param {text!r}: the vehicle index must be 0..{count - 1}")
        which, text = int(index), rest
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ValueError(f"--param expects NAME=VALUE or I:NAME=VALUE, got {text!r}")
    try:
        return which, name.strip(), float(value)
    except ValueError:
        raise ValueError(f"--param {name.strip()}: expected a number, got {value!r}") from None


def configure(args: argparse.Namespace, home_params: dict[str, float]) -> SwarmConfig:
    """Command-line arguments (and --home, parsed) -> SwarmConfig; ValueError (ParamError, FileError)
    says what is wrong."""
    n = args.count
    if not 1 <= n <= MAX_COUNT:
        raise ValueError(f"--count must be 1..{MAX_COUNT} (MAVLink system ids), got {n}")
    if args.endpoint:
        raise ValueError("--count uses PX4's ports (14540 + i, 14550, 14580 + i; --port-offset moves them), "
                         "not --endpoint")
    if args.sysid is not None:
        raise ValueError("--sysid is not available with --count (vehicle i is system 1 + i)")
    if not (math.isfinite(args.speed) and args.speed > 0.0):
        raise ValueError(f"--speed must be a positive number, got {args.speed}")
    offset = args.port_offset
    if not 0 <= listen_port(n - 1, offset) <= 65535 or OFFBOARD_PORT + offset < 1:
        raise ValueError(f"--port-offset {offset} puts the ports outside 1..65535")
    common: dict[str, float] = {}
    own: list[dict[str, float]] = [{} for _ in range(n)]
    for text in args.param:
        which, name, value = parse_vehicle_param(text, n)
        (common if which is None else own[which])[name] = value
    common.update(home_params)
    spawn = parse_spawn(args.spawn, n)
    base = validated(dict(common))
    home0 = telemetry.Home(base.get("SIM_HOME_LAT", _default("SIM_HOME_LAT")),
                           base.get("SIM_HOME_LON", _default("SIM_HOME_LON")),
                           base.get("SIM_HOME_ALT", _default("SIM_HOME_ALT")))
    lat, lon, _ = telemetry.ned_to_geodetic(spawn, home0)
    params = []
    for i in range(n):
        p = {**common, "MAV_SYS_ID": 1 + i, "SIM_HOME_LAT": float(lat[i]), "SIM_HOME_LON": float(lon[i]),
             "SIM_HOME_ALT": home0.alt_m, **own[i]}
        params.append(validated(p))
    return SwarmConfig(n, spawn, params, args.speed, offset, args.airframe, args.signing_key, home0, args.log,
                       getattr(args, "ulog", None), getattr(args, "batch_datagrams", False))


def _default(name: str) -> float:
    return float(lookup(name).default)


class VehicleView:
    """Vehicle i of a Fleet as a fleet of one (views into its arrays): what one Autopilot flies."""

    def __init__(self, fleet: core.Fleet, i: int):
        self._fleet = fleet
        self.airframe = fleet.airframe
        self.x, self.c, self.row, self.out = (a[i:i + 1] for a in (fleet.x, fleet.c, fleet.row, fleet.out))

    @property
    def t(self) -> float:
        return self._fleet.t


@dataclass
class Link:
    endpoint: Endpoint
    channel: Channel


class Swarm:
    """N autopilots over one Fleet, their sockets and the pacing; ``run()`` until ``request_stop``."""

    def __init__(self, cfg: SwarmConfig, fleet: core.Fleet, signing: Signing | None = None):
        self.cfg = cfg
        self.fleet = fleet
        self.signing = signing
        self.start_unix_s = time.time()
        self._poll = select.epoll()       # every socket of the swarm (registered below)
        rates = streams.link_rates_hz(cfg.speed)
        batch = cfg.batch_datagrams
        self.gcs = Endpoint(EndpointUrl(UDPOUT, DEFAULT_HOST, GCS_PORT + cfg.port_offset), batch)
        self._gcs_in = Channel("gcs-in", {}, 0)   # parses what comes back on the shared socket
        self.endpoints = [self.gcs]
        self.autopilots: list[Autopilot] = []
        self.links: list[list[Link]] = []           # per vehicle: offboard, listening
        self.gcs_channels: list[Channel] = []
        self.log_channels: list[Channel] = []
        self.ulogs: list[UlogRecorder] = []       # per vehicle, with --ulog
        self.tlog, self.log_error = None, None
        if cfg.log_path:
            try:
                self.tlog = TlogWriter(cfg.log_path)
            except TlogError as e:   # the flight is worth more than its log, as in a single serve
                self.log_error = str(e)
                print(f"tiltsitl serve: error: {e}; flying without a log", file=sys.stderr)
        try:
            for i in range(cfg.count):
                sysid = 1 + i
                own = [Link(Endpoint(EndpointUrl(UDPOUT, DEFAULT_HOST, offboard_port(i, cfg.port_offset)), batch),
                            Channel(f"offboard {sysid}", rates, sysid)),
                       Link(Endpoint(EndpointUrl(UDPIN, DEFAULT_HOST, listen_port(i, cfg.port_offset)), batch),
                            Channel(f"listen {sysid}", rates, sysid))]
                self.endpoints += [link.endpoint for link in own]
                gcs = Channel(f"gcs {sysid}", rates, sysid)
                log = [Channel(f"log {sysid}", streams.DEFAULT_RATE_HZ, sysid)] if self.tlog is not None else []
                self.log_channels += log
                store = ParamStore(fleet.row[i], cfg.params[i])
                rec = [UlogRecorder(path_for(cfg.ulog_path, sysid, cfg.count), store, VehicleView(fleet, i))
                       ] if cfg.ulog_path else []
                self.ulogs += rec
                ap = Autopilot(VehicleView(fleet, i), store, [link.channel for link in own] + [gcs] + log + rec,
                               start_unix_s=self.start_unix_s, console=self._console_of(sysid))
                ap.defer_rows = True        # all vehicles' rows are framed together (_flush_rows)
                ap.vehicle.failsafes.link_time_scale = max(1.0, cfg.speed)  # GCS heartbeats come once a wall second
                ap.signing = signing
                self.autopilots.append(ap)
                self.links.append(own)
                self.gcs_channels.append(gcs)
        except OSError:
            self.close()
            raise
        if signing is not None:
            for ch in self._every_channel():
                ch.use_signing(signing)
        self._by_sysid = {1 + i: ap for i, ap in enumerate(self.autopilots)}
        self._channel_of: dict[Endpoint, tuple[int, Channel]] = {}
        for i, own in enumerate(self.links):
            for link in own:
                self._channel_of[link.endpoint] = (i, link.channel)
        self._endpoint_of = {ep.fileno(): ep for ep in self.endpoints}
        for fd in self._endpoint_of:
            self._poll.register(fd, select.EPOLLIN)
        self.rate_hz = float(fleet.row[0, ROW.CTL_RATE_HZ])
        self.cycle_steps = clock.chunk_steps(cfg.speed, self.rate_hz, 1,
                                             max(1, int(self.rate_hz * LOGIC_PERIOD_S)), CYCLE_WALL_S)
        self._setpoints = np.zeros((cfg.count, SETPOINT.size))
        self._dirty = np.ones(cfg.count, dtype=bool)      # whose setpoint row must be made again
        self._next_logic = np.zeros(cfg.count)            # OUT-row time at which each vehicle's logic is due
        self._next_world = 0.0
        self.collisions = world.Collisions()
        self._radii: tuple[int, np.ndarray] = (-1, np.zeros(cfg.count))   # (parameter changes, radii)
        self._next_traffic = np.zeros(cfg.count)   # sim time of each vehicle's next ADSB_VEHICLE round
        self.pacer: Pacer | None = None
        self._stop = False
        self._wall_start = time.monotonic()

    def _every_channel(self):
        yield self._gcs_in
        yield from self.gcs_channels
        for own in self.links:
            for link in own:
                yield link.channel

    def _console_of(self, sysid: int):
        return lambda text: print(f"[{self.fleet.t:10.3f}] vehicle {sysid}: {text}", flush=True)

    def request_stop(self, *_signal) -> None:
        self._stop = True

    def banner(self, airframe_name: str) -> str:
        n, off = self.cfg.count, self.cfg.port_offset
        last = f"..{n}" if n > 1 else ""
        return "\n".join([
            f"tiltsitl serve: {n} vehicles (systems 1{last}), airframe {airframe_name!r}, control {self.rate_hz:g} Hz, "
            f"speed x{self.cfg.speed:g}",
            f"  every vehicle sends to udpout:{DEFAULT_HOST}:{GCS_PORT + off} (one socket; replies by target system)",
            f"  vehicle i (0-based) sends to {DEFAULT_HOST}:{OFFBOARD_PORT + off}+i (from i = {PX4_SHARED_FROM}: "
            f"{PX4_SHARED_OFFBOARD_PORT + off}) and listens on {DEFAULT_HOST}:{LISTEN_PORT + off}+i",
            *([f"  logging every vehicle to {self.cfg.log_path}"] if self.tlog is not None else []),
            f"  {READY_LINE}"])  # the launcher waits for this line

    # --- the loop ---------------------------------------------------------------------------------

    def run(self) -> None:
        """Event by event: sleep until the wall clock reaches the next vehicle's logic (its step) or a
        packet comes; advance the core to the wall clock (in as few calls as the vehicles' logic allows:
        between two logic instants nothing reads the state, and a call's cost is mostly per call); then
        hand what came to its vehicle, at the time it came (a setpoint is used from the next period on)."""
        self._step(1)
        self.pacer = pacer = Pacer(self.cfg.speed, time.monotonic(), self.fleet.t)
        rate = self.rate_hz * self.cfg.speed   # control periods per wall second
        while not self._stop:
            now = time.monotonic()
            note = pacer.check(self.fleet.t, now)
            if note:
                for ap in self.autopilots:
                    ap.statustext(mavlink.MAV_SEVERITY_WARNING if pacer.lagging else mavlink.MAV_SEVERITY_INFO, note)
            # the step that starts at the first logic instant, or the next one, whichever comes first
            wait = pacer.ahead_wall_s(max(self.fleet.t, float(self._next_logic.min())), now)
            if wait > 0.0:
                select.select([self._poll], [], [], wait)
            ahead = pacer.ahead_wall_s(self.fleet.t, time.monotonic())
            if ahead <= 0.0:   # the periods the wall clock has reached (the one starting now included)
                self._catch_up(1 + int(-ahead * rate))
            self._receive(0.0)

    def _catch_up(self, n_steps: int) -> None:
        """Advance ``n_steps`` control periods in as few cycles as the vehicles' logic instants allow,
        looking at the sockets between two cycles: behind the wall clock (a loaded machine), what comes
        meanwhile is still used within 2 periods on the vehicle's own clock."""
        while n_steps > 0:
            n_steps -= self._cycle(n_steps)
            if n_steps > 0:
                self._receive(0.0)

    def _step(self, n_steps: int) -> None:
        """Advance ``n_steps`` control periods, cycle by cycle, each vehicle's logic when it is due."""
        while n_steps > 0:
            n_steps -= self._cycle(min(n_steps, self.cycle_steps))

    def _cycle(self, steps: int) -> int:
        """The core advanced by up to ``steps`` control periods (not past the first vehicle whose logic is
        due), each vehicle on its setpoint row (re-made only for a vehicle whose logic ran or that was
        sent something); then the shared world (every LOGIC_PERIOD_S) and the logic of the vehicles due.
        Returns the control periods advanced."""
        rate, t = self.rate_hz, self.fleet.t
        # the logic of a vehicle due at time T runs after the step that starts at T (its OUT row's time)
        until_due = 1 + max(0, math.ceil((float(self._next_logic.min()) - t) * rate - 1e-6))
        n = min(steps, until_due)
        for i in np.flatnonzero(self._dirty):
            self._setpoints[i] = self.autopilots[i].vehicle.setpoint_row(t)
        self._dirty[:] = False
        self.fleet.advance_each(n / rate, self._setpoints)
        for ap, rec in zip(self.autopilots, self.ulogs):
            rec.sample(ap)
        t_out = self.fleet.t - 1.0 / rate   # the time of the OUT rows: the last step's start
        due = self._next_logic <= t_out + TIME_EPS_S
        world_due = t_out + TIME_EPS_S >= self._next_world
        if world_due:   # before the vehicles' logic, which passes a stop on to the core
            self._next_world = t_out + LOGIC_PERIOD_S
            for i in self._check_collisions():
                due[i] = True
        due_list = np.flatnonzero(due).tolist()
        if due_list:
            self._logic(due_list, t_out)
        if world_due:
            due_list = sorted(set(due_list) | set(self._send_traffic()))
        if due_list:
            self._send(due_list)
        return n

    def _logic(self, due: list[int], t_out: float) -> None:
        """The Python side of the vehicles ``due``: modes, failsafes, the telemetry due on each link; the
        next time each is due: its next telemetry message, at the latest LOGIC_PERIOD_S on."""
        gcs_active = self.gcs.active
        for i in due:
            self._mark_listened(i, gcs_active)
            ap = self.autopilots[i]
            ap.after_step()
            self._next_logic[i] = ap.next_logic_s(t_out)
        self._dirty[due] = True
        self._flush_rows(due)

    def _mark_listened(self, i: int, gcs_active: bool) -> None:
        """Vehicle i's channels are active while someone listens at the other end of their link."""
        for link in self.links[i]:
            link.channel.active = link.endpoint.active
        self.gcs_channels[i].active = gcs_active

    def _check_collisions(self) -> list[int]:
        """New contacts in the shared world: both vehicles say so (STATUSTEXT, console) and each does
        its SIM_COL_ACTION (1: motors off). Returns the vehicles in a new contact (their logic runs now)."""
        t = self.fleet.t
        touched = []
        radius = self._collision_radii()
        where = world.world_positions(self.cfg.spawn_ned_m, self.fleet.x[:, STATE["pos_ned_m"]])
        for c in self.collisions.update(where, radius):
            for me, other in ((c.a, c.b), (c.b, c.a)):
                ap = self.autopilots[me]
                stop = int(ap.params.get("SIM_COL_ACTION")) == 1 and ap.vehicle.armed
                ap.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                              f"Collision with system {other + 1}, {c.distance_m:.2f} m apart"
                              + ("; motors off" if stop else ""))
                if stop:
                    ap.vehicle.disarm(t, force=True)
                touched.append(me)
        return touched

    def _collision_radii(self) -> np.ndarray:
        """Each vehicle's SIM_COL_RADIUS (read again only after a parameter of some vehicle changed)."""
        changes = sum(ap.params.changes for ap in self.autopilots)
        if changes != self._radii[0]:
            self._radii = (changes, np.array([ap.params.get("SIM_COL_RADIUS") for ap in self.autopilots]))
        return self._radii[1]

    def _send_traffic(self) -> list[int]:
        """Each vehicle whose SIM_ADSB_RATE is due sends every other vehicle as ADSB_VEHICLE on its offboard
        and listening links where a client is (it has sent something: a udpout port nobody listens on is
        not worth N - 1 messages), so a client of one vehicle sees the traffic. Returns the vehicles that
        sent."""
        t = self.fleet.t
        due = []
        for i in np.flatnonzero(t + TIME_EPS_S >= self._next_traffic).tolist():   # (a round with no client
            rate = self.autopilots[i].params.get("SIM_ADSB_RATE")                  # there is skipped too)
            self._next_traffic[i] = t + 1.0 / rate if rate > 0 else math.inf
            if any(self._has_client(link) for link in self.links[i]):
                due.append(i)
        if not due or self.cfg.count < 2:
            return []
        x = self.fleet.x
        yaw = euler_from_quat(x[:, STATE["quat"]])[:, 2]
        fields = world.adsb_fields(world.world_positions(self.cfg.spawn_ned_m, x[:, STATE["pos_ned_m"]]),
                                   x[:, STATE["vel_ned_m_s"]], yaw, self.cfg.origin, np.arange(1, self.cfg.count + 1))
        cls = mavlink.MAVLink_adsb_vehicle_message
        payloads = tlog.encode_payloads(cls, fields, self.cfg.count)
        for i in due:
            others = np.delete(payloads, i, axis=0)
            for link in self.links[i]:
                if self._has_client(link):
                    link.channel.pending += batch_encoder.pack_payloads(cls, others, link.channel.packer.mav)
        return due

    @staticmethod
    def _has_client(link: Link) -> bool:
        return link.channel.active and link.endpoint.heard

    def _flush_rows(self, vehicles: list[int]) -> None:
        """The OUT-row telemetry of ``vehicles`` (those whose logic ran) in one vectorised pass (each about
        its own home)."""
        rows, jobs, owners, contexts = [], [], [], []
        for i in vehicles:
            ap = self.autopilots[i]
            r, j, context = ap.take_rows()
            if not j:
                continue
            first = len(rows)
            rows += r
            contexts += [context] * len(r)
            jobs += [(ch, batch_encoder.Job(job.mav, first + job.row, job.names)) for ch, job in j]
            owners.append((ap, len(j)))
        if not jobs:
            return
        packed = batch_encoder.pack(np.stack(rows), [job for _, job in jobs],
                                    batch_encoder.RowContext.of_vehicles(contexts), BATCHED_STREAMS)
        start = 0
        for ap, k in owners:   # each vehicle's share, its failures counted on it
            part = batch_encoder.Packed(packed.packets[start:start + k])
            ap.rows_sent(part, jobs[start:start + k])
            start += k
        for name, n in packed.failed.items():
            print(f"[{self.fleet.t:10.3f}] cannot send {name} for {n} rows: beyond what the message can carry",
                  flush=True)

    def _receive(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for a datagram on any socket (one select on the epoll set, which is
        readable when any of its sockets is: microsecond timeouts, and no cost per socket), then drain
        every ready socket (up to DATAGRAMS_PER_LOOK datagrams each, so a flood cannot stall the loop;
        the rest waits for the next cycle) and hand its packets, parsed by the channel's Parser, to the
        vehicle it is for. Those vehicles' setpoint rows are re-made before the next control step."""
        if timeout_s > 0.0:
            select.select([self._poll], [], [], timeout_s)
        ready = self._poll.poll(0)
        if not ready:
            return
        touched: set[int] = set()
        for fd, _ in ready:
            ep = self._endpoint_of[fd]
            datagrams = ep.receive(DATAGRAMS_PER_LOOK)
            if ep is self.gcs:
                for data, peer in datagrams:
                    touched |= self._from_gcs(data, peer)
                continue
            i, ch = self._channel_of[ep]
            ap = self.autopilots[i]
            for data, peer in datagrams:
                for k, msg in enumerate(ch.messages(data, peer)):
                    if k == 0:
                        ep.add_peer(peer)
                    ap.handle(msg, ch)
            touched.add(i)
        if touched:
            vehicles = sorted(touched)
            self._dirty[vehicles] = True
            gcs_active = self.gcs.active
            t_out = self.fleet.t - 1.0 / self.rate_hz
            for i in vehicles:   # what came is seen at the next floor instant; a new listener, or a request
                self._mark_listened(i, gcs_active)   # (SET_MESSAGE_INTERVAL, ...), may move a message closer
                self._next_logic[i] = min(self._next_logic[i], self.autopilots[i].next_logic_s(t_out, woken=True))
            self._send(vehicles)

    def _from_gcs(self, data: bytes, peer) -> set[int]:
        """What comes back on the shared socket: to the vehicle addressed, or to all (target 0 or none).
        Returns the vehicles it went to."""
        touched: set[int] = set()
        for msg in self._gcs_in.messages(data, peer):
            target = getattr(msg, "target_system", BROADCAST)
            if target == BROADCAST:
                for ap, ch in zip(self.autopilots, self.gcs_channels):
                    ap.handle(msg, ch)
                touched.update(range(self.cfg.count))
            elif target in self._by_sysid:
                i = target - 1
                self.autopilots[i].handle(msg, self.gcs_channels[i])
                touched.add(i)
        return touched

    def _send(self, vehicles: list[int]) -> None:
        """What ``vehicles`` have waiting: on their own links, on the shared GCS socket (all of them
        together), into the .tlog."""
        if self.signing is not None:
            self.signing.tick(time.time())
        for i in vehicles:
            for link in self.links[i]:
                if link.channel.pending:
                    link.endpoint.send(link.channel.take())
        shared = [p for i in vehicles if (ch := self.gcs_channels[i]).pending for p in ch.take()]
        if shared:
            self.gcs.send(shared)
        if self.tlog is not None:
            time_us = round((self.start_unix_s + self.fleet.t) * 1e6)
            try:
                for i in vehicles:
                    for packet in self.log_channels[i].take():
                        self.tlog.write(packet, time_us)
            except TlogError as e:
                self._log_failed(str(e))

    def _log_failed(self, error: str) -> None:
        """The .tlog cannot be written: stop logging, fly on, say so once (console, every vehicle)."""
        self.log_error = error
        for ap in self.autopilots:
            ap.channels = [ch for ch in ap.channels if ch not in self.log_channels]
        self.log_channels = []
        tlog, self.tlog = self.tlog, None
        try:
            tlog.close()
        except TlogError:
            pass  # what it still held is what could not be written
        for ap in self.autopilots:
            ap.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Logging stopped: {error}; flying on without a log")

    def close(self) -> None:
        for rec in self.ulogs:
            rec.close()
        self._poll.close()
        close_links(self.endpoints, self.tlog)

    def summary(self) -> str:
        wall = time.monotonic() - self._wall_start
        achieved = self.pacer.achieved(self.fleet.t, time.monotonic()) if self.pacer else 0.0
        received = sum(ch.good_packets for ch in self._every_channel())
        sent = sum(ep.sent_datagrams for ep in self.endpoints)
        return (f"tiltsitl serve: {self.cfg.count} vehicles stopped at t = {self.fleet.t:.3f} s after {wall:.1f} s wall, "
                f"speed x{achieved:.2f} (asked x{self.cfg.speed:g}); {received} packets received, {sent} datagrams sent"
                + (f"; log stopped: {self.log_error}" if self.log_error else ""))


def run(args: argparse.Namespace, home_params: dict[str, float]) -> int:
    """``tiltsitl serve --count N``: every check (arguments, spawn file, ports) before anything flies."""
    try:
        cfg = configure(args, home_params)
        af = airframe_mod.load(cfg.airframe_path)
        fleet = core.Fleet.create(af, cfg.params)
        signing = Signing.from_file(cfg.signing_key_path, time.time()) if cfg.signing_key_path else None
    except (ValueError, tomlfile.FileError) as e:
        print(f"tiltsitl serve: {e}", file=sys.stderr)
        return EXIT_USAGE
    try:
        swarm = Swarm(cfg, fleet, signing)
    except OSError as e:
        print(f"tiltsitl serve: cannot open the ports of {cfg.count} vehicles: {e}", file=sys.stderr)
        return EXIT_USAGE
    print(swarm.banner(af.name), flush=True)
    warm_other_kernels()   # the process ends by itself
    run_until_signal(swarm)
    return EXIT_OK
