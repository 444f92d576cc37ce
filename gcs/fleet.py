"""``tilt-gcs fly MISSION --vehicles 1-3,7 [--vary NAME=START:STOP] [--signing-key FILE]``: one mission flown by
several vehicles of a running swarm (``tiltsitl serve --count N``) at once, and one report comparing them; or
``tilt-gcs fly PLAN.plan --vehicles 1-50``: a QGroundControl flight plan uploaded to and flown by each vehicle
(``plan_flight.fly_plan`` on a thread per vehicle), each relative to its own home (``plan.moved``: the plan as
laid out about its plannedHomePosition, or the first vehicle's home, placed about each vehicle's HOME_POSITION),
and the items each reached (``DIR/fleet_plan.json``, ``DIR/v<id>/plan_report.json``). A vehicle that refuses
the plan is named with its reason; the others fly. With ``--signing-key`` every link is signed (a link id per
vehicle), as ``tiltsitl serve --count N --signing-key FILE`` expects.

Where each vehicle flies: the mission's poses are in each vehicle's own local NED frame, whose origin
is its spawn point (as PX4's multi-vehicle SITL and ``tiltsitl serve --count`` set it up), so the
mission is an offset from every vehicle's start and the swarm flies it side by side, as a
multi-vehicle mission is planned per vehicle in PX4.

The links: vehicle k (system id k) is reached on its own listening port (``swarm.listen_port(k - 1,
--port-offset)``), which answers the address that writes to it, so every vehicle has a link of its
own (any number of vehicles, also past the ten offboard ports PX4 gives out). Each vehicle is flown
by the single-vehicle ``fly.Flight`` on a thread of its own, as if ``tilt-gcs fly`` ran once per
vehicle: the same parameter set (every echo checked), arm, OFFBOARD, reset, reference, land.

``--vary NAME=START:STOP`` spreads a parameter linearly over the vehicles in the order given
(``sweep``'s parser checks the name and both ends against the registry): vehicle j of n gets START +
(STOP - START) j / (n - 1), set by PARAM_SET before it arms, as the run's own parameters are.

Before any vehicle arms: the vehicle list and every ``--vary`` are checked, and every vehicle must
answer (a HEARTBEAT of the expected system id within --timeout); otherwise exit 2 and nothing flies.

Output: ``DIR/v<system id>/`` per vehicle what ``tilt-gcs fly`` writes for one (``flight.tlog``, the
record of that vehicle's link, ``metrics.json``, figures); ``DIR/report.html`` and ``DIR/fleet.json``
the comparison (``report.write_fleet_report``). One log per vehicle, not one of all: each is exactly
one link's record, readable by ``tilt-gcs report`` as it stands, and carries that vehicle's own
mission-start marker (a single log would hold one marker per vehicle under the same run name);
``tiltsitl serve --count N --log FILE`` writes the one log of every vehicle, which ``tilt-gcs report``
splits by system id.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs import fly, plan_flight, report
from gcs.fly import PLAN_SUFFIXES, PROGRESS_PERIOD_S, Flight, FlownRun, FlyOptions
from gcs.link import CommandFailed, Link, LinkError, ParamRefused
from gcs.plan import MissionRefused, Plan, PlanError, moved, read_plan
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from tiltsitl.base.params import ParamError
from tiltsitl.base.tomlfile import FileError
from tiltsitl.mavlink.endpoint import DEFAULT_HOST
from tiltsitl.reference import mission as mission_mod
from tiltsitl.mavlink.ports import MAX_COUNT, listen_port
from tiltsitl.mavlink.signing import Signing, SigningError
from tiltsitl.sweep.variation import SweepError, check_distinct, parse_variation

HEARTBEAT_POLL_S = 0.01       # per link and round while waiting for every vehicle's first heartbeat
BOARD_PERIOD_S = 2.0          # progress board period when stderr is not a terminal (a log file)
JOIN_SLICE_S = PROGRESS_PERIOD_S


class FleetError(ValueError):
    """A vehicle list, a --vary or a vehicle that cannot be flown as asked; the text says which."""


# --- pure parts ----------------------------------------------------------------------------------

def parse_vehicles(text: str) -> list[int]:
    """'1-3,7' -> [1, 2, 3, 7]: system ids (1..MAX_COUNT), ranges inclusive, in the order given, each once."""
    ids: list[int] = []
    for part in text.split(","):
        part = part.strip()
        first, dash, last = part.partition("-")
        if not first.strip().isdigit() or (dash and not last.strip().isdigit()):
            raise FleetError(f"--vehicles {text!r}: {part!r} is not a system id or a range FIRST-LAST "
                             f"(e.g. 1-3,7)")
        lo, hi = int(first), int(last) if dash else int(first)
        if hi < lo:
            raise FleetError(f"--vehicles {text!r}: the range {part!r} runs backwards")
        if lo < 1 or hi > MAX_COUNT:
            raise FleetError(f"--vehicles {text!r}: system ids of a swarm are 1..{MAX_COUNT}, got {part!r}")
        for k in range(lo, hi + 1):
            if k in ids:
                raise FleetError(f"--vehicles {text!r}: vehicle {k} named twice")
            ids.append(k)
    return ids


def vary_values(specs: list[str], count: int) -> dict[str, np.ndarray]:
    """Each ``NAME=START:STOP`` -> its ``count`` values, linear from START to STOP (one per vehicle),
    checked as ``tiltsitl sweep --vary`` checks its ranges (COUNT: the number of vehicles)."""
    variations = []
    for spec in specs:
        _, sep, rng = spec.partition("=")
        if not sep or rng.count(":") != 1:
            raise FleetError(f"--vary {spec!r}: expected NAME=START:STOP (spread over the {count} vehicles)")
        try:
            variations.append(parse_variation(f"{spec}:{count}"))
        except SweepError as e:
            if count == 1 and "COUNT" in str(e):
                raise FleetError(f"--vary {spec!r}: one vehicle takes one value: START must equal STOP") from None
            raise FleetError(str(e).replace(repr(f"{spec}:{count}"), repr(spec))) from None
    try:
        check_distinct(variations)
    except SweepError as e:
        raise FleetError(str(e)) from None
    return {v.name: v.grid_values() for v in variations}


def vehicle_params(values: dict[str, np.ndarray], j: int) -> dict[str, float]:
    """What --vary gives vehicle j (0-based in the list)."""
    return {name: float(v[j]) for name, v in values.items()}


def vehicle_mission(mission, params: dict[str, float]):
    """``mission`` with ``params`` over every run's own (the run flies them, PARAM_SET before arming)."""
    return dataclasses.replace(mission, runs=[dataclasses.replace(r, params={**r.params, **params})
                                              for r in mission.runs])


def vehicle_url(system_id: int, port_offset: int = 0, host: str = DEFAULT_HOST) -> str:
    """The pymavlink URL of vehicle ``system_id``'s listening port (it answers the address writing to it)."""
    return f"udpout:{host}:{listen_port(system_id - 1, port_offset)}"


def board_lines(lines: dict[int, str]) -> list[str]:
    """The progress board: a line per vehicle, its latest progress or message."""
    return [f"vehicle {k:>3}: {text}" for k, text in lines.items()]


# --- the imperative shell --------------------------------------------------------------------------

class Stopped(KeyboardInterrupt):
    """Raised once in a vehicle's thread when the fleet is interrupted: the flight aborts (lands)."""


class FleetLink(Link):
    """A vehicle's Link that raises Stopped once, at its next poll, after ``stop`` is set (Ctrl-C in
    the main thread), so that vehicle's Flight aborts and lands as a single ``tilt-gcs fly`` does."""

    stop: threading.Event | None = None
    _stopped = False

    def poll(self, timeout_s: float = 0.0) -> list:
        if self.stop is not None and self.stop.is_set() and not self._stopped:
            self._stopped = True
            raise Stopped
        return super().poll(timeout_s)


class Progress:
    """One vehicle's progress stream (a file for ``Flight``): keeps the latest line, for the board."""

    def __init__(self, system_id: int, lines: dict[int, str], lock: threading.Lock):
        self.system_id, self.lines, self.lock = system_id, lines, lock

    def write(self, text: str) -> int:
        line = text.replace("\r", "\n").strip().splitlines()
        if line:
            with self.lock:
                self.lines[self.system_id] = line[-1].strip()
        return len(text)

    def flush(self) -> None:
        pass


class SwarmFlight(Flight):
    """``Flight`` of one vehicle of the fleet: its --vary values are sent whenever the run's parameters
    are, also when the vehicle has them already, so every vehicle's echo is checked and in its log."""

    def __init__(self, *args, varied: dict[str, float], **kw):
        super().__init__(*args, **kw)
        self.varied = varied

    def set_params(self, wanted: dict[str, float], keep=None, exact: bool = False) -> None:
        super().set_params(wanted, keep, exact=exact)
        for name, value in self.varied.items():
            if wanted.get(name) == value:   # the run's set (an approach first sets the defaults)
                self.link.set_param(name, value, on_poll=keep)


@dataclass
class VehicleFlight:
    system_id: int
    params: dict[str, float]
    link: FleetLink
    flight: SwarmFlight
    results: list[FlownRun] | None = None
    error: BaseException | None = None
    thread: threading.Thread | None = None

    @property
    def progress(self) -> Progress:
        return self.flight.progress

    def run(self, only: list[str] | None) -> None:
        try:
            self.results = self.flight.fly(only)
        except BaseException as e:  # noqa: BLE001 - handed to the main thread, which reports it
            self.error = e


@dataclass
class PlanVehicle:
    """One vehicle flying a flight plan (``plan_flight.fly_plan``) already laid out about its home."""
    system_id: int
    link: FleetLink
    plan: Plan
    out: Path
    timeout_s: float
    progress: Progress
    report: dict | None = None
    error: BaseException | None = None
    thread: threading.Thread | None = None

    def run(self, only: list[str] | None) -> None:
        try:
            self.report = plan_flight.fly_plan(self.link, self.plan, self.out, heartbeat_timeout_s=self.timeout_s,
                                               flight_timeout_s=plan_flight.FLIGHT_TIMEOUT_S, progress=self.progress)
        except BaseException as e:  # noqa: BLE001 - handed to the main thread, which reports it
            self.error = e


def open_links(ids: list[int], port_offset: int, signing_key: str | None = None) -> dict[int, FleetLink]:
    """A link per vehicle; with ``signing_key`` each signed with a link id of its own (MAVLink 2 signing keeps a
    timestamp per link id, sender system and component: one GCS with many links would replay otherwise)."""
    links: dict[int, FleetLink] = {}
    try:
        for k in ids:
            signing = Signing.from_file(signing_key, time.time(), link_id=k % 256) if signing_key else None
            links[k] = FleetLink.open(vehicle_url(k, port_offset), signing=signing)
    except LinkError:
        close_links(links.values())
        raise
    return links


def close_links(links) -> None:
    for link in links:
        link.close()


def wait_for_vehicles(links: dict[int, FleetLink], timeout_s: float, port_offset: int) -> None:
    """Every vehicle's first HEARTBEAT, all waited for at once; FleetError naming those that did not
    answer, or that answered with another system id (another swarm, another --port-offset)."""
    deadline = time.monotonic() + timeout_s
    waiting = dict(links)
    while waiting and time.monotonic() < deadline:
        for k, link in list(waiting.items()):
            link.poll(HEARTBEAT_POLL_S)
            if link.state.heartbeat_wall_s is not None:
                del waiting[k]
    wrong = {k: link.state.system_id for k, link in links.items()
             if k not in waiting and link.state.system_id != k}
    if waiting:
        ports = ", ".join(f"{k} ({DEFAULT_HOST}:{listen_port(k - 1, port_offset)})" for k in waiting)
        raise FleetError(f"no heartbeat within {timeout_s:g} s from vehicle{'s' * (len(waiting) > 1)} {ports}: "
                         f"is the swarm running with --count {max(waiting)} or more and --port-offset {port_offset}?")
    if wrong:
        raise FleetError("; ".join(f"the vehicle on {DEFAULT_HOST}:{listen_port(k - 1, port_offset)} is system "
                                   f"{got}, not {k}" for k, got in wrong.items())
                         + f" (is --port-offset {port_offset} the swarm's?)")


def fly_fleet(vehicles: list[VehicleFlight], only: list[str] | None, progress=sys.stderr,
              stop: threading.Event | None = None) -> None:
    """Fly every vehicle on a thread of its own; show the board until all are done. Ctrl-C: every
    vehicle aborts (lands) before KeyboardInterrupt goes on."""
    stop = stop or threading.Event()
    for v in vehicles:
        v.link.stop = stop
        v.thread = threading.Thread(target=v.run, args=(only,), name=f"vehicle {v.system_id}", daemon=True)
        v.thread.start()
    board = Board(progress, vehicles[0].progress.lines, vehicles[0].progress.lock)
    try:
        while any(v.thread.is_alive() for v in vehicles):
            for v in vehicles:
                v.thread.join(JOIN_SLICE_S / len(vehicles))
            board.show()
    except KeyboardInterrupt:
        stop.set()
        for v in vehicles:
            v.thread.join()
        raise
    finally:
        board.show(final=True)


class Board:
    """The progress of every vehicle: redrawn in place on a terminal, printed every BOARD_PERIOD_S otherwise."""

    def __init__(self, stream, lines: dict[int, str], lock: threading.Lock):
        self.stream, self.lines, self.lock = stream, lines, lock
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.period_s = PROGRESS_PERIOD_S if self.tty else BOARD_PERIOD_S
        self._shown, self._drawn = -math.inf, 0

    def show(self, final: bool = False) -> None:
        now = time.monotonic()
        if not final and now - self._shown < self.period_s:
            return
        self._shown = now
        with self.lock:
            text = board_lines(dict(sorted(self.lines.items())))
        up = f"\x1b[{self._drawn}F" if self.tty and self._drawn else ""
        clear = "\x1b[K" if self.tty else ""
        print(up + "\n".join(line + clear for line in text), file=self.stream, flush=True)
        self._drawn = len(text)


def build(ids: list[int], values: dict[str, np.ndarray], mission, links: dict[int, FleetLink], out: Path,
          options: FlyOptions) -> list[VehicleFlight]:
    lines: dict[int, str] = {k: "connected" for k in ids}
    lock = threading.Lock()
    vehicles = []
    for j, k in enumerate(ids):
        params = vehicle_params(values, j)
        flight = SwarmFlight(links[k], vehicle_mission(mission, params), out / f"v{k}",
                             dataclasses.replace(options, plots=False), progress=Progress(k, lines, lock),
                             varied=params)
        vehicles.append(VehicleFlight(k, params, links[k], flight))
    return vehicles


def entries_of(vehicles: list[VehicleFlight], mission, plots: bool) -> list[report.VehicleEntry]:
    """The comparison's entries; the per-vehicle figures drawn here, one thread at a time (the flights
    ran without them: matplotlib is not drawn from several threads)."""
    from tiltsitl.analysis import plots as plots_mod  # matplotlib loads only when figures are drawn

    entries = []
    for v in vehicles:
        for r in v.results or []:
            if r.analysis is None:
                continue
            if plots:
                r.analysis.figures = plots_mod.plot_run(r.analysis.flight, r.out_dir,
                                                        f"{mission.name} / {r.name}: vehicle {v.system_id}")
            run = mission.select([r.name])[0]
            entries.append(report.VehicleEntry(v.system_id, r.name, r.analysis, {**run.params, **v.params}))
    return entries


def add_parser(subparsers) -> None:
    """``fly`` as ``gcs.fly`` registers it, with the options for several vehicles of a swarm."""
    p = fly.add_parser(subparsers)
    g = p.add_argument_group("several vehicles of a swarm (tiltsitl serve --count N)")
    g.add_argument("--vehicles", metavar="LIST",
                   help="fly the mission on these system ids at once, e.g. 1-3,7: each through its own listening "
                        "port, each from its own spawn point (the mission's poses are in every vehicle's local "
                        "frame); writes DIR/v<id>/ per vehicle and DIR/report.html comparing them")
    g.add_argument("--vary", action="append", metavar="NAME=START:STOP",
                   help="with --vehicles: parameter NAME linear from START (first vehicle) to STOP (last), set on "
                        "each vehicle before it arms (repeatable)")
    g.add_argument("--port-offset", type=int, default=0, metavar="K",
                   help="with --vehicles: the swarm's --port-offset (default: %(default)s)")
    p.set_defaults(func=dispatch)


def dispatch(args) -> int:
    """``tilt-gcs fly``: several vehicles with --vehicles, else the one at --connect."""
    if args.vehicles is None:
        if args.vary:
            print("tilt-gcs fly: error: --vary needs --vehicles (one value per vehicle)", file=sys.stderr)
            return EXIT_USAGE
        return fly.run_command(args)
    return run_command(args)


def run_command(args) -> int:
    """``tilt-gcs fly MISSION --vehicles LIST``."""
    def fail(code: int, text: str) -> int:
        print(f"\ntilt-gcs fly: error: {text}", file=sys.stderr)
        return code

    out = Path(args.out)
    signing_key = getattr(args, "signing_key", None)
    try:
        ids = parse_vehicles(args.vehicles)
        values = vary_values(args.vary or [], len(ids))
        if Path(args.mission).suffix in PLAN_SUFFIXES:
            if values:
                raise FleetError("--vary sets a mission file's parameters; a flight plan has none")
            return fly_plans(args, ids, read_plan(Path(args.mission)), out, signing_key)
        mission = mission_mod.load(mission_mod.resolve(args.mission))
        mission.select(args.run)
        if not args.setpoint_hz > 0:
            raise FleetError(f"--setpoint-hz must be positive, got {args.setpoint_hz:g}")
        for run in mission.select(args.run):
            for name in values:
                if name in run.params:
                    print(f"tilt-gcs fly: --vary {name} replaces run {run.name}'s own {name} = {run.params[name]:g}",
                          file=sys.stderr)
        links = open_links(ids, args.port_offset, signing_key)
    except (FileError, ParamError, ValueError, OSError, LinkError, SigningError, PlanError) as e:
        return fail(EXIT_USAGE, str(e))
    options = FlyOptions(setpoint_hz=args.setpoint_hz, heartbeat_timeout_s=args.timeout, plots=not args.no_plots)
    try:
        try:
            wait_for_vehicles(links, args.timeout, args.port_offset)
        except FleetError as e:
            return fail(EXIT_USAGE, str(e))
        print(f"flying {mission.name} on vehicles {', '.join(map(str, ids))}"
              + "".join(f"; {n} = {', '.join(f'{x:g}' for x in v)}" for n, v in values.items()), file=sys.stderr)
        vehicles = build(ids, values, mission, links, out, options)
        try:
            fly_fleet(vehicles, args.run)
        except KeyboardInterrupt:
            print("\ntilt-gcs fly: interrupted (every vehicle landed or was told to; the logs so far are kept)",
                  file=sys.stderr)
            return EXIT_INTERRUPTED
    finally:
        close_links(links.values())
    failed = [v for v in vehicles if v.error is not None]
    entries = entries_of(vehicles, mission, options.plots)
    if entries:
        page = report.write_fleet_report(out, f"tilt-gcs fly: {mission.name} on {len(ids)} vehicles",
                                         f"<p>{len(ids)} vehicles: {', '.join(map(str, ids))}</p>", entries,
                                         options.plots)
        print(report.fleet_summary(entries))
        print(f"results in {out}/ ({page.name}, {report.FLEET_JSON}, v<system id>/)")
    for v in failed:
        print(f"tilt-gcs fly: error: vehicle {v.system_id}: {v.error}", file=sys.stderr)
    if any(isinstance(v.error, ParamRefused) for v in failed):
        return EXIT_USAGE
    return EXIT_FAILURE if failed else EXIT_OK


# --- a flight plan on every vehicle ----------------------------------------------------------------

PLAN_SUMMARY = "fleet_plan.json"


def plan_lines(vehicles: list[PlanVehicle]) -> list[str]:
    """Per vehicle: the items it reached, or why it did not fly."""
    out = []
    for v in vehicles:
        if v.report is not None:
            r = v.report
            out.append(f"vehicle {v.system_id:>3}: {r['items_reached']} of {r['items_total']} items reached; path "
                       f"{r['path_length_m']:.1f} m in {r['duration_s']:.1f} s")
        else:
            out.append(f"vehicle {v.system_id:>3}: not flown: {v.error}")
    return out


def fly_plans(args, ids: list[int], plan: Plan, out: Path, signing_key: str | None) -> int:
    """``tilt-gcs fly PLAN --vehicles LIST``: the plan on every vehicle at once, each relative to its own home
    (the plan as laid out about its plannedHomePosition, or, without one, about the first vehicle's home);
    a vehicle that refuses it is named with its reason while the others fly."""
    def fail(code: int, text: str) -> int:
        print(f"\ntilt-gcs fly: error: {text}", file=sys.stderr)
        return code

    try:
        links = open_links(ids, args.port_offset, signing_key)
    except (OSError, LinkError, SigningError) as e:
        return fail(EXIT_USAGE, str(e))
    try:
        try:
            wait_for_vehicles(links, args.timeout, args.port_offset)
            homes = {k: plan_flight.home_of(links[k], args.timeout) for k in ids}
        except (FleetError, LinkError) as e:
            return fail(EXIT_USAGE, str(e))
        reference = plan.planned_home or homes[ids[0]]
        lines: dict[int, str] = {k: "connected" for k in ids}
        lock = threading.Lock()
        vehicles = [PlanVehicle(k, links[k], moved(plan, reference, homes[k]), out / f"v{k}", args.timeout,
                                Progress(k, lines, lock)) for k in ids]
        print(f"flying {Path(args.mission).name} on vehicles {', '.join(map(str, ids))}, each about its own home",
              file=sys.stderr)
        try:
            fly_fleet(vehicles, None)
        except KeyboardInterrupt:
            print("\ntilt-gcs fly: interrupted (the logs so far are kept)", file=sys.stderr)
            return EXIT_INTERRUPTED
    finally:
        close_links(links.values())
    out.mkdir(parents=True, exist_ok=True)
    summary = {str(v.system_id): ({"items_reached": v.report["items_reached"], "items_total": v.report["items_total"]}
                                  if v.report is not None else {"error": str(v.error)}) for v in vehicles}
    (out / PLAN_SUMMARY).write_text(json.dumps(summary, indent=2) + "\n")
    print("\n".join(plan_lines(vehicles)))
    print(f"results in {out}/ ({PLAN_SUMMARY}, v<system id>/flight.tlog, plan_report.json)")
    failed = [v for v in vehicles if v.error is not None]
    for v in failed:
        print(f"tilt-gcs fly: error: vehicle {v.system_id}: {v.error}", file=sys.stderr)
    if any(isinstance(v.error, (MissionRefused, CommandFailed)) for v in failed):
        return EXIT_USAGE
    return EXIT_FAILURE if failed else EXIT_OK
