"""The PARAM protocol over the parameter registry (``tiltsitl.base.params``).

Every registry parameter is listed, in registry order (that order is ``param_index``), as a float
(MAV_PARAM_TYPE_REAL32, whole-number parameters too) in the user's unit. A parameter of the core's
row is read from and written to that row, so a change takes effect at the next control step; the
shell's own parameters (failsafe timeout, takeoff, home, system id) live in ``ParamStore.shell``.
A change is refused, and nothing changes, when the name is unknown, the value out of range, or the
control loop would be unstable with it (``tiltsitl.control.stability.check``).
"""

from __future__ import annotations

import importlib

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.params import BY_NAME, PARAMS, ROW, ParamError, lookup
from tiltsitl.mavlink.wire import param_refusal
from tiltsitl.plant import sensors

STABILITY_MODULE = "tiltsitl.control.stability"


def stability_check():
    """The stability check if the project has it (imported on first use), else None."""
    try:
        return importlib.import_module(STABILITY_MODULE).check
    except ModuleNotFoundError:
        return None


class ParamStore:
    """Current values (user units) of every parameter: ``row`` is the core's parameter row of the
    vehicle (written in place), ``shell`` the values of the parameters that are not in it."""

    def __init__(self, row: np.ndarray, overrides: dict[str, float] | None = None):
        self.row = row
        self.names = [p.name for p in PARAMS]
        self.index_of = {name: i for i, name in enumerate(self.names)}
        self.shell = {p.name: float(p.default) for p in PARAMS if not p.in_row}
        # the row's parameters: name -> (column, scale); ``get`` runs many times a step, in every vehicle
        self._in_row = {p.name: (getattr(ROW, p.name), p.scale) for p in PARAMS if p.in_row}
        self.changes = 0   # ``set`` calls that took effect (what is derived from the values is made again)
        for name, value in (overrides or {}).items():
            p = lookup(name)
            if not p.in_row:
                self.shell[p.name] = p.check(value)

    def get(self, name: str) -> float:
        """The value of ``name`` (canonical spelling; KeyError for an unknown one), in user units."""
        col = self._in_row.get(name)
        if col is None:
            return self.shell[name]
        return float(self.row[col[0]]) / col[1]

    def set(self, name: str, value: float) -> str:
        """Set ``name`` (any case) to ``value``; returns the canonical name. Raises ParamError (unknown
        name, bad value) or ValueError (the loop would be unstable), changing nothing."""
        p = lookup(name)
        v = p.check(value)
        if not p.in_row:
            self.shell[p.name] = v
            self.changes += 1
            return p.name
        col = getattr(ROW, p.name)
        candidate = self.row.copy()
        candidate[col] = v * p.scale
        check = stability_check()
        if check is not None:
            check(candidate)
        sensors.check(candidate)  # a delay the buffer cannot hold, an estimator gain that overshoots
        self.row[col] = candidate[col]
        self.changes += 1
        return p.name


def param_value(store: ParamStore, name: str) -> mavlink.MAVLink_param_value_message:
    return mavlink.MAVLink_param_value_message(name.encode("ascii"), store.get(name), mavlink.MAV_PARAM_TYPE_REAL32,
                                               len(store.names), store.index_of[name])


def param_list(store: ParamStore) -> list[mavlink.MAVLink_param_value_message]:
    return [param_value(store, name) for name in store.names]


def requested_name(store: ParamStore, msg) -> str:
    """The parameter a PARAM_REQUEST_READ names (param_index, or param_id when the index is -1).
    Raises ParamError."""
    if msg.param_index >= 0:
        if msg.param_index >= len(store.names):
            raise ParamError(f"parameter index {msg.param_index} out of range (0..{len(store.names) - 1})")
        return store.names[msg.param_index]
    return lookup(_param_id(msg)).name


def apply_set(store: ParamStore, msg) -> tuple[str | None, str | None]:
    """PARAM_SET -> (name to answer with PARAM_VALUE or None if unknown, refusal text or None); the
    refusal is worded as ``wire.param_refusal`` says, which ground stations match."""
    name = _param_id(msg)
    try:
        return store.set(name, msg.param_value), None
    except (ParamError, ValueError) as e:
        known = name.upper() if name.upper() in BY_NAME else None
        return known, param_refusal(name, str(e))


def _param_id(msg) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.split("\0", 1)[0]
