"""The one serving shell around the simulation and its MAVLink side: 1 to 254 vehicles in one process.

It owns what the rest does not touch: sockets (``endpoint``), the wall clock (``clock.Pacer``), the
.tlog file and the console. Each vehicle has its own Autopilot (modes, setpoints, parameters,
failsafes, its links' sequence numbers) over its own view of one ``core.Fleet``; one
``Fleet.advance_each`` call steps them all, each on its own setpoint row, and the OUT-row telemetry
of all of them is framed in one vectorised pass (``telemetry.batch_encoder``).

Links (``Port``): a socket and the vehicles behind it. One vehicle (``serve``): its ``--endpoint``
URLs, or PX4 SITL's three (``tiltsitl.mavlink.ports``). ``--count N``: PX4's multi-vehicle ports,
each vehicle its offboard and listening socket, and one GCS socket shared by all, where what comes
back goes to the vehicle it is addressed to (target_system), or to all when it is addressed to none.

The loop (``run``), event by event: sleep until the wall clock (x --speed) reaches the next instant at
which some vehicle's logic is due, or a packet comes (``_sleep_s``); advance the core to the wall clock
(``_steps_allowed``: the one place that decides how far simulated time goes), in as few calls as the
vehicles' logic instants allow (between two of them nothing reads the state, and a call costs mostly
per call), looking at the sockets between two calls; then hand what came to its vehicle
(``_dispatch``: every decoded message passes there), at the time it came: a setpoint is used from the
next control period. Each vehicle's Python logic (modes, failsafes, the telemetry due) runs when its next
telemetry message is due, at the latest every LOGIC_PERIOD_S (at rest, REST_PERIOD_S:
``Autopilot.next_logic_s``); the shared world of several vehicles (``world.SharedWorld``) with the logic of
any. From BATCH_MIN_SPEED on, the rows of PACK_WALL_S of wall time are framed in one pass. If the
machine cannot keep up, the console and a STATUSTEXT say so with the speed achieved.
"""

from __future__ import annotations

import itertools
import math
import select
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl import core
from tiltsitl.base.layout import SETPOINT
from tiltsitl.base.params import ROW
from tiltsitl.mavlink import ports
from tiltsitl.mavlink.endpoint import DEFAULT_HOST, UDPIN, UDPOUT, Endpoint, EndpointUrl
from tiltsitl.mavlink.signing import Signing
from tiltsitl.sitl import clock, lockstep, world
from tiltsitl.sitl.clock import Pacer
from tiltsitl.sitl.flight.fleet_logic import IDLE, FleetLogic
from tiltsitl.sitl.kernel_switch import Kernels
from tiltsitl.sitl.lifecycle import READY_LINE, close_links
from tiltsitl.sitl.protocol import streams
from tiltsitl.sitl.protocol.autopilot import Autopilot
from tiltsitl.sitl.protocol.channel import Channel
from tiltsitl.sitl.protocol.logs import LogStore
from tiltsitl.sitl.protocol.params import ParamStore
from tiltsitl.sitl.protocol.replies import BATCHED_STREAMS
from tiltsitl.telemetry import batch_encoder
from tiltsitl.telemetry import messages as telemetry
from tiltsitl.sitl.ulog_recorder import UlogRecorder, path_for
from tiltsitl.telemetry.tlog import TlogError, TlogWriter

LOGIC_PERIOD_S = streams.LOGIC_PERIOD_S
TIME_EPS_S = streams.TIME_EPS_S
# ``_step`` (the first step, tests) goes by cycles of ``cycle_steps``: one control period below x10 at
# 1 kHz, those of CYCLE_WALL_S of wall time in a fast run, at most one period of the fast telemetry.
CYCLE_WALL_S = 2e-4
INPUT_SHARE = 0.5         # behind schedule, the sockets' share of the loop's time (a flood takes no more)
PACKETS_PER_TURN = 8      # packets handled from one socket before the next one's turn
BATCH_MIN_SPEED = 20.0    # from this --speed on, the OUT rows of PACK_WALL_S of wall time are framed in one
PACK_WALL_S = 2e-3        # pass (they leave at most that much later); below, at once
BROADCAST = 0
FLEET_LOGIC_FROM = 2      # from this many vehicles on, the logic's checks run as arrays (flight/fleet_logic.py)


@dataclass(frozen=True)
class ServeConfig:
    params: list[dict[str, float]]                 # per vehicle (MAV_SYS_ID and home included)
    endpoints: tuple[EndpointUrl, ...] = ()        # one vehicle's links; none: PX4's ports of len(params) vehicles
    spawn_ned_m: np.ndarray | None = None          # (count, 3): spawn points, world NED about ``origin``
    speed: float = 1.0
    port_offset: int = 0
    airframe_path: str | None = None
    signing_key_path: str | None = None
    origin: telemetry.Home = telemetry.Home()      # the shared frame's origin (spawn points are about it)
    log_path: str | None = None                    # one .tlog of every vehicle (read_tlog(path, system_id))
    batch_datagrams: bool = False                  # several packets to a UDP datagram (default: one, as PX4)
    ulog_path: str | None = None                   # each vehicle's ULog (ulog_recorder.path_for: FILE-<sysid>.ulg of many)
    logs: tuple[LogStore, ...] = ()                # per vehicle: the log files served over MAVLink (protocol/logs.py)
    lockstep: bool = False                         # one vehicle: a client may hold the clock (lockstep.Gate)
    fleet_logic: bool = True                       # a swarm's checks as arrays (False: per vehicle, as one vehicle's)

    @property
    def count(self) -> int:
        return len(self.params)


def cycle_steps(speed: float, control_rate_hz: float) -> int:
    """Control periods a cycle of ``_step`` may hold (see CYCLE_WALL_S)."""
    return clock.chunk_steps(speed, control_rate_hz, 1, max(1, int(control_rate_hz * LOGIC_PERIOD_S)), CYCLE_WALL_S)


def links(cfg: ServeConfig) -> list[tuple[EndpointUrl, list[int], str]]:
    """(URL, the vehicles behind it, its channels' name) of every socket: one vehicle's named links, or PX4's
    ports (``mavlink.ports``): the GCS port shared by all, then each vehicle's offboard and listening port."""
    if cfg.endpoints:
        return [(url, [0], str(url)) for url in cfg.endpoints]
    off, n = cfg.port_offset, cfg.count
    out = [(EndpointUrl(UDPOUT, DEFAULT_HOST, ports.gcs_port(off)), list(range(n)), "gcs {sysid}")]
    for i in range(n):
        out += [(EndpointUrl(UDPOUT, DEFAULT_HOST, ports.offboard_port(i, off)), [i], "offboard {sysid}"),
                (EndpointUrl(UDPIN, DEFAULT_HOST, ports.listen_port(i, off)), [i], "listen {sysid}")]
    return out


class VehicleView:
    """Vehicle i of a Fleet as a fleet of one (views into its arrays): what one Autopilot flies."""

    def __init__(self, fleet: core.Fleet, i: int):
        self._fleet = fleet
        self.airframe = fleet.airframe
        self.x, self.c, self.row, self.out = (a[i:i + 1] for a in (fleet.x, fleet.c, fleet.row, fleet.out))

    @property
    def t(self) -> float:
        return self._fleet.t


@dataclass(eq=False)   # a socket is itself: hashed by identity
class Port:
    """One socket and the vehicles behind it, each with its channel there. What arrives is parsed by
    ``parser``: the one vehicle's own channel, or, on a socket that several share, one of its own whose
    packets go by target_system."""
    endpoint: Endpoint
    channels: dict[int, Channel]     # vehicle index -> its channel on this socket
    parser: Channel
    unfinished: Iterator | None = field(default=None, repr=False)   # a datagram's packets not yet handled


class Shell:
    """Autopilots over one Fleet, their sockets, log and pacing; ``run()`` until ``request_stop``."""

    def __init__(self, cfg: ServeConfig, fleet: core.Fleet, signing: Signing | None = None,
                 tlog: TlogWriter | None = None, log_error: str | None = None):
        self.cfg, self.fleet, self.signing, self.tlog = cfg, fleet, signing, tlog
        self.log_error = log_error    # why the .tlog stopped (or never started), told once the vehicles have a state
        self.speed = cfg.speed
        self.start_unix_s = time.time()
        n = cfg.count
        self.kernels = Kernels(fleet.row)   # a runtime change that needs another compiled core waits for it
        stores = [ParamStore(fleet.row[i], cfg.params[i], self.kernels) for i in range(n)]
        sysids = [int(store.get("MAV_SYS_ID")) for store in stores]
        self.ports: list[Port] = []
        try:
            self._open_ports(cfg, sysids, streams.link_rates_hz(cfg.speed))
        except OSError:
            self.close()
            raise
        self.log_channels = [Channel(f"log {sysid}", streams.DEFAULT_RATE_HZ, sysid) if tlog is not None else None
                             for sysid in sysids]
        views = [VehicleView(fleet, i) for i in range(n)]
        self.ulogs = [UlogRecorder(path_for(cfg.ulog_path, sysids[i], n), stores[i], views[i]) if cfg.ulog_path else None
                      for i in range(n)]
        self._own: list[list[Port]] = [[] for _ in range(n)]   # per vehicle: the sockets it alone is behind
        self._shared = [port for port in self.ports if len(port.channels) > 1]
        for port in self.ports:
            if len(port.channels) == 1:
                self._own[next(iter(port.channels))].append(port)
        self.autopilots = [
            Autopilot(views[i], stores[i],
                      [port.channels[i] for port in self.ports if i in port.channels]
                      + ([self.log_channels[i]] if tlog is not None else []) + ([self.ulogs[i]] if self.ulogs[i] else []),
                      start_unix_s=self.start_unix_s, console=self._console_of(sysids[i])) for i in range(n)]
        for i, ap in enumerate(self.autopilots):
            if cfg.logs:
                ap.logs.store = cfg.logs[i]
            ap.signing = signing
            ap.defer_rows = True        # every vehicle's rows are framed together (_flush_rows)
            ap.vehicle.failsafes.link_time_scale = max(1.0, cfg.speed)   # GCS heartbeats come once a wall second
        if n >= FLEET_LOGIC_FROM:      # streams asked vehicle by vehicle share one phase (streams.Schedule)
            grid = streams.PhaseGrid()
            for ch in self._network_channels():
                ch.schedule.grid = grid
        if signing is not None:        # every network link (the .tlog is not a link, and stays unsigned)
            for ch in self._network_channels():
                ch.use_signing(signing)
        self.by_sysid = {ap.system_id: i for i, ap in enumerate(self.autopilots)}
        self._port_of = {port.endpoint.fileno(): port for port in self.ports}
        self._poll = select.epoll()     # every socket: one select on it waits for all (microsecond timeouts)
        for fd in self._port_of:
            self._poll.register(fd, select.EPOLLIN)
        self.rate_hz = float(fleet.row[0, ROW.CTL_RATE_HZ])
        self.cycle_steps = cycle_steps(cfg.speed, self.rate_hz)
        self.world = world.SharedWorld(cfg.spawn_ned_m, cfg.origin) if n > 1 else None
        self.logic = FleetLogic(self.autopilots, fleet.out) if n >= FLEET_LOGIC_FROM and cfg.fleet_logic else None
        self._setpoints = np.zeros((n, SETPOINT.size))
        self._dirty = np.ones(n, dtype=bool)      # whose setpoint row must be made again
        self._next_logic = np.zeros(n)            # OUT-row time at which each vehicle's logic is due
        self._unflushed: set[int] = set()         # vehicles whose OUT rows wait for _flush_rows
        self._busy: set[Port] = set()             # sockets with a datagram's packets not yet handled
        self._cycle_wall_s = 0.0                  # the wall time the last cycle took
        self._rows_flushed = time.monotonic()
        self.pacer: Pacer | None = None
        # --lockstep: the clock gate (None: paced by --speed alone); the autopilot answers LOCKSTEP_COMMAND with it
        self.lockstep = lockstep.Gate(lambda: stores[0].get("SIM_LOCKSTEP_TO")) if cfg.lockstep else None
        self.autopilot.lockstep = self.lockstep
        self._stop = False
        self._wall_start = time.monotonic()

    def _open_ports(self, cfg: ServeConfig, sysids: list[int], rates: dict) -> None:
        for url, vehicles, name in links(cfg):
            channels = {i: Channel(name.format(sysid=sysids[i]), rates, sysids[i]) for i in vehicles}
            parser = channels[vehicles[0]] if len(vehicles) == 1 else Channel("gcs-in", {}, 0)
            try:
                endpoint = Endpoint(url, cfg.batch_datagrams)
            except OSError as e:
                raise OSError(e.errno, f"{url}: {e.strerror}") from e
            self.ports.append(Port(endpoint, channels, parser))

    def _network_channels(self) -> Iterator[Channel]:
        for port in self.ports:
            yield from port.channels.values()
            if len(port.channels) > 1:
                yield port.parser

    def _console_of(self, sysid: int):
        who = f"vehicle {sysid}: " if self.cfg.count > 1 else ""
        return lambda text: print(f"[{self.fleet.t:10.3f}] {who}{text}", flush=True)

    @property
    def autopilot(self) -> Autopilot:
        """The first vehicle (the only one of a single ``serve``)."""
        return self.autopilots[0]

    @property
    def received_packets(self) -> int:
        """Good packets received on the links (each channel counts them, dropped parsers' included)."""
        return sum(ch.good_packets for ch in self._network_channels())

    def request_stop(self, *_signal) -> None:
        self._stop = True

    def banner(self, airframe_name: str) -> str:
        n, off, ap = self.cfg.count, self.cfg.port_offset, self.autopilot
        who = f"system {ap.system_id}" if n == 1 else f"{n} vehicles (systems 1..{n})"
        lines = [f"tiltsitl serve: {who}, airframe {airframe_name!r}, control {self.rate_hz:g} Hz, speed x{self.speed:g}"]
        if self.cfg.endpoints:
            lines += [f"  {port.endpoint.describe()}" for port in self.ports]
        else:
            lines += [f"  every vehicle sends to udpout:{DEFAULT_HOST}:{ports.gcs_port(off)} (one socket; replies by "
                      "target system)",
                      f"  vehicle i (0-based) sends to {DEFAULT_HOST}:{ports.offboard_port(0, off)}+i (from i = "
                      f"{ports.PX4_SHARED_FROM}: {ports.offboard_port(ports.PX4_SHARED_FROM, off)}) and listens on "
                      f"{DEFAULT_HOST}:{ports.listen_port(0, off)}+i"]
        if self.tlog is not None:
            lines.append(f"  logging {'every vehicle ' if n > 1 else ''}to {self.cfg.log_path}")
        if self.lockstep is not None:
            lines.append("  lockstep: a client holding the clock (LOCKSTEP_COMMAND) paces the simulation")
        if self.signing is not None:
            lines.append("  MAVLink 2 signing: everything sent is signed; packets not correctly signed are dropped")
        lines.append(f"  {READY_LINE}")  # the launcher waits for this line
        return "\n".join(lines)

    # --- the loop ---------------------------------------------------------------------------------

    def run(self) -> None:
        unopened = self.log_error   # a log that could not be opened: told once the vehicles have a state
        self._step(1)   # the OUT rows describe the vehicles from here on (a log failing on it is told by _send)
        if unopened:
            self._log_failed(unopened)
        self.pacer = Pacer(self.speed, time.monotonic(), self.fleet.t)
        while not self._stop:
            now = time.monotonic()
            held = self.lockstep is not None and lockstep.turn(self, now)   # (a release re-anchors self.pacer)
            note = None if held else self.pacer.check(self.fleet.t, now)
            if note:
                for ap in self.autopilots:
                    ap.statustext(mavlink.MAV_SEVERITY_WARNING if self.pacer.lagging else mavlink.MAV_SEVERITY_INFO,
                                  note)
                self._send(list(range(len(self.autopilots))))   # now, not at each vehicle's next logic instant
            wait_s = self._sleep_s(now)
            if wait_s > 0.0 and not self._busy:   # (packets of a datagram still to handle: no sleep)
                if self._unflushed and now + wait_s - self._rows_flushed >= PACK_WALL_S:
                    self._send([], flush=True)   # a fast run's rows leave before a wait past PACK_WALL_S
                select.select([self._poll], [], [], wait_s)
            steps = self._steps_allowed(time.monotonic())
            if steps > 0:
                self._catch_up(steps, look=not held)
            self._receive(0.0)

    def _held(self) -> bool:
        return self.lockstep is not None and self.lockstep.held

    def _sleep_s(self, now: float) -> float:
        """Wall seconds until the step that starts at the first logic instant, or the next step, is due;
        while a lockstep client holds the clock, none while it grants a step, else a wait for its answer
        (lockstep.WAIT_WALL_S at most: a packet ends it at once)."""
        if self._held():
            return 0.0 if self._steps_allowed(now) > 0 else lockstep.WAIT_WALL_S
        return self.pacer.ahead_wall_s(max(self.fleet.t, float(self._next_logic.min())), now)

    def _steps_allowed(self, now: float) -> int:
        """How far simulated time may advance now, in control periods: those the wall clock (x --speed)
        has reached, the one starting now included; 0 while it is ahead. While a lockstep client holds the
        clock: those it has granted, up to its next setpoint's time (``lockstep.Gate.steps``)."""
        if self._held():
            t = self.fleet.t
            return self.lockstep.steps(t, self.rate_hz, lockstep.logic_steps(t, self.rate_hz,
                                                                             float(self._next_logic.min())))
        ahead = self.pacer.ahead_wall_s(self.fleet.t, now)
        return 1 + int(-ahead * self.rate_hz * self.speed) if ahead <= 0.0 else 0

    def _catch_up(self, n_steps: int, look: bool = True) -> None:
        """Advance ``n_steps`` control periods in as few cycles as the vehicles' logic instants allow,
        looking at the sockets between two cycles (``look``): behind the wall clock (a loaded machine), what
        comes meanwhile is still used within 2 periods on the vehicle's own clock. (Under a lockstep holder
        no look: the steps granted run as granted, its next setpoints are handled at their time.) A look that
        hands the clock to a lockstep client ends the catch-up: from the take on only its grants move the
        clock (run on, the vehicle would leave the take's time, that its ACK names, behind unanswered)."""
        while n_steps > 0 and not self._stop:
            n_steps -= self._cycle(n_steps)
            if n_steps > 0 and look:
                self._receive(0.0)
                if self._held():
                    return

    def _step(self, n_steps: int) -> None:
        """Advance ``n_steps`` control periods, cycle by cycle, each vehicle's logic when it is due."""
        while n_steps > 0:
            n_steps -= self._cycle(min(n_steps, self.cycle_steps))

    def _cycle(self, steps: int) -> int:
        """The core advanced by up to ``steps`` control periods (not past the first vehicle whose logic is
        due), each vehicle on its setpoint row (made again only for a vehicle whose logic ran or that was
        sent something); then the shared world and the logic of the vehicles due. Returns the periods."""
        rate, t, started = self.rate_hz, self.fleet.t, time.monotonic()
        # the logic of a vehicle due at time T runs after the step that starts at T (its OUT row's time)
        until_due = 1 + max(0, math.ceil((min(float(self._next_logic.min()), self._next_sample_s()) - t) * rate - 1e-6))
        n = min(steps, until_due)
        for i in np.flatnonzero(self._dirty):
            self._setpoints[i] = self.autopilots[i].vehicle.setpoint_row(t)
        self._dirty[:] = False
        self.fleet.advance_each(n / rate, self._setpoints)
        t_out = self.fleet.t - 1.0 / rate   # the time of the OUT rows: the last step's start
        due = self._next_logic <= t_out + TIME_EPS_S
        world_due = self.world is not None and self.world.due(t_out)
        if world_due:   # before the vehicles' logic, which passes a stop on to the core
            touched = self.world.contacts(self.fleet.x, self.autopilots, self.fleet.t)
            due[touched] = True
            if self.logic:
                self.logic.stale[touched] = True
        due_list = np.flatnonzero(due).tolist()
        # the fleet's checks as arrays (flight/fleet_logic.py): a quiet vehicle's logic is its telemetry alone
        quiet = self.logic.quiet(np.array(due_list, dtype=int), self.fleet.t, t_out).tolist() if self.logic else ()
        for i, q in itertools.zip_longest(due_list, quiet):   # modes, failsafes, the telemetry due; next due
            if q == IDLE:   # quiet, and no telemetry due: nothing to run until the next instant
                self._next_logic[i] = self.logic.next_logic_s(i, t_out)
                continue
            self._mark_listened(i)
            ap = self.autopilots[i]
            if q:
                ap.after_quiet_step()
            else:
                ap.after_step()
            if self.logic:
                self.logic.ran(i, full=not q)
            self._next_logic[i] = ap.next_logic_s(t_out)
        self._dirty[due_list] = True
        self._unflushed.update(due_list)
        if world_due:
            due_list = sorted(set(due_list) | set(self.world.traffic(self.fleet.x, self.autopilots, self._clients,
                                                                     self.fleet.t)))
        if due_list:
            self._send(due_list)
        for ap, rec in zip(self.autopilots, self.ulogs):   # (after the send: what it says follows the rows)
            if rec is not None:
                rec.sample(ap)
        self._cycle_wall_s = time.monotonic() - started
        return n

    def _next_sample_s(self) -> float:
        """The OUT-row time at which some vehicle's ULog takes its next row (inf: no ULog)."""
        return min((rec.next_sample_s for rec in self.ulogs if rec is not None), default=math.inf)

    def _clients(self, i: int) -> list[Channel]:
        """Vehicle i's channels on its own sockets where a client is (it has sent something there)."""
        return [ch for port in self._own[i] if (ch := port.channels[i]).active and port.endpoint.heard]

    def _mark_listened(self, i: int) -> None:
        """Vehicle i's channels are active while someone listens at the other end of their link."""
        for port in self._own[i]:
            port.channels[i].active = port.endpoint.active
        for port in self._shared:
            port.channels[i].active = port.endpoint.active

    def _flush_rows(self) -> None:
        """The OUT-row telemetry waiting, of every vehicle, in one vectorised pass (each about its home)."""
        rows, jobs, owners, contexts = [], [], [], []
        for i in sorted(self._unflushed):
            ap = self.autopilots[i]
            r, j, context = ap.take_rows()
            if not j:
                continue
            first = len(rows)
            rows += r
            contexts += [context] * len(r)
            jobs += [(ch, batch_encoder.Job(job.mav, first + job.row, job.names)) for ch, job in j]
            owners.append((ap, len(j)))
        self._unflushed.clear()
        if jobs:
            self._pack(rows, jobs, owners, contexts)
        self._rows_flushed = time.monotonic()   # (after the pass: a slow pass does not shorten the next batch)

    def _pack(self, rows: list, jobs: list, owners: list, contexts: list) -> None:
        packed = batch_encoder.pack(np.stack(rows), [job for _, job in jobs],
                                    batch_encoder.RowContext.of_vehicles(contexts), BATCHED_STREAMS)
        start = 0
        for ap, k in owners:   # each vehicle's share (what failed is counted on the vehicle when it is the only one)
            ap.rows_sent(batch_encoder.Packed(packed.packets[start:start + k], packed.failed if len(owners) == 1 else {}),
                         jobs[start:start + k])
            start += k
        if len(owners) > 1:
            for name, n in packed.failed.items():
                print(f"[{self.fleet.t:10.3f}] cannot send {name} for {n} rows: beyond what the message can carry",
                      flush=True)

    # --- the sockets --------------------------------------------------------------------------------

    def _receive(self, timeout_s: float) -> None:
        """Handle what the sockets hold, waiting up to timeout_s for the first datagram. Handling goes
        on, packet by packet, until timeout_s is over, while the next step is not yet due, or, behind
        schedule, for as long as INPUT_SHARE of the loop's time (the last cycle's wall time, at least two
        control periods' at --speed), each ready socket at least one turn: a flood never stalls the loop (the rest of a datagram waits for the next look,
        the socket holds what comes after, and beyond the socket's buffer the kernel drops it, as UDP
        does), and the sockets take turns, so one flooded link does not starve another. The vehicles sent
        something are seen at their next floor instant (a request may move a message closer), their
        setpoint rows made again before the next step."""
        start = time.monotonic()
        busy = list(self._busy)
        if timeout_s > 0.0 and not busy:
            select.select([self._poll], [], [], timeout_s)
        ready = self._poll.poll(0)
        if not (busy or ready):
            return
        now = time.monotonic()
        step_due = now + self.pacer.ahead_wall_s(self.fleet.t, now) if self.pacer else now   # (ahead: later)
        share_s = max(2.0 / (self.rate_hz * self.speed), self._cycle_wall_s / (1.0 - INPUT_SHARE)) * INPUT_SHARE
        deadline = max(start + timeout_s, step_due, now + share_s)
        touched: set[int] = set()
        waiting = list(dict.fromkeys(busy + [self._port_of[fd] for fd, _ in ready]))
        turns = 0
        while waiting and (turns == 0 or time.monotonic() < deadline):   # every socket ready has one turn
            # a whole first turn (PACKETS_PER_TURN): what came together is handled at one simulated time (a
            # GCS's burst of SET_MESSAGE_INTERVALs to a swarm gives its streams one phase, not one per packet)
            waiting = [port for port in waiting if self._take_turn(port, deadline if turns else math.inf, touched)]
            turns += 1
        if touched:
            self.woken(sorted(touched))

    def woken(self, vehicles: list[int]) -> None:
        """``vehicles`` were handed something: seen at their next floor instant (a request may move a
        message closer), their setpoint rows made again before the next step, their replies sent."""
        self._dirty[vehicles] = True
        if self.logic:   # what it was handed may change anything of its logic: its per-vehicle path next
            self.logic.stale[vehicles] = True
        t_out = self.fleet.t - 1.0 / self.rate_hz
        for i in vehicles:
            self._mark_listened(i)
            self._next_logic[i] = min(self._next_logic[i], self.autopilots[i].next_logic_s(t_out, woken=True))
        self._send(vehicles)

    def _take_turn(self, port: Port, deadline: float, touched: set[int]) -> bool:
        """Handle up to PACKETS_PER_TURN packets from ``port`` (before ``deadline``); False once its
        socket is empty."""
        for _ in range(PACKETS_PER_TURN):
            if port.unfinished is None:
                got = port.endpoint.receive(1)
                if not got:
                    return False
                port.unfinished = self._packets(port, *got[0])
                self._busy.add(port)
            msg = next(port.unfinished, None)
            if msg is None:
                port.unfinished = None
                self._busy.discard(port)
            else:
                touched.update(self._dispatch(msg, port))
            if time.monotonic() >= deadline:
                break
        return True

    @staticmethod
    def _packets(port: Port, data: bytes, peer) -> Iterator:
        """The good packets of one datagram; a peer that sends one is answered from then on."""
        for k, msg in enumerate(port.parser.messages(data, peer)):
            if k == 0:
                port.endpoint.add_peer(peer)
            yield msg

    def _dispatch(self, msg, port: Port) -> list[int]:
        """Every decoded message comes through here: to the one vehicle behind its socket, or on a shared
        socket to the vehicle it addresses (target_system), to all when it addresses none. Returns them."""
        vehicles = list(port.channels)
        if len(vehicles) > 1:
            target = getattr(msg, "target_system", BROADCAST)
            if target != BROADCAST:
                vehicles = [self.by_sysid[target]] if target in self.by_sysid else []
        gate = self.lockstep   # (one vehicle): a timed setpoint of the lockstep holder waits for its time
        for i in vehicles:
            if gate is None or not gate.offer(msg, port.channels[i], time.monotonic()):
                self.autopilots[i].handle(msg, port.channels[i])
        return vehicles

    def _send(self, vehicles: list[int], flush: bool = False) -> None:
        """What ``vehicles`` have waiting: their OUT rows framed (below BATCH_MIN_SPEED at once, else every
        PACK_WALL_S, or ``flush``), then on their links (a shared socket's in one call), into the .tlog."""
        if self.signing is not None:
            self.signing.tick(time.time())
        if self._unflushed and (flush or self.speed < BATCH_MIN_SPEED
                                or time.monotonic() - self._rows_flushed >= PACK_WALL_S):
            vehicles = sorted(set(vehicles) | self._unflushed)
            self._flush_rows()
        for i in vehicles:
            for port in self._own[i]:
                if port.channels[i].pending:
                    port.endpoint.send(port.channels[i].take())
        for port in self._shared:
            packets = [p for i in vehicles if (ch := port.channels[i]).pending for p in ch.take()]
            if packets:
                port.endpoint.send(packets)
        self._write_logs(vehicles)

    def _write_logs(self, vehicles: list[int]) -> None:
        """Each vehicle's log channel into the .tlog (the one place a vehicle's log is written)."""
        if self.tlog is None:
            return
        time_us = round((self.start_unix_s + self.fleet.t) * 1e6)
        try:
            for i in vehicles:
                for packet in self.log_channels[i].take():
                    self.tlog.write(packet, time_us)
        except TlogError as e:
            self._log_failed(str(e))

    def _log_failed(self, error: str) -> None:
        """The .tlog cannot be written (a full disk, a path that cannot be created): stop logging, fly on,
        and say so once (console and STATUSTEXT, every vehicle)."""
        self.log_error = error
        for ap, log in zip(self.autopilots, self.log_channels):
            if log in ap.channels:
                ap.channels.remove(log)
        self.log_channels = [None] * self.cfg.count
        tlog, self.tlog = self.tlog, None
        if tlog is not None:
            try:
                tlog.close()
            except TlogError:
                pass  # the data it still held is what could not be written
        for ap in self.autopilots:
            ap.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Logging stopped: {error}; flying on without a log")

    def close(self) -> None:
        for rec in getattr(self, "ulogs", ()):
            if rec is not None:
                rec.close()
        if hasattr(self, "_poll"):
            self._poll.close()
        close_links([port.endpoint for port in self.ports], self.tlog)

    def summary(self) -> str:
        wall = time.monotonic() - self._wall_start
        achieved = self.pacer.achieved(self.fleet.t, time.monotonic()) if self.pacer else 0.0
        sent = sum(port.endpoint.sent_datagrams for port in self.ports)
        errors = sum(ap.decode_errors for ap in self.autopilots)
        who = f"{self.cfg.count} vehicles " if self.cfg.count > 1 else ""
        return (f"tiltsitl serve: {who}stopped at t = {self.fleet.t:.3f} s after {wall:.1f} s wall, speed x{achieved:.2f} "
                f"(asked x{self.speed:g}); {self.received_packets} packets received, {errors} decode errors, "
                f"{sent} datagrams sent"
                + (f"; signing dropped {self.signing.total_dropped} packets ({self.signing.describe()})"
                   if self.signing else "")
                + (f"; log stopped: {self.log_error}" if self.log_error else ""))
