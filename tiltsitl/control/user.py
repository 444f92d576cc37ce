"""User controllers: one Python file, compiled by numba into the same kernel as the built-in ones.

The contract (docs/controllers.md; examples/controllers/template.py is a file to start from). A controller
file declares

    CONTROLLER = Controller(name, control, observe=None, params=(Parameter(...), ...))

``control`` and ``observe`` are plain Python functions numba compiles (nopython mode) with these signatures:

    control(t, state, reference, dt, airframe, params, memory, wrench) -> None
    observe(t, state, dt, airframe, params, memory, applied) -> None

- ``t`` (s), ``dt`` the control period (s), floats;
- ``state`` (13,): position NED (m), velocity NED (m/s), attitude quaternion (w, x, y, z; body FRD to
  world NED), body rate FRD (rad/s): what the controller sees (the estimate when sensors are on);
- ``reference`` (SETPOINT.size,): the setpoint row in force (tiltsitl/base/layout.py SETPOINT: position,
  velocity, acceleration NED, attitude, body rate and its derivative, position and attitude modes);
- ``airframe`` (12,): the nominal vehicle, AIRFRAME_COLUMNS of tiltsitl/base/params.py (mass kg, inertia
  kg m^2 (3), arm m, k_f N s^2, c_d m, gravity m/s^2, motor min and max rad/s, tilt min and max rad);
- ``params`` (16,): the file's declared parameters in SI units, in declaration order;
- ``memory`` (32,): the controller's own state, zero at the start and while disarmed, kept between steps
  (write it in place: that is the contract's "new memory");
- ``wrench`` (6,): the output, written in full: force in world NED (N), then moment in body FRD (N m);
- ``applied`` (6,): what the rotors were commanded to make of it after the allocation's limits, in the same
  frames (observe runs after the allocation, every step, for observers and anti-windup).

The kernel calls them through a numba function type (``FunctionType``: a C-callable ``cfunc`` of the fixed
signatures below), so the kernel is compiled once for every user controller and cached on disk; a new
controller costs the compile of its own two functions. Loading checks the file before anything flies
(``ControllerError``, exit 2 on the command line): it exists and imports, declares a Controller, its
parameters fit the registry, numba compiles both functions (the error names the function and its line),
and a probe call from the hover state writes all six entries of the wrench, finite and within bounds.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import re
import sys
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numba as nb
import numpy as np
from numba import types

from tiltsitl.base import airframe as airframes
from tiltsitl.base.layout import CTRL, SETPOINT, hold_setpoint
from tiltsitl.base.params import AIRFRAME_COLUMNS, BY_NAME, CTL_PARAM_SLOTS, Param, ParamError, register

_VEC = types.Array(types.float64, 1, "A")
CONTROL_SIGNATURE = types.void(types.float64, _VEC, _VEC, types.float64, _VEC, _VEC, _VEC, _VEC)
OBSERVE_SIGNATURE = types.void(types.float64, _VEC, types.float64, _VEC, _VEC, _VEC, _VEC)
STATE_SIZE = 13
WRENCH_SIZE = 6
AIRFRAME_SIZE = sum(width for _, width in AIRFRAME_COLUMNS)
MEMORY_SIZE = CTRL["ctl_mem"].stop - CTRL["ctl_mem"].start
NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")   # PX4's: at most 16 characters


class ControllerError(ValueError):
    """A controller file that cannot fly: what is wrong and where."""


@dataclass(frozen=True)
class Parameter:
    """A user controller's parameter, as the registry's (tiltsitl/base/params.py): name (at most 16
    characters, upper case), default, range and unit in the user's unit; ``scale`` turns it into the SI value
    the controller reads (math.pi / 180 for degrees)."""

    name: str
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str
    scale: float = 1.0
    integer: bool = False


@dataclass(frozen=True)
class Controller:
    """What a controller file declares: its name, its two functions (``observe`` may be None: nothing to
    observe) and its parameters."""

    name: str
    control: Callable
    observe: Callable | None = None
    params: tuple[Parameter, ...] = ()


def _no_observation(t, state, dt, airframe, params, memory, applied):
    return None


@dataclass(frozen=True)
class Loaded:
    """A loaded, compiled and probed user controller: ``spec`` resolved (a file's path absolute, its NAME
    given), ``functions`` go to the kernel, ``params`` are the registry's Params (slot = their place in the
    contract's ``params``), ``py_control`` / ``py_observe`` the Python functions."""

    spec: str
    name: str
    params: tuple[Param, ...]
    functions: tuple = field(repr=False)
    py_control: Callable = field(repr=False)
    py_observe: Callable = field(repr=False)

    def param_values(self, values: dict[str, float] | None = None) -> np.ndarray:
        """(16,) the ``params`` array the controller reads (SI units): defaults under ``values``."""
        out = np.zeros(CTL_PARAM_SLOTS)
        for p in self.params:
            out[p.slot] = (values or {}).get(p.name, p.default) * p.scale
        return out


_LOADED: dict[tuple[str, bool], Loaded] = {}   # (resolved spec, compiled) -> the controller


def load(spec: str | Path, base: str | Path | None = None, compiled: bool = True) -> Loaded:
    """The controller ``spec`` names: a file (``path.py`` or ``path.py:NAME``, relative to ``base`` when
    given) or a module (``package.module:NAME``); NAME defaults to CONTROLLER. With ``compiled`` False (the
    Python path, ``python_relay``) numba does not see it: it is probed as Python. Raises ControllerError."""
    spec = str(spec)
    path_text, _, attr = spec.rpartition(":") if _has_attr(spec) else (spec, "", "")
    attr = attr or "CONTROLLER"
    key = f"{_resolved(path_text, base)}:{attr}"   # the spec resolved: the same from wherever it is named
    if (key, compiled) in _LOADED:
        register(list(_LOADED[key, compiled].params))   # (again: the same parameters change nothing)
        return _LOADED[key, compiled]
    module = _import(path_text, base, spec)
    decl = getattr(module, attr, None)
    if not isinstance(decl, Controller):
        raise ControllerError(f"controller {spec}: {attr} is {'missing' if decl is None else type(decl).__name__}; "
                              f"the file must declare {attr} = Controller(name, control, observe, params) "
                              f"(examples/controllers/template.py)")
    params = _params(spec, decl)
    py_observe = decl.observe or _no_observation
    if compiled:
        functions = (_compile(spec, decl.control, CONTROL_SIGNATURE, "control"),
                     _compile(spec, py_observe, OBSERVE_SIGNATURE, "observe"))
    else:
        functions = _relay()
    loaded = Loaded(key, decl.name, params, functions, decl.control, py_observe)
    _probe(loaded, nb.njit(boundscheck=True, error_model="numpy") if compiled else (lambda fn: fn))
    register(list(params))
    _LOADED[key, compiled] = loaded
    return loaded


def _relay_control(t, state, reference, dt, airframe, params, memory, wrench):
    for i in range(WRENCH_SIZE):
        wrench[i] = memory[i]


def _relay_observe(t, state, dt, airframe, params, memory, applied):
    for i in range(WRENCH_SIZE):
        memory[WRENCH_SIZE + i] = applied[i]


def _relay():
    """The compiled stand-in of a Python controller (``compiled`` False): its wrench is memory[0:6], which the
    Python loop writes before each step, and it leaves the applied wrench in memory[6:12] for the Python
    observe (runner.simulate_python)."""
    return (_compile("python relay", _relay_control, CONTROL_SIGNATURE, "control"),
            _compile("python relay", _relay_observe, OBSERVE_SIGNATURE, "observe"))


def of_run(run) -> Loaded | None:
    """The user controller a mission run names (``Run.controller``), loaded; None for the built-in one."""
    return None if run.controller is None else load(run.controller)


def add_argument(parser) -> None:
    """The ``--controller`` and ``--python`` options of simulate, sweep and serve."""
    parser.add_argument("--controller", metavar="SPEC",
                        help="fly a user controller instead of the built-in one: a file (my_law.py, my_law.py:NAME) "
                             "or module:NAME, from examples/controllers/template.py (docs/controllers.md)")
    parser.add_argument("--python", action="store_true",
                        help="with --controller: run it as Python at the control rate, not compiled (simulate "
                             "only, one vehicle at a time: for laws numba cannot compile)")


def for_many(args, what: str) -> str | None:
    """The resolved spec of ``--controller`` for ``what`` (a sweep, the swarm: compiled only), None without
    one; ControllerError for --python, which runs one vehicle in Python."""
    if getattr(args, "python", False):
        raise ControllerError(f"--python runs one vehicle in Python (tiltsitl simulate); {what} needs a compiled "
                              f"controller: drop --python (the controller's first compile takes seconds)")
    spec = getattr(args, "controller", None)
    return load(spec).spec if spec else None


def _has_attr(spec: str) -> bool:
    """``x:NAME`` names an attribute (not a Windows drive's colon: NAME is an identifier)."""
    _, sep, attr = spec.rpartition(":")
    return bool(sep) and attr.isidentifier()


def _is_file(text: str) -> bool:
    return text.endswith(".py") or "/" in text or "\\" in text


def _resolved(text: str, base: Path | None) -> str:
    if not _is_file(text):
        return text
    p = Path(text).expanduser()
    return str((Path(base) / p if base is not None and not p.is_absolute() else p).resolve())


def _import(text: str, base: Path | None, spec: str):
    """The module of a file or a module name; ControllerError for a missing one or one that fails."""
    try:
        if not _is_file(text):
            return importlib.import_module(text)
        path = Path(_resolved(text, base))
        if not path.is_file():
            raise ControllerError(f"controller {spec}: no such file: {path}")
        # a name that is the same in every process, and for the same file moved or copied elsewhere (its
        # __pycache__ goes with it): numba's on-disk cache finds the module by it
        name = f"tiltsitl_user_controller_{hashlib.sha1(path.read_bytes()).hexdigest()[:12]}"
        loader_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module   # numba's cache and pickling find the module by name
        loader_spec.loader.exec_module(module)
        return module
    except ControllerError:
        raise
    except ModuleNotFoundError as e:
        if not _is_file(text) and e.name and text.startswith(e.name):
            raise ControllerError(f"controller {spec}: no such module: {text}") from None
        raise ControllerError(f"controller {spec}: import failed: {_where(e)}") from None
    except Exception as e:  # noqa: BLE001 - whatever the user's file raises, said with its line
        raise ControllerError(f"controller {spec}: import failed: {_where(e)}") from None


def _where(e: BaseException) -> str:
    """``Type: message (file, line N)`` of the innermost frame of the user's code."""
    frames = traceback.extract_tb(e.__traceback__)
    here = [f for f in frames if "importlib" not in f.filename and not f.filename.startswith("<frozen")]
    loc = f" ({here[-1].filename}, line {here[-1].lineno})" if here else ""
    if isinstance(e, SyntaxError) and e.lineno:
        loc = f" ({e.filename}, line {e.lineno})"
    return f"{type(e).__name__}: {e}{loc}"


def _params(spec: str, decl: Controller) -> tuple[Param, ...]:
    """The declared parameters as registry Params, checked: names, ranges, defaults, count."""
    if len(decl.params) > CTL_PARAM_SLOTS:
        raise ControllerError(f"controller {spec}: {len(decl.params)} parameters, at most {CTL_PARAM_SLOTS}")
    out, seen = [], set()
    for i, d in enumerate(decl.params):
        if not isinstance(d, Parameter):
            raise ControllerError(f"controller {spec}: params[{i}] is a {type(d).__name__}, expected a Parameter")
        if not NAME_RE.match(d.name):
            raise ControllerError(f"controller {spec}: parameter name {d.name!r}: expected upper-case letters, "
                                  f"digits and _, at most 16 characters, starting with a letter")
        if d.name in seen:
            raise ControllerError(f"controller {spec}: parameter {d.name} declared twice")
        seen.add(d.name)
        p = Param(d.name, float(d.default), float(d.minimum), float(d.maximum), d.unit,
                  f"{decl.name}: {d.description}", integer=d.integer, scale=float(d.scale), slot=i)
        try:
            if not p.minimum <= p.maximum:
                raise ParamError(f"{d.name}: minimum {p.minimum:g} above maximum {p.maximum:g}")
            p.check(p.default)
        except ParamError as e:
            raise ControllerError(f"controller {spec}: parameter default: {e}") from None
        old = BY_NAME.get(d.name)
        if old is not None and old.slot < 0:
            raise ControllerError(f"controller {spec}: parameter {d.name} is a built-in parameter's name "
                                  f"({old.description}); choose another")
        out.append(p)
    return tuple(out)


_LINE_RE = re.compile(r'File "([^"]+)", line (\d+)')


def _compile(spec: str, fn: Callable, signature, role: str):
    """``fn`` compiled as a C-callable of ``signature`` (cached on disk by numba); a typing error names the
    function, its file and line."""
    if not callable(fn):
        raise ControllerError(f"controller {spec}: {role} is a {type(fn).__name__}, expected a function")
    try:
        try:
            return nb.cfunc(signature, cache=True, error_model="numpy")(fn)
        except Exception:  # noqa: BLE001 - a stale or unreadable cache entry as well: compile it afresh
            return nb.cfunc(signature, cache=False, error_model="numpy")(fn)
    except Exception as e:  # noqa: BLE001 - numba's TypingError, LoweringError, UnsupportedError...
        text = str(e)
        # (numba names a file relative to the working directory: the absolute path says which file it is)
        lines = [f"{os.path.abspath(m.group(1))}, line {m.group(2)}" for m in _LINE_RE.finditer(text)]
        code = getattr(fn, "__code__", None)
        where = lines[0] if lines else (f"{code.co_filename}, line {code.co_firstlineno}" if code else "?")
        # numba's own words after its "Failed in ... pipeline" lines: what did not type, and with which types
        said = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("Failed in")]
        first = " ".join(said[:3]) if said else text
        raise ControllerError(f"controller {spec}: numba cannot compile {role} function "
                              f"{getattr(fn, '__name__', '?')} ({where}): {first}") from None


def _probe(c: Loaded, check) -> None:
    """One call of each function from the hover state of the default airframe, compiled with bounds checks
    (``check``: numba.njit(boundscheck=True), or as Python): an index outside an array, an entry of the
    wrench left unwritten, NaN or inf are refused here."""
    af = airframes.load()
    airframe = np.array([float(v) for name, _ in AIRFRAME_COLUMNS for v in np.atleast_1d(getattr(af, name))])
    state = np.zeros(STATE_SIZE)
    state[6] = 1.0   # the attitude quaternion's w: level
    ref = hold_setpoint()
    prm, mem = c.param_values(), np.zeros(MEMORY_SIZE)
    wrench = np.full(WRENCH_SIZE, np.nan)
    try:
        check(c.py_control)(0.0, state, ref, 0.001, airframe, prm, mem, wrench)
        check(c.py_observe)(0.0, state, 0.001, airframe, prm, mem, np.zeros(WRENCH_SIZE))
    except Exception as e:  # noqa: BLE001 - IndexError from the bounds check, or the user's own raise
        raise ControllerError(f"controller {c.spec}: the probe call from hover failed: {_where(e)} (the arrays: "
                              f"state {STATE_SIZE}, reference {SETPOINT.size}, airframe {AIRFRAME_SIZE}, params "
                              f"{CTL_PARAM_SLOTS}, memory {MEMORY_SIZE}, wrench {WRENCH_SIZE})") from None
    bad = [i for i in range(WRENCH_SIZE) if not np.isfinite(wrench[i])]
    if bad:
        raise ControllerError(f"controller {c.spec}: control must write all {WRENCH_SIZE} entries of wrench "
                              f"(force NED N, moment FRD N m) with finite numbers; from hover entries {bad} are "
                              f"{[float(wrench[i]) for i in bad]}")
