"""Mission files: what to fly, with which parameters, and how to judge it, as data (TOML).

``load(path) -> Mission``. A mission names its reference trajectory by kind with parameters,
never as code (docs/files.md). Every error is a ``tomlfile.FileError`` that names the
file, the key and what was expected. Degrees appear here only: the file's ``*_deg`` values
become radians in the trajectory specs.

By name: the paper's missions (the ``mission/`` folder of the source tree) are installed with the
package as ``tiltsitl/missions``; ``load(resolve(name_or_path))`` is the one rule every command uses
for its mission argument: a file that exists, else a shipped mission by name (``case_c``), else an
error listing the shipped names and the close ones.

Schema (mission/README.md has the same with examples)::

    name = "case_c"                 # [a-z0-9_-]+; also the run name when there is no [[run]]
    description = "..."             # optional
    airframe = "../my_frame.toml"   # optional, relative to this file; default: the paper's vehicle
    [airframe.limits]               # ... or a table over the paper's vehicle: any section and key of
    motor_max_rad_s = 600.0         # data/paper_airframe.toml (a vehicle that cannot hover is refused)
    duration_s = 20.0               # > 0 (required here or in every run)
    controller = "my_law.py"        # optional, here or per run: a user controller (docs/controllers.md), a
                                    # file relative to this one (``file.py:NAME``) or ``module:NAME``

    [params]                        # parameter registry names (params.py) -> values, for every run
    SIM_DIST_TYPE = 1

    [initial]                       # optional; default on the ground at the origin, level
    position_ned_m = [0, 0, 0]      # z <= 0 (NED: up is negative)
    attitude_deg = [0, 0, 0]        # ZYX Euler: roll, pitch, yaw

    [trajectory]                    # kind + its fields; an omitted position or attitude field
    kind = "step"                   # means the run's initial one
    ...

    [evaluation]                    # optional
    window_s = [5, 20]              # statistics window; default the whole run
    settle_on = "auto"              # "position" | "attitude" | "none" | "auto"
    settle_band = 0.02              # fraction of the step size, (0, 1]
    step_time_s = 0.0               # default: a step trajectory's step_time_s, else 0

    [[run]]                         # optional, repeatable
    name = "pid"                    # [a-z0-9_-]+, unique: the run's folder name
    controller = "se3.py"           # optional: this run's user controller (over the top level's)
    params = { CTL_TYPE = 1 }       # merged over [params]
    duration_s = 30.0               # optional overrides ...
    [run.trajectory]                # ... of trajectory / initial / evaluation: keys merged over the
    step_time_s = 2.0               # top-level table (a trajectory naming another kind replaces it)

Trajectory kinds and fields (see ``trajectory.py``):

    hold            position_ned_m, attitude_deg
    step            position_ned_m, attitude_deg, step_time_s (>= 0, default 0)
    circle          start_ned_m, radius_m (> 0), period_s (> 0), start_s (>= 0), attitude_deg
    attitude-sweep  position_ned_m, attitude_deg (centre), amplitude_deg, period_s (3 periods > 0),
                    phase_deg (default 0), start_s (>= 0, default 0), ramp_s (>= 0, default 2)

A top-level table is checked on its own first (so its errors name its own keys); a run's merged
table is then read under ``run[i].<table>``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base import params as registry
from tiltsitl.base import tomlfile
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.base.tomlfile import FileError, Table
from tiltsitl.reference import trajectory
from tiltsitl.reference.evaluation import Evaluation
from tiltsitl.reference.trajectory import Pose

__all__ = ["FileError", "Mission", "Run", "load", "resolve", "shipped"]

NAME_PATTERN = re.compile(r"[a-z0-9_-]{1,64}")
SETTLE_ON = ("position", "attitude", "none", "auto")
EULER_LIMITS_DEG = ((-360.0, 360.0), (-90.0, 90.0), (-360.0, 360.0))  # roll, pitch, yaw (ZYX)
OVERRIDABLE = ("initial", "trajectory", "evaluation")
SHIPPED_DIR = resources.files("tiltsitl") / "missions"   # the source tree's mission/, installed with the package


@dataclass(frozen=True)
class Run:
    """One flight: parameters (canonical registry names, user units), reference, start, judgement."""

    name: str
    duration_s: float
    params: dict[str, float]
    trajectory: trajectory.TrajectorySpec
    initial: Pose
    evaluation: Evaluation
    controller: str | None = None   # a user controller's spec (file paths absolute), None: the built-in one

    def setpoints(self, t_s: np.ndarray) -> np.ndarray:
        """Setpoint rows (len(t_s), SETPOINT.size) of this run's reference at times ``t_s``."""
        return trajectory.setpoints(self.trajectory, t_s, self.initial)

    def reference_table(self, rate_hz: float) -> np.ndarray:
        """The reference sampled at every control step: row j at t = j / rate_hz, j = 0 .. duration x rate
        (what a headless run flies, ``tiltsitl.runner``, and a lockstep flight sends step by step)."""
        return self.setpoints(np.arange(int(round(self.duration_s * rate_hz)) + 1) / rate_hz)


@dataclass(frozen=True)
class Mission:
    name: str
    description: str
    path: Path
    airframe_path: Path | None   # the airframe file; None: the paper's airframe (maybe with overrides)
    airframe: airframe_mod.Airframe   # what every run flies: the file's, or the paper's with the overrides
    runs: list[Run]

    def flown_by(self, controller: str | None) -> "Mission":
        """This mission with every run flown by ``controller`` (a resolved spec, ``--controller``); itself
        when None."""
        if controller is None:
            return self
        return dataclasses.replace(self, runs=[dataclasses.replace(r, controller=controller) for r in self.runs])

    def select(self, names: list[str] | None) -> list[Run]:
        """The runs named in ``names``, in mission order (every run when None or empty); a name that
        no run carries is a ValueError."""
        unknown = set(names or ()) - {r.name for r in self.runs}
        if unknown:
            raise ValueError(f"{self.path}: no run named {', '.join(sorted(unknown))}; "
                             f"runs are {', '.join(r.name for r in self.runs)}")
        return [r for r in self.runs if not names or r.name in names]


def shipped() -> dict[str, Path]:
    """The missions installed with the package: name (the file's stem) -> file, sorted by name."""
    files = sorted(Path(str(p)).resolve() for p in SHIPPED_DIR.iterdir() if p.name.endswith(".toml"))
    return {p.stem: p for p in files}


def resolve(spec: str | Path) -> Path:
    """The mission file a command's argument means: ``spec`` when it is a file, else the shipped mission
    of that name (a bare name, with or without ``.toml``), else a FileError listing the shipped names and
    the close matches (also for a path that does not exist, so ``mission/case_c.toml`` outside the
    source tree points at ``case_c``)."""
    path = Path(spec)
    if path.is_file():
        return path
    found = shipped()
    name = path.name.removesuffix(".toml")
    if path.parent == Path(".") and name in found:
        return found[name]
    what = "a folder, not a mission file" if path.is_dir() else "no such mission file, nor a shipped mission"
    near = difflib.get_close_matches(name, found, n=3)
    hint = f"; did you mean {', '.join(near)}?" if near else ""
    raise FileError(f"{spec}: {what}{hint} (shipped missions: {', '.join(found)})")


def load(path: str | Path, controllers: Callable[[str, Path], object] | None = None) -> Mission:
    """Read and validate a mission file (schema in this module's docstring). ``controllers`` loads a user
    controller by its spec (``control.user.load``: it registers the controller's parameters, so that
    [params] knows them) and raises ValueError for one that cannot fly; without it a mission naming a
    controller is refused. (The controllers lie below the mission file's readers, not below this module.)"""
    path = Path(path)
    top = tomlfile.load(path)
    name = _name(top, "name")
    description = top.string("description", "")
    airframe_path, af = _airframe(top, path)
    shared = {key: top.table(key) if _present(top, key) else None for key in OVERRIDABLE}
    shared_controller = _controller(top, path, controllers)
    shared_params = _params(top.table("params", {}))
    shared_duration = _positive(top, "duration_s") if _present(top, "duration_s") else None
    run_tables = top.tables("run")
    top.done()
    _sections(shared, shared_duration)  # the shared tables on their own, so their errors name their keys
    if run_tables:
        runs = [_run(_name(rt, "name"), rt, shared, shared_params, shared_duration,
                     _controller(rt, path, controllers) or shared_controller) for rt in run_tables]
        _check_unique(run_tables, runs)
    else:  # the mission itself is the one run: an empty run table at the top level
        runs = [_run(name, Table({}, top.file, ""), shared, shared_params, shared_duration, shared_controller)]
    for run in runs:
        _check_hover(top, af, run)
    return Mission(name, description, path, airframe_path, af, runs)


# --- one run ----------------------------------------------------------------------------------

def _run(name: str, rt: Table, shared: dict[str, Table | None], shared_params: dict[str, float],
         shared_duration: float | None, controller: str | None = None) -> Run:
    """Build the run of [[run]] table ``rt`` over the shared values."""
    if _present(rt, "duration_s"):
        duration = _positive(rt, "duration_s")
    elif shared_duration is not None:
        duration = shared_duration
    else:
        raise rt.error("duration_s", "missing (required at the top level or in every [[run]])")
    own_params = _params(rt.table("params", {}))
    tables = {key: _merged(shared[key], rt, key) for key in OVERRIDABLE}
    initial, traj, evaluation = _sections(tables, duration)
    if traj is None:
        raise rt.error("trajectory", "missing (required at the top level or in the run)")
    rt.done()
    return Run(name, duration, registry.validated({**shared_params, **own_params}), traj, initial.pose, evaluation,
               controller)


def _controller(t: Table, mission_path: Path, load: Callable[[str, Path], object] | None) -> str | None:
    """The table's ``controller``, loaded (its parameters registered; a file relative to the mission file):
    its spec as the loader resolved it (a file's path absolute). None when the table names none."""
    if not _present(t, "controller"):
        return None
    spec = t.string("controller")
    if load is None:
        raise t.error("controller", "this program flies the built-in controllers only")
    try:
        return load(spec, mission_path.parent).spec
    except ValueError as e:
        raise t.error("controller", str(e)) from None


def _merged(shared: Table | None, rt: Table, key: str) -> Table | None:
    """The run's view of table ``key``: the run's keys over the shared ones (None when neither has it).

    A run trajectory that names a different kind replaces the shared one instead."""
    own = rt.table(key) if _present(rt, key) else None
    if own is None or shared is None:
        return own or shared
    if key == "trajectory" and own.data.get("kind", shared.data.get("kind")) != shared.data.get("kind"):
        return own
    return Table({**shared.data, **own.data}, own.file, own.where)


def _sections(tables: dict[str, Table | None], duration: float | None):
    """(initial, trajectory spec or None, evaluation) from the tables named in OVERRIDABLE; the
    trajectory's omitted poses default to the initial one, the evaluation's step time to the step's."""
    initial = _initial(tables["initial"])
    traj = _trajectory(tables["trajectory"], initial) if tables["trajectory"] is not None else None
    return initial, traj, _evaluation(tables["evaluation"], traj, duration)


# --- the tables -------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Initial:
    pos_ned_m: tuple[float, float, float]
    euler_rad: tuple[float, float, float]

    @property
    def pose(self) -> Pose:
        return Pose(self.pos_ned_m, quat_from_euler(*self.euler_rad))


def _initial(t: Table | None) -> _Initial:
    if t is None:
        return _Initial((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    pos = t.vector("position_ned_m", 3, (0.0, 0.0, 0.0))
    if pos[2] > 0.0:
        raise t.error("position_ned_m", f"expected z <= 0 (NED: at or above the ground), got {pos[2]:g}")
    euler = _euler(t, "attitude_deg", (0.0, 0.0, 0.0))
    t.done()
    return _Initial(pos, euler)


def _trajectory(t: Table, initial: _Initial) -> trajectory.TrajectorySpec:
    """[trajectory] -> spec of its kind; an omitted position or attitude is the initial one."""
    kind = t.string("kind", choices=tuple(_KIND_READERS))
    spec = _KIND_READERS[kind](t, initial)
    t.done()
    return spec


def _hold(t: Table, initial: _Initial) -> trajectory.Hold:
    return trajectory.Hold(_position(t, initial), _euler(t, "attitude_deg", initial.euler_rad))


def _step(t: Table, initial: _Initial) -> trajectory.Step:
    return trajectory.Step(_position(t, initial), _euler(t, "attitude_deg", initial.euler_rad),
                           step_time_s=t.number("step_time_s", 0.0, minimum=0.0))


def _circle(t: Table, initial: _Initial) -> trajectory.Circle:
    return trajectory.Circle(
        start_ned_m=t.vector("start_ned_m", 3, initial.pos_ned_m),
        radius_m=_positive(t, "radius_m"),
        period_s=_positive(t, "period_s"),
        start_s=t.number("start_s", 0.0, minimum=0.0),
        attitude_rad=_euler(t, "attitude_deg", initial.euler_rad),
    )


def _attitude_sweep(t: Table, initial: _Initial) -> trajectory.AttitudeSweep:
    periods = t.vector("period_s", 3)
    if min(periods) <= 0.0:
        raise t.error("period_s", f"expected three periods > 0 (roll, pitch, yaw), got {list(periods)}")
    return trajectory.AttitudeSweep(
        position_ned_m=_position(t, initial),
        amplitude_rad=_degrees(t.vector("amplitude_deg", 3, minimum=0.0)),
        period_s=periods,
        attitude_rad=_euler(t, "attitude_deg", initial.euler_rad),
        phase_rad=_degrees(t.vector("phase_deg", 3, (0.0, 0.0, 0.0))),
        start_s=t.number("start_s", 0.0, minimum=0.0),
        ramp_s=t.number("ramp_s", trajectory.DEFAULT_RAMP_S, minimum=0.0),
    )


_KIND_READERS = {"hold": _hold, "step": _step, "circle": _circle, "attitude-sweep": _attitude_sweep}


def _evaluation(t: Table | None, traj: trajectory.TrajectorySpec | None, duration: float | None) -> Evaluation:
    step_default = traj.step_time_s if isinstance(traj, trajectory.Step) else 0.0
    if t is None:
        return Evaluation(step_time_s=step_default)
    window = _window(t, duration)
    ev = Evaluation(
        window_s=window,
        settle_on=t.string("settle_on", "auto", choices=SETTLE_ON),
        settle_band=_positive(t, "settle_band", 0.02, maximum=1.0),
        step_time_s=t.number("step_time_s", step_default, minimum=0.0, maximum=math.inf if duration is None else duration),
    )
    t.done()
    return ev


def _window(t: Table, duration: float | None) -> tuple[float, float | None]:
    if not _present(t, "window_s"):
        return (0.0, None)
    start, end = t.vector("window_s", 2, minimum=0.0)
    if not start < end or (duration is not None and end > duration + 1e-9):
        limit = f" <= duration_s = {duration:g}" if duration is not None else ""
        raise t.error("window_s", f"expected [start, end] with 0 <= start < end{limit}, got [{start:g}, {end:g}]")
    return (start, end)


def _params(t: Table) -> dict[str, float]:
    """[params] -> {canonical name: value}; unknown names and bad values name the key."""
    out: dict[str, float] = {}
    for key in t.keys():
        try:
            p = registry.lookup(key)
            value = p.check(t.number(key))
        except registry.ParamError as e:
            raise t.error(key, str(e).removeprefix(f"{key.upper()}: ")) from None
        if p.name in out:
            raise t.error(key, f"parameter {p.name} given twice")
        out[p.name] = value
    t.done()
    return out


# --- fields -----------------------------------------------------------------------------------

def _name(t: Table, key: str) -> str:
    v = t.string(key)
    if not NAME_PATTERN.fullmatch(v):
        raise t.error(key, f"expected 1 to 64 characters of [a-z0-9_-] (it names a folder), got {v!r}")
    return v


def _airframe(t: Table, mission_path: Path) -> tuple[Path | None, airframe_mod.Airframe]:
    """(file or None, airframe) of ``airframe``: absent, a file name, or a table of overrides."""
    value = t.raw("airframe", None)
    if value is None:
        return None, airframe_mod.load()
    if isinstance(value, dict):  # errors name this file and airframe.<section>.<key>
        return None, airframe_mod.with_overrides(t.table("airframe"))
    if not isinstance(value, str):
        raise t.error("airframe", f"expected an airframe file name or a table of overrides, got {value!r}")
    p = (mission_path.parent / value).resolve()
    if not p.is_file():
        raise t.error("airframe", f"expected an airframe file (relative to the mission file), no such file {p}")
    return p, airframe_mod.load(p)


def _check_hover(t: Table, af: airframe_mod.Airframe, run: Run) -> None:
    """Refuse, before any run, a vehicle whose rotors cannot lift its true weight: three rotors with a
    failed motor (SIM_MOT_FAIL), the weight scaled by SIM_MASS_SCALE."""
    p = {**registry.defaults(), **run.params}
    failed = p["SIM_MOT_FAIL"]
    try:
        airframe_mod.check_hover(af, airframe_mod.ROTORS - (failed != 0), p["SIM_MASS_SCALE"])
    except ValueError as e:
        why = f" (motor {failed:g} failed: SIM_MOT_FAIL)" if failed else ""
        raise t.error("airframe", f"run {run.name!r}{why}: the vehicle {e}") from None


def _position(t: Table, initial: _Initial) -> tuple[float, float, float]:
    return t.vector("position_ned_m", 3, initial.pos_ned_m)


def _positive(t: Table, key: str, default=..., maximum: float = math.inf) -> float:
    v = t.number(key, default, maximum=maximum)
    if v <= 0.0:
        raise t.error(key, f"expected a number > 0, got {v:g}")
    return v


def _present(t: Table, key: str) -> bool:
    """Whether optional ``key`` is given; marks it read either way (so a typo's hint can name it)."""
    return t.raw(key, None) is not None


def _euler(t: Table, key: str, default_rad) -> tuple[float, float, float]:
    """A ZYX Euler triple in degrees [roll, pitch, yaw] -> radians; ``default_rad`` when absent."""
    if not _present(t, key):
        return tuple(default_rad)
    deg = t.vector(key, 3)
    for value, (lo, hi), axis in zip(deg, EULER_LIMITS_DEG, ("roll", "pitch", "yaw")):
        if not lo <= value <= hi:
            raise t.error(key, f"expected {axis} in [{lo:g}, {hi:g}] degrees, got {value:g}")
    return _degrees(deg)


def _degrees(deg) -> tuple[float, float, float]:
    return tuple(math.radians(x) for x in deg)


def _check_unique(run_tables: list[Table], runs: list[Run]) -> None:
    seen: set[str] = set()
    for rt, run in zip(run_tables, runs):
        if run.name in seen:
            raise rt.error("name", f"run name {run.name!r} used twice (run names must be unique)")
        seen.add(run.name)
