"""``tilt-gcs fly MISSION``: fly a mission (a file or a shipped name) over MAVLink, record it, judge it as the headless
runner does.

Per run: wait until the vehicle is on the ground and disarmed; set every parameter the run needs
(``run_params``: each parameter of the simulated vehicle at the value a headless run would use) and
check each echo; arm while streaming setpoints; measure how late the vehicle acts on what we send
(``LatencyProbe``, TIMESYNC); enter OFFBOARD; bring the vehicle to the run's initial pose: a reset if
the vehicle offers one (``wire.RESET_POSE_COMMAND``), else it is there already (on the ground where the last
run landed), else it flies there (``approach``); then stream the reference on the vehicle's clock
(``SetpointStream``) for the run's duration; land; disarm. Everything received and sent goes to
``DIR[/<run>]/flight.tlog``; ``analysis.analyse`` then writes ``metrics.json`` and the figures from
that log with the reader, metrics and plots of the headless runner.

Mission time is the vehicle's: t = time_boot_ms - t0, where t0 (a telemetry sample time, or the
reset) is recorded in the log as a STATUSTEXT of ours (``marker``) and in metrics.json
(``run_info.mission_start_s``). So a run comes out the same at any ``tiltsitl serve --speed``.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs import plan_flight
from gcs.link import CommandFailed, Link, LinkError, NoVehicle, ParamRefused
from tiltsitl.analysis import results as analysis
from tiltsitl.base import params as registry
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from tiltsitl.base.layout import SETPOINT, hold_setpoint
from tiltsitl.base.math3d import attitude_error_rad, euler_from_quat
from tiltsitl.base.params import ParamError
from tiltsitl.base.tomlfile import FileError
from tiltsitl.mavlink import modes, wire
from tiltsitl.mavlink.signing import Signing, SigningError
from tiltsitl.mavlink.wire import marker
from tiltsitl.reference import mission as mission_mod
from tiltsitl.reference.trajectory import Pose
from tiltsitl.analysis.results import summary_table
from tiltsitl.telemetry.tlog import TlogWriter

SETPOINT_HZ = 50.0            # setpoint stream rate, on the vehicle's clock (20 Hz or more: docs/mavlink.md)
PROGRESS_PERIOD_S = 0.1       # wall seconds between progress lines
LAND_TIMEOUT_S = 60.0         # wall seconds for the landing to complete
LOCKSTEP_LAND_TIMEOUT_S = 600.0   # ... in lockstep, where the vehicle flies at the machine's pace (a loaded one: slowly)
# Without a reset the vehicle flies to a run's initial pose first: over it, at least APPROACH_ALT_M up,
# then onto it, and the run starts once it has rested there for SETTLE_S (vehicle time) within:
AT_POSE_POSITION_M, AT_POSE_ATTITUDE_DEG = 0.02, 0.5        # close enough to start without flying there
APPROACH_ALT_M = 1.0
SETTLE_POSITION_M, SETTLE_ATTITUDE_DEG, SETTLE_SPEED_M_S = 0.002, 0.05, 0.01
SETTLE_S = 1.0
APPROACH_TIMEOUT_S = 60.0     # wall seconds per approach stage
MS_PER_S = 1000.0
NS_PER_MS = 1_000_000
LATENCY_PROBES = 10           # TIMESYNC round trips that measure the setpoint latency before a run
LATENCY_TIMEOUT_S = 3.0
START_MARGIN_PERIODS = 2      # mission time 0 lies this many setpoint periods (plus the lead) ahead
# --lockstep: how far ahead of the vehicle's clock (its latest telemetry) the holder names setpoints (the
# simulation runs on meanwhile, instead of waiting for each round trip)
LOCKSTEP_WINDOW_MS = 200

# The setpoints: position, velocity and acceleration valid, yaw and yaw rate ignored (the attitude
# comes from SET_ATTITUDE_TARGET: docs/mavlink.md, "The fully actuated rule").
POSITION_TYPE_MASK = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
ATTITUDE_TYPE_MASK = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE  # attitude and body rates valid


class FlightAborted(LinkError):
    """The vehicle left the mission (failsafe, mode change) or did not do what a step needs."""


@dataclass(frozen=True)
class FlyOptions:
    setpoint_hz: float = SETPOINT_HZ
    lead_s: float | None = None       # reference sampled this far ahead of the vehicle's clock (None: measured)
    heartbeat_timeout_s: float = 10.0
    plots: bool = True
    lockstep: bool = False            # hold the vehicle's lockstep clock (serve --lockstep): exact setpoints per step

    @property
    def period_ms(self) -> int:
        return max(1, round(MS_PER_S / self.setpoint_hz))

    def lead(self, latency_s: float | None) -> float:
        """How far ahead of the vehicle's clock to sample the reference: the setpoint is used from
        ``latency_s`` after it is sent until the next one, so by default latency + half a period."""
        if self.lead_s is not None:
            return self.lead_s
        return (latency_s or 0.0) + self.period_ms / MS_PER_S / 2.0


@dataclass
class FlownRun:
    name: str
    out_dir: Path
    start_s: float                 # vehicle time (s since boot) at mission time 0
    start: str                     # how the vehicle got to the initial pose
    latency_s: float | None        # measured: how late the vehicle acts on a setpoint (vehicle time)
    lead_s: float                  # the reference was sampled this far ahead of the vehicle's clock
    wall_s: float = 0.0
    analysis: analysis.Analysis | None = None

    @property
    def metrics(self) -> dict:
        return self.analysis.metrics if self.analysis else {}


# --- pure parts ----------------------------------------------------------------------------------

# The shell's parameters a flown run sets: the battery off, so that no low-battery failsafe can move a flown
# paper run away from its headless twin (the battery is on by default, as in PX4 SITL)
PAPER_RUN_PARAMS = {"SIM_BAT_ENABLE": 0.0}


def run_params(run) -> dict[str, float]:
    """What every parameter of the simulated vehicle must be for ``run``: the registry default, or
    the run's value (a headless run builds its vehicle the same way); None: the defaults. The shell's
    own parameters (system id, home, failsafe timeout, ...) are left alone unless the run names them, but for
    the simulated battery: off (PAPER_RUN_PARAMS), as a headless run has none, unless the run names it."""
    wanted = {p.name: float(p.default) for p in registry.PARAMS if p.in_row} | PAPER_RUN_PARAMS
    wanted.update(run.params if run is not None else {})
    return wanted


def params_to_set(wanted: dict[str, float], current: dict[str, float]) -> dict[str, float]:
    """The parameters whose value on the vehicle (float32) differs from the wanted one."""
    return {name: value for name, value in wanted.items()
            if name not in current or np.float32(current[name]) != np.float32(value)}


def setpoint_messages(row: np.ndarray, time_boot_ms: int, target_system: int,
                      target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1) -> tuple:
    """One SETPOINT row -> (SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration,
    SET_ATTITUDE_TARGET with the attitude quaternion and the reference body rates)."""
    p, v, a = row[SETPOINT["pos_ned_m"]], row[SETPOINT["vel_ned_m_s"]], row[SETPOINT["acc_ned_m_s2"]]
    q, w = row[SETPOINT["quat"]], row[SETPOINT["omega_frd_rad_s"]]
    ms = int(time_boot_ms) % (1 << 32)
    pos = mavlink.MAVLink_set_position_target_local_ned_message(
        ms, target_system, target_component, mavlink.MAV_FRAME_LOCAL_NED, POSITION_TYPE_MASK,
        *map(float, p), *map(float, v), *map(float, a), 0.0, 0.0)
    att = mavlink.MAVLink_set_attitude_target_message(
        ms, target_system, target_component, ATTITUDE_TYPE_MASK, [float(x) for x in q], *map(float, w), 0.0)
    return pos, att


def tracking_errors(local_position, attitude, position_target, attitude_target) -> tuple[float, float]:
    """(position error m, attitude error deg) of the latest telemetry against the echoed targets
    (NaN where a message is missing)."""
    e_pos = e_att = math.nan
    if local_position is not None and position_target is not None:
        e_pos = math.dist((local_position.x, local_position.y, local_position.z),
                          (position_target.x, position_target.y, position_target.z))
    if attitude is not None and attitude_target is not None:
        q = np.array([attitude.q1, attitude.q2, attitude.q3, attitude.q4])
        e_att = math.degrees(float(attitude_error_rad(q, np.asarray(attitude_target.q, dtype=float))))
    return e_pos, e_att


def progress_line(label: str, t_s: float, duration_s: float, e_pos_m: float, e_att_deg: float) -> str:
    return (f"\r{label}: t = {t_s:6.2f} / {duration_s:g} s   position error {e_pos_m:8.4f} m   "
            f"attitude error {e_att_deg:7.3f} deg ")


def pose_errors(local_position, attitude, pose: Pose) -> tuple[float, float, float]:
    """(position error m, attitude error deg, speed m/s) of the latest telemetry from ``pose``
    (infinite while a message is missing)."""
    if local_position is None or attitude is None:
        return math.inf, math.inf, math.inf
    p = (local_position.x, local_position.y, local_position.z)
    q = np.array([attitude.q1, attitude.q2, attitude.q3, attitude.q4])
    speed = math.hypot(local_position.vx, local_position.vy, local_position.vz)
    return (math.dist(p, pose.pos_ned_m), math.degrees(float(attitude_error_rad(q, np.asarray(pose.quat)))), speed)


def at_pose(state, pose: Pose, position_m: float = AT_POSE_POSITION_M, attitude_deg: float = AT_POSE_ATTITUDE_DEG,
            speed_m_s: float = math.inf) -> bool:
    e_pos, e_att, speed = pose_errors(state.local_position, state.attitude, pose)
    return e_pos <= position_m and e_att <= attitude_deg and speed <= speed_m_s


def approach_row(pose: Pose) -> np.ndarray:
    """Hold setpoint over ``pose``, at least APPROACH_ALT_M above the ground, in its attitude."""
    x, y, z = pose.pos_ned_m
    return hold_setpoint((x, y, min(z, -APPROACH_ALT_M)), pose.quat)


def reset_params(pose: Pose) -> tuple[float, ...]:
    """wire.RESET_POSE_COMMAND's params 1-7: x, y, z (NED, m), roll, pitch, yaw (deg), 0."""
    return (*map(float, pose.pos_ned_m), *euler_deg(pose.quat), 0.0)


def format_pose(pose: Pose) -> str:
    x, y, z = pose.pos_ned_m
    r, p, yw = euler_deg(pose.quat)
    return f"[{x:g}, {y:g}, {z:g}] m, roll/pitch/yaw {r:.1f}/{p:.1f}/{yw:.1f} deg"


def euler_deg(quat) -> tuple[float, float, float]:
    r, p, y = np.degrees(euler_from_quat(np.asarray(quat, dtype=float)))
    return float(r), float(p), float(y)


class LatencyProbe:
    """A listener that measures how late the vehicle acts on what we send, on its own clock: on each
    LOCAL_POSITION_NED (time t) it sends a TIMESYNC request stamped t; the vehicle answers with its
    time tc1 when it handled the request. ``latency_s`` is the median of tc1 - t over ``count`` answers."""

    def __init__(self, link: Link, count: int = LATENCY_PROBES):
        self.link, self.count = link, count
        self.samples_s: list[float] = []
        self._asked = 0

    @property
    def done(self) -> bool:
        return len(self.samples_s) >= self.count

    @property
    def latency_s(self) -> float | None:
        return float(np.median(self.samples_s)) if self.samples_s else None

    def __call__(self, msg) -> None:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED" and self._asked < self.count * 2 and not self.done:
            self._asked += 1
            self.link.send(mavlink.MAVLink_timesync_message(0, int(msg.time_boot_ms) * NS_PER_MS))
        elif kind == "TIMESYNC" and msg.tc1 != 0 and not self.done:
            self.samples_s.append((msg.tc1 - msg.ts1) / (NS_PER_MS * MS_PER_S))


# --- the setpoint stream ---------------------------------------------------------------------------

class SetpointStream:
    """Setpoints every ``period_ms`` of the vehicle's clock. Before ``start``: a fixed row (``hold``;
    by default the run's initial pose). After ``start(t0_ms, lead_s)``: at vehicle time t the reference
    at mission time tau = t - t0 + lead, the initial pose while tau < 0. The vehicle uses a setpoint
    from ``latency`` after it is sent until the next one, so a lead of latency + half a period centres
    that interval on the mission time it was sampled for. ``pump()`` is called as often as possible;
    it sends once a period of the vehicle's clock has passed."""

    def __init__(self, link: Link, run, options: FlyOptions):
        self.link = link
        self.run = run
        self.period_ms = options.period_ms
        self.lead_s = 0.0
        self.t0_ms: int | None = None
        self.sent = 0
        self._initial = hold_setpoint(run.initial.pos_ned_m, run.initial.quat)
        self._fixed = self._initial
        self._next_ms: int | None = None
        self._last_ms: int | None = None

    def hold(self, row: np.ndarray) -> None:
        """Stream ``row`` (a SETPOINT row) until ``start``."""
        self._fixed = np.asarray(row, dtype=float)
        self._next_ms = None

    def start(self, t0_ms: int, lead_s: float) -> None:
        self.t0_ms, self.lead_s = t0_ms, lead_s
        self._next_ms = None  # send at once

    def mission_time_s(self, time_boot_ms: int | None = None) -> float | None:
        now = self.link.state.time_boot_ms if time_boot_ms is None else time_boot_ms
        if self.t0_ms is None or now is None:
            return None
        return (now - self.t0_ms) / MS_PER_S

    def reference_row(self, tau_s: float) -> np.ndarray:
        return self.run.setpoints(np.array([tau_s]))[0]

    def row_at(self, time_boot_ms: int) -> np.ndarray:
        if self.t0_ms is None:
            return self._fixed
        tau = self.mission_time_s(time_boot_ms) + self.lead_s
        return self._initial if tau < 0.0 else self.reference_row(tau)

    def pump(self) -> None:
        now = self.link.state.time_boot_ms
        if now is None:
            return
        restarted = self._last_ms is not None and now < self._last_ms
        if self._next_ms is not None and now < self._next_ms and not restarted:
            return
        for msg in setpoint_messages(self.row_at(now), now, self.link.state.system_id or 1):
            self.link.send(msg)
        self.sent += 1
        self._last_ms = now
        self._next_ms = (now // self.period_ms + 1) * self.period_ms


class LockstepStream(SetpointStream):
    """The setpoints of the lockstep clock's holder (docs/mavlink.md, "Lockstep"): exact setpoints
    (``wire.exact_setpoint``, float64) each naming the vehicle time from which it is in force, sent up to
    LOCKSTEP_WINDOW_MS ahead of the vehicle's clock; what they name is how far the simulation may run.
    Before ``start``: the fixed row every period_ms. After ``start(t0_ms)`` (the reset's time): row j of the
    headless runner's table (``Run.reference_table``) for the control step j at t0 + j periods, every step,
    so that each step flies the very row its headless twin does; then the last row every period_ms.
    ``pause`` names nothing more until ``start`` (a reset is under way: what it finds granted is taken back)."""

    def __init__(self, link: Link, run, options: FlyOptions):
        super().__init__(link, run, options)
        rate_hz = run_params(run)["CTL_RATE_HZ"]
        step_ms = MS_PER_S / rate_hz
        if abs(step_ms - round(step_ms)) > 1e-9:
            raise ValueError(f"--lockstep names control steps in whole milliseconds (time_boot_ms): "
                             f"CTL_RATE_HZ {rate_hz:g} has a period of {step_ms:g} ms")
        self.step_ms = int(round(step_ms))
        self.table = run.reference_table(rate_hz)
        self.paused = False
        self._named_ms: int | None = None    # the next time to name
        self._last_row: np.ndarray | None = None   # the row named last, and its time
        self._last_named_ms = 0
        self._floor_ms = 0

    def clock_at(self, time_boot_ms: int) -> None:
        """The vehicle's clock is at ``time_boot_ms`` at least (a COMMAND_ACK said so): what the telemetry
        shows may lag (a backlog, datagrams lost), and names in the vehicle's past would grant nothing."""
        self._floor_ms = max(self._floor_ms, int(time_boot_ms))

    def pause(self) -> None:
        self.paused = True

    def start(self, t0_ms: int, lead_s: float = 0.0) -> None:
        super().start(t0_ms, 0.0)
        self._named_ms, self.paused, self._last_row = t0_ms, False, None   # the reset took back all named before
        self.clock_at(t0_ms)

    def row_at(self, time_boot_ms: int) -> np.ndarray:
        if self.t0_ms is None:
            return self._fixed
        j = (time_boot_ms - self.t0_ms) // self.step_ms
        return self._initial if j < 0 else self.table[min(j, len(self.table) - 1)]

    def pump(self) -> None:
        now = max(self.link.state.time_boot_ms or 0, self._floor_ms)
        if self.paused:
            return
        if self._named_ms is None or self._named_ms < now:
            self._named_ms = now
        target = self.link.state.system_id or 1
        while self._named_ms <= now + LOCKSTEP_WINDOW_MS:
            t = self._named_ms
            row = self.row_at(t)
            # a row is named when it changes (in force from its step on) and at least every period_ms (the
            # grant runs on): the steps between fly the row named last, as their headless twins fly it
            if self._last_row is None or t - self._last_named_ms >= self.period_ms \
                    or not np.array_equal(row, self._last_row):
                self.link.send(wire.exact_setpoint(row, t, target))
                self.sent += 1
                self._last_row, self._last_named_ms = row, t
            in_run = self.t0_ms is not None and (t - self.t0_ms) // self.step_ms < len(self.table) - 1
            self._named_ms = t + (self.step_ms if in_run else self.period_ms)


def start_time_ms(last_sample_ms: int, sample_period_ms: int, margin_ms: float) -> int:
    """Mission time 0 on the vehicle's clock: the first telemetry sample time at least ``margin_ms``
    after the latest one (so mission time 0 is a sample, as it is in a headless log)."""
    period = max(1, int(sample_period_ms))
    return int(last_sample_ms + period * max(1, math.ceil(margin_ms / period)))


# --- the imperative shell --------------------------------------------------------------------------

class Flight:
    """Flies the runs of one mission over ``link``; ``progress`` gets the progress line (stderr)."""

    def __init__(self, link: Link, mission, out_dir: Path, options: FlyOptions = FlyOptions(),
                 progress=sys.stderr):
        self.link = link
        self.mission = mission
        self.out_dir = Path(out_dir)
        self.options = options
        self.progress = progress
        self.multi = len(mission.runs) > 1
        self.flying = False
        self.can_reset = False
        self._offboard = False
        self._log: TlogWriter | None = None
        self._exact_params: dict[str, float] = {}   # what PARAM_EXT_SET put on the vehicle (lockstep)

    def say(self, text: str) -> None:
        print(text, file=self.progress, flush=True)

    def fly(self, only: list[str] | None = None) -> list[FlownRun]:
        runs = self.mission.select(only)
        self.link.wait_vehicle(self.options.heartbeat_timeout_s)
        self.say(f"vehicle: system {self.link.state.system_id} on {self.link.url}, {self.link.state.mode_name}, "
                 f"{'armed' if self.link.state.armed else 'disarmed'}")
        self.link.fetch_params()
        self.can_reset = self.probe_reset()
        results = []
        for i, run in enumerate(runs, 1):
            self.say(f"[{i}/{len(runs)}] {self.mission.name}/{run.name}: {run.duration_s:g} s")
            results.append(self.fly_run(run))
        if self.multi and len(results) > 1 and self.options.plots:
            analysis.overlay({r.name: r.analysis for r in results if r.analysis}, self.out_dir, self.mission.name)
        return results

    def fly_run(self, run) -> FlownRun:
        run_dir = self.out_dir / run.name if self.multi else self.out_dir
        run_dir.mkdir(parents=True, exist_ok=True)
        wall0 = time.monotonic()
        self._open_log(run_dir / "flight.tlog")
        try:
            flown = self._fly(run, run_dir)
        except BaseException:
            self.abort()
            raise
        finally:
            self._close_log()
        flown.wall_s = time.monotonic() - wall0
        info = {"mission": self.mission.name, "run": run.name, "duration_s": run.duration_s, "params": run.params,
                "flown": {"url": self.link.url, "wall_s": flown.wall_s, "start": flown.start,
                          "setpoint_hz": self.options.setpoint_hz, "latency_s": flown.latency_s,
                          "lead_s": flown.lead_s, "lockstep": self.options.lockstep}}
        flown.analysis = analysis.analyse(run_dir / "flight.tlog", run_dir, evaluation=run.evaluation,
                                          title=f"{self.mission.name} / {run.name} (flown)", start_s=flown.start_s,
                                          duration_s=run.duration_s, plots=self.options.plots, info=info,
                                          system_id=self.link.state.system_id or 1)
        return flown

    def _fly(self, run, run_dir: Path) -> FlownRun:
        """One run: on the ground and disarmed -> parameters -> arm -> OFFBOARD -> at the initial pose
        (reset, or flown there) -> the reference -> land -> disarm. With ``lockstep`` the run holds the
        vehicle's clock from start to end (``LockstepStream`` names the time the vehicle may reach)."""
        if not self.options.lockstep:
            return self._fly_run(run, run_dir, SetpointStream(self.link, run, self.options))
        stream = LockstepStream(self.link, run, self.options)
        if not self.can_reset:
            raise FlightAborted("--lockstep needs the vehicle's reset command (wire.RESET_POSE_COMMAND)")
        try:
            stream.clock_at(self.link.lockstep(True).result_param2)   # the vehicle's time at the take
            # from now on every wait grants the vehicle time, whoever waits (not before the clock is ours: what
            # was named before would grant nothing, and the vehicle would wait for times already named)
            self.link.ticker = stream.pump
            return self._fly_run(run, run_dir, stream)
        finally:   # also after an error: the vehicle then runs on at its --speed (and ``abort`` lands it)
            self.link.ticker = None
            try:
                self.link.lockstep(False, attempts=2)
            except LinkError as e:
                self.say(f"could not give the lockstep clock back: {e}")

    def _fly_run(self, run, run_dir: Path, stream: SetpointStream) -> FlownRun:
        link = self.link
        exact = self.options.lockstep
        land_timeout_s = LOCKSTEP_LAND_TIMEOUT_S if exact else LAND_TIMEOUT_S
        self.land_and_disarm(land_timeout_s)
        self.set_params(run_params(run), exact=exact)

        def keep() -> None:
            stream.pump()
            if self._offboard and link.state.custom_mode != modes.OFFBOARD:
                raise FlightAborted(f"the vehicle left OFFBOARD (now {link.state.mode_name}): "
                                    + "; ".join(link.state.statustexts[-2:]))

        near = at_pose(link.state, run.initial)
        if self.can_reset:
            stream.hold(stream.reference_row(0.0))   # in force when the reset puts the vehicle at its start
        elif not near:
            stream.hold(approach_row(run.initial))
        link.arm(on_poll=keep)
        self.flying = True
        latency_s = None if exact else self.measure_latency(keep)   # lockstep: the vehicle waits for the setpoints
        link.set_mode(modes.OFFBOARD, on_poll=keep)
        link.wait_for(lambda m: link.state.custom_mode == modes.OFFBOARD, 3.0,
                      "the HEARTBEAT to show OFFBOARD", on_poll=keep)
        self._offboard = True
        lead_s = 0.0 if exact else self.options.lead(latency_s)
        if exact:
            stream.pause()   # nothing more named until the reset's time is known (the reset takes back the rest)
            how, t0_ms = "reset, lockstep", self.reset_to(run.initial, keep)
        elif self.can_reset:
            how, t0_ms = "reset", self.reset_to(run.initial, keep)
        else:
            how = "at the initial pose" if near else "flown to the initial pose"
            if not near:
                self.approach(run, stream, keep)
            t0_ms = self._start_time_ms(lead_s, stream.period_ms, keep)
        stream.start(t0_ms, lead_s)
        link.send(marker(run.name, t0_ms))
        self._stream(run, stream, run.name, keep)
        self._offboard = False
        self.land_and_disarm(land_timeout_s, keep)
        return FlownRun(run.name, run_dir, t0_ms / MS_PER_S, how, latency_s, lead_s)

    def _start_time_ms(self, lead_s: float, period_ms: int, keep) -> int:
        """Mission time 0: a telemetry sample time far enough ahead for the first setpoint of the
        reference to be sent (lead) and to arrive before it."""
        state = self.link.state
        first = state.local_position.time_boot_ms if state.local_position else None
        self.link.wait_for(lambda m: state.local_position is not None and state.local_position.time_boot_ms != first,
                           5.0, "LOCAL_POSITION_NED", on_poll=keep)
        last = state.local_position.time_boot_ms
        sample_period = last - first if first is not None and last > first else period_ms
        return start_time_ms(last, sample_period, lead_s * MS_PER_S + START_MARGIN_PERIODS * period_ms)

    # --- steps --------------------------------------------------------------------------------------

    def set_params(self, wanted: dict[str, float], keep=None, exact: bool = False) -> None:
        """Set the parameters that differ on the vehicle; ParamRefused names the first refused. ``exact``:
        unrounded (PARAM_EXT_SET), each one not known to hold its wanted value exactly (the first time, all)."""
        if not exact:
            for name, value in params_to_set(wanted, self.link.state.params).items():
                self.link.set_param(name, value, on_poll=keep)
            return
        ticker, self.link.ticker = self.link.ticker, None   # a lockstep vehicle waits meanwhile: no time is spent
        try:
            for name, value in wanted.items():
                if self._exact_params.get(name) != value:
                    self._exact_params[name] = self.link.set_param_exact(name, value)
        finally:
            self.link.ticker = ticker

    def measure_latency(self, keep) -> float | None:
        """The vehicle-time latency of what we send (LatencyProbe); None if the vehicle does not answer
        TIMESYNC."""
        probe = LatencyProbe(self.link)
        self.link.add_listener(probe)
        try:
            self.link.wait_for(lambda m: probe.done, LATENCY_TIMEOUT_S, "TIMESYNC answers", on_poll=keep)
        except LinkError:
            pass
        finally:
            self.link.remove_listener(probe)
        return probe.latency_s

    def probe_reset(self) -> bool:
        """Does the vehicle offer wire.RESET_POSE_COMMAND? Asked once, on the ground and disarmed, with
        the pose it is at (so that the answer changes nothing)."""
        s = self.link.state
        if s.armed or s.local_position is None or s.attitude is None:
            return False
        lp, a = s.local_position, s.attitude
        pose = Pose((lp.x, lp.y, lp.z), (a.q1, a.q2, a.q3, a.q4))
        try:
            self.link.command(wire.RESET_POSE_COMMAND, *reset_params(pose), attempts=1)
        except CommandFailed as e:
            if e.result in (mavlink.MAV_RESULT_UNSUPPORTED, None):
                return False
            raise
        return True

    def reset_to(self, pose: Pose, keep) -> int:
        """Put the vehicle at ``pose`` (wire.RESET_POSE_COMMAND); returns the vehicle time of the reset in ms:
        the ACK's result_param2, else the first LOCAL_POSITION_NED after the ACK."""
        after = []

        def first_sample(msg) -> None:
            if msg.get_type() == "COMMAND_ACK" and msg.command == wire.RESET_POSE_COMMAND:
                after.append(None)
            elif after == [None] and msg.get_type() == "LOCAL_POSITION_NED":
                after.append(int(msg.time_boot_ms))

        self.link.add_listener(first_sample)
        try:
            ack = self.link.command(wire.RESET_POSE_COMMAND, *reset_params(pose), on_poll=keep)
            if getattr(ack, "result_param2", 0) > 0:
                return int(ack.result_param2)
            self.link.wait_for(lambda m: len(after) > 1, 5.0, "LOCAL_POSITION_NED", on_poll=keep)
            return after[1]
        finally:
            self.link.remove_listener(first_sample)

    def approach(self, run, stream: SetpointStream, keep) -> None:
        """Fly to the run's initial pose in OFFBOARD (over it at APPROACH_ALT_M or higher, then onto it)
        with the default parameters (ESO-PD, no disturbance: it settles), wait until the vehicle rests
        there, then set the run's parameters."""
        pose = run.initial
        self.set_params(run_params(None), keep)
        over, onto = approach_row(pose), hold_setpoint(pose.pos_ned_m, pose.quat)
        for row in ([over] if np.array_equal(over, onto) else [over, onto]):
            stream.hold(row)
            self._settle(row, keep, run.name)
        stream.hold(onto)
        self.set_params(run_params(run), keep)

    def _settle(self, row: np.ndarray, keep, label: str) -> None:
        """Wait (streaming) until the vehicle has stayed at the pose of ``row`` for SETTLE_S of its clock."""
        state = self.link.state
        pose = Pose(tuple(row[SETPOINT["pos_ned_m"]]), tuple(row[SETPOINT["quat"]]))
        since = [None]

        def settled(msg) -> bool:
            if msg is None or msg.get_type() != "LOCAL_POSITION_NED":
                return False
            if not at_pose(state, pose, SETTLE_POSITION_M, SETTLE_ATTITUDE_DEG, SETTLE_SPEED_M_S):
                since[0] = None
                return False
            since[0] = msg.time_boot_ms if since[0] is None else since[0]
            return msg.time_boot_ms - since[0] >= SETTLE_S * MS_PER_S

        self.say(f"{label}: flying to {format_pose(pose)}")
        self.link.wait_for(settled, APPROACH_TIMEOUT_S, f"the vehicle to settle at {format_pose(pose)}", on_poll=keep)

    def _stream(self, run, stream: SetpointStream, label: str, keep) -> None:
        link = self.link
        shown = 0.0
        while True:
            link.poll(0.002)
            keep()
            link.check_alive()
            t = stream.mission_time_s()
            now = time.monotonic()
            if now - shown >= PROGRESS_PERIOD_S or t >= run.duration_s:
                shown = now
                s = link.state
                e = tracking_errors(s.local_position, s.attitude, s.position_target, s.attitude_target)
                print(progress_line(label, min(t, run.duration_s), run.duration_s, *e), end="",
                      file=self.progress, flush=True)
            if t >= run.duration_s:
                print(file=self.progress, flush=True)
                return

    def land_and_disarm(self, timeout_s: float, keep=None) -> None:
        """LAND if in the air, wait until on the ground, disarm."""
        self.link.land_and_disarm(timeout_s, keep)
        self.flying = False

    def abort(self) -> None:
        """After Ctrl-C or an error while flying: land (briefly), keep the log."""
        self._offboard = False
        if self.flying and self.link.abort_landing(self.say):
            self.flying = False

    def _open_log(self, path: Path) -> None:
        self._log = TlogWriter(path)
        self.link.log = self._log

    def _close_log(self) -> None:
        self.link.log = None
        if self._log is not None:
            self._log.close()
            self._log = None


# --- the command -----------------------------------------------------------------------------------

DEFAULT_URL = "udpin:127.0.0.1:14550"   # where `tiltsitl serve` (and PX4 SITL) send telemetry by default
PLAN_SUFFIXES = (".plan", ".waypoints", ".txt")


def add_parser(subparsers):
    """Register ``fly``; returns its parser (``gcs.fleet`` adds the options for several vehicles)."""
    p = subparsers.add_parser(
        "fly", help="fly a mission file over MAVLink; record flight.tlog, write metrics.json and figures",
        description="Fly every run of a mission file (or those named by --run) on a vehicle over MAVLink: set "
                    "its parameters, arm, stream the reference in OFFBOARD on the vehicle's clock, land, disarm. "
                    "Each run writes flight.tlog, metrics.json and figures (several runs: DIR/<run>/, overlays "
                    "in DIR). Exit codes: 0 ok, 1 failure during the flight, 2 usage, mission or parameter "
                    "error, 130 interrupted.")
    p.add_argument("mission", help="mission file (TOML) or a shipped mission's name, e.g. case_c; or a "
                                   "QGroundControl .plan or QGC WPL 110 file (.waypoints, .txt): uploaded and flown in AUTO.MISSION")
    p.add_argument("--connect", default=DEFAULT_URL, metavar="URL",
                   help="MAVLink URL of the vehicle (default: %(default)s, where `tiltsitl serve` sends)")
    p.add_argument("--out", default="out/flown", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--run", action="append", metavar="NAME", help="only this run (repeatable)")
    p.add_argument("--setpoint-hz", type=float, default=SETPOINT_HZ, metavar="HZ",
                   help="setpoint rate on the vehicle's clock (default: %(default)g)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the vehicle's heartbeat (default: %(default)g)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--lockstep", action="store_true",
                   help="hold the vehicle's clock (`tiltsitl serve --lockstep`): the setpoint of every control step "
                        "sent exactly, the simulation waiting for them, so that each run equals its headless twin "
                        "(`tiltsitl simulate`) at any machine load")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing with the passphrase in FILE (as `tiltsitl serve --signing-key FILE`)")
    p.set_defaults(func=run_command)
    return p


def run_command(args) -> int:
    def fail(code: int, text: str) -> int:
        print(f"\ntilt-gcs fly: error: {text}", file=sys.stderr)
        return code

    if Path(args.mission).suffix in PLAN_SUFFIXES:   # a QGroundControl / MAVProxy plan: AUTO.MISSION flies it
        return plan_flight.run_command(args)
    try:
        mission = mission_mod.load(mission_mod.resolve(args.mission))
        mission.select(args.run)   # unknown run names: a usage error before any link is opened
        if not args.setpoint_hz > 0:
            raise ValueError(f"--setpoint-hz must be positive, got {args.setpoint_hz:g}")
    except (FileError, ParamError, ValueError, OSError) as e:
        return fail(EXIT_USAGE, str(e))
    options = FlyOptions(setpoint_hz=args.setpoint_hz, heartbeat_timeout_s=args.timeout, plots=not args.no_plots,
                         lockstep=getattr(args, "lockstep", False))
    try:
        signing = Signing.from_file(args.signing_key, time.time()) if getattr(args, "signing_key", None) else None
        link = Link.open(args.connect, signing=signing)
    except (LinkError, SigningError) as e:
        return fail(EXIT_USAGE, str(e))
    flight = Flight(link, mission, Path(args.out), options)
    try:
        results = flight.fly(args.run)
    except ParamRefused as e:
        return fail(EXIT_USAGE, str(e))
    except NoVehicle as e:
        return fail(EXIT_FAILURE, str(e))
    except LinkError as e:
        return fail(EXIT_FAILURE, f"{e} (the log so far is kept)")
    except (ValueError, OSError) as e:  # the log could not be written or judged
        return fail(EXIT_FAILURE, str(e))
    except KeyboardInterrupt:
        print("\ntilt-gcs fly: interrupted (the log so far is kept)", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        link.close()
    print(summary_table([(f"{mission.name}/{r.name}", r.metrics) for r in results]))
    print(f"results in {args.out}/")
    return EXIT_OK
