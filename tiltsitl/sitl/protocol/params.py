"""The PARAM protocol over the parameter registry (``tiltsitl.base.params``).

Every registry parameter is listed, in registry order (that order is ``param_index``), in the user's
unit, as PX4 sends it (src/modules/mavlink/mavlink_parameters.cpp): PX4's integer parameters as
MAV_PARAM_TYPE_INT32, encoded bytewise (``wire.param_field``), the rest as REAL32. A PARAM_REQUEST_LIST
starts with ``_HASH_CHECK`` (index -1, UINT32: PX4's CRC32 of every name and value, ``param_hash``), by
which QGroundControl knows that its cached copy is current. A parameter of the core's row is read from
and written to that row, so a change takes effect at the next control step; the shell's own parameters
(failsafe timeout, takeoff, home, system id) live in ``ParamStore.shell``. A change is refused, and
nothing changes, when the name is unknown (PX4's PARAM_ERROR DOES_NOT_EXIST), the PARAM_SET's type is
not the parameter's (PX4 then answers nothing), the value is out of range, or the control loop would be
unstable with it (``tiltsitl.control.stability.check``).
"""

from __future__ import annotations

import importlib
import struct
import zlib

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.params import ALIASES, BY_NAME, PARAMS, ParamError, column, lookup
from tiltsitl.mavlink.wire import (HASH_CHECK, HASH_CHECK_INDEX, param_ext_value, param_field, param_from_field,
                                   param_refusal, param_type_of)
from tiltsitl.plant import sensors
from tiltsitl.sitl import kernel_switch
from tiltsitl.sitl.kernel_switch import KERNEL_PARAMS

CRC32_MASK = 0xFFFFFFFF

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

    def __init__(self, row: np.ndarray, overrides: dict[str, float] | None = None, kernels=None):
        self.row = row
        # ``kernel_switch.Kernels`` (a server's): a change that needs a kernel not compiled yet waits in
        # ``deferred`` (name -> value) while it compiles in the background; None: every change at once
        self.kernels = kernels
        self.deferred: dict[str, float] = {}
        self._announce: str | None = None   # what the next ``switch_kernel`` says of a change it defers
        self.names = [p.name for p in PARAMS]
        self.index_of = {name: i for i, name in enumerate(self.names)}
        self.shell = {p.name: float(p.default) for p in PARAMS if not p.in_row}
        # the row's parameters: name -> (column, scale); ``get`` runs many times a step, in every vehicle
        self._in_row = {p.name: (column(p), p.scale) for p in PARAMS if p.in_row}
        self.changes = 0   # ``set`` calls that took effect (what is derived from the values is made again)
        for name, value in (overrides or {}).items():
            p = lookup(name)
            if not p.in_row:
                self.shell[p.name] = p.check(value)

    def get(self, name: str) -> float:
        """The value of ``name`` (canonical spelling; KeyError for an unknown one), in user units."""
        col = self._in_row.get(name)
        if col is None:
            targets = ALIASES.get(name)
            return self.get(targets[0]) if targets else self.shell[name]
        if self.deferred and name in self.deferred:   # set, not yet in the row: what was set is what it reads
            return self.deferred[name]
        return float(self.row[col[0]]) / col[1]

    def set(self, name: str, value: float) -> str:
        """Set ``name`` (any case) to ``value``; returns the canonical name. Raises ParamError (unknown
        name, bad value) or ValueError (the loop would be unstable), changing nothing."""
        p = lookup(name)
        v = p.check(value)
        targets = ALIASES.get(p.name)
        if targets:   # every target or none
            before = [self.get(t) for t in targets]
            try:
                for t in targets:
                    self.set(t, v)
            except (ParamError, ValueError):
                for t, old in zip(targets, before):
                    self.set(t, old)
                raise
            return p.name
        if not p.in_row:
            self.shell[p.name] = v
            self.changes += 1
            return p.name
        col = column(p)
        candidate = self._row_with(self.deferred)
        candidate[col] = v * p.scale
        check = stability_check()
        if check is not None:
            check(candidate)
        sensors.check(candidate)  # a delay the buffer cannot hold, an estimator gain that overshoots
        self.changes += 1
        if self.kernels is not None and p.name in KERNEL_PARAMS:
            self.deferred.pop(p.name, None)
            variant = self.kernels.needed(self.row, candidate)
            if self.kernels.ready(variant, force_check=True):
                self.deferred.clear()
                self.row[:] = candidate       # this value and any that waited: the row's kernel columns
                self.kernels.switched(variant)
            else:
                self.deferred[p.name] = v
                self._announce = f"compiling {kernel_switch.describe(variant)} in the background"
                self.kernels.prepare(variant)
            return p.name
        self.row[col] = candidate[col]
        return p.name

    def _row_with(self, values: dict[str, float]) -> np.ndarray:
        """A copy of the row with ``values`` (user units) written in."""
        row = self.row.copy()
        for name, value in values.items():
            column, scale = self._in_row[name]
            row[column] = value * scale
        return row

    def switch_kernel(self) -> list[str]:
        """Called between two calls of the core (a logic pass): the deferred values go into the row once the
        kernel they need is ready (loaded or cached), or are dropped if its compile failed. The texts to say."""
        if not self.deferred:
            return []
        candidate = self._row_with(self.deferred)
        variant = self.kernels.needed(self.row, candidate)
        what = ", ".join(f"{name} {value:g}" for name, value in self.deferred.items())
        said, self._announce = ([f"{what}: {self._announce}; flying on the kernel it has until then"]
                                if self._announce else []), None
        if self.kernels.ready(variant):
            self.deferred.clear()
            self.row[:] = candidate
            self.kernels.switched(variant)
            return said + [f"{what} in effect: {kernel_switch.describe(variant)} is loaded"]
        code = self.kernels.failed(variant)
        if code is None:
            return said
        self.deferred.clear()
        self.changes += 1
        return said + [f"{what} not applied: compiling {kernel_switch.describe(variant)} failed (exit code {code})"]


def param_type(name: str) -> int:
    """MAV_PARAM_TYPE of a registry parameter: INT32 for PX4's integer ones, else REAL32."""
    return param_type_of(BY_NAME[name].integer)


def value_bytes(store: ParamStore, name: str) -> bytes:
    """The parameter's 4 bytes as PX4 stores them (int32 or float32, little-endian)."""
    return struct.pack("<f", param_field(store.get(name), param_type(name)))


def param_value(store: ParamStore, name: str) -> mavlink.MAVLink_param_value_message:
    kind = param_type(name)
    return mavlink.MAVLink_param_value_message(name.encode("ascii"), param_field(store.get(name), kind), kind,
                                               len(store.names), store.index_of[name])


def crc32_part(data: bytes, crc: int) -> int:
    """PX4's crc32part (src/lib/crc: the reflected CRC-32 table, no inversion before or after), which is
    zlib's CRC-32 with the inversions undone."""
    return zlib.crc32(data, crc ^ CRC32_MASK) ^ CRC32_MASK


def param_hash(store: ParamStore) -> int:
    """PX4's param_hash_check (src/lib/parameters/parameters.cpp): crc32part over every parameter in
    index order, its name (no NUL) then its 4 value bytes, from 0."""
    crc = 0
    for name in store.names:
        crc = crc32_part(value_bytes(store, name), crc32_part(name.encode("ascii"), crc))
    return crc


def hash_check(store: ParamStore) -> mavlink.MAVLink_param_value_message:
    """The ``_HASH_CHECK`` PARAM_VALUE: the hash as UINT32 (bytewise), index PX4's -1 (0xFFFF on the wire),
    the list's count."""
    return mavlink.MAVLink_param_value_message(HASH_CHECK.encode("ascii"),
                                               param_field(param_hash(store), mavlink.MAV_PARAM_TYPE_UINT32),
                                               mavlink.MAV_PARAM_TYPE_UINT32, len(store.names), HASH_CHECK_INDEX)


def param_list(store: ParamStore) -> list[mavlink.MAVLink_param_value_message]:
    """The answer to PARAM_REQUEST_LIST: ``_HASH_CHECK`` first, as PX4 (MavlinkParametersManager::send_one),
    then every parameter."""
    return [hash_check(store)] + [param_value(store, name) for name in store.names]


def does_not_exist(msg, name: str, index: int = -1) -> mavlink.MAVLink_param_error_message:
    """PX4's answer to a request or PARAM_SET for an unknown name or index (send_error
    MAV_PARAM_ERROR_DOES_NOT_EXIST), addressed to the sender."""
    return mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                               name.encode("ascii", "replace")[:16] if index < 0 else b"", index,
                                               mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)


def requested_name(store: ParamStore, msg) -> str:
    """The parameter a PARAM_REQUEST_READ names (param_index, or param_id when the index is -1).
    Raises ParamError."""
    if msg.param_index >= 0:
        if msg.param_index >= len(store.names):
            raise ParamError(f"parameter index {msg.param_index} out of range (0..{len(store.names) - 1})")
        return store.names[msg.param_index]
    return lookup(param_id(msg)).name


def apply_set(store: ParamStore, msg) -> tuple[str | None, str | None]:
    """PARAM_SET -> (name to answer with PARAM_VALUE or None, refusal text or None); the refusal is worded
    as ``wire.param_refusal`` says, which ground stations match. The value is decoded by the PARAM_SET's
    type (bytewise). A type that is not the parameter's is refused with no PARAM_VALUE, as PX4 does
    (mavlink_parameters.cpp: "param types mismatch", nothing sent)."""
    name = param_id(msg)
    known = name.upper() if name.upper() in BY_NAME else None
    if known is not None and msg.param_type != param_type(known):
        sent = mavlink.enums["MAV_PARAM_TYPE"].get(msg.param_type)
        sent_name = sent.name.removeprefix("MAV_PARAM_TYPE_") if sent else str(msg.param_type)
        wanted = mavlink.enums["MAV_PARAM_TYPE"][param_type(known)].name.removeprefix("MAV_PARAM_TYPE_")
        return None, param_refusal(name, f"type mismatch: sent as {sent_name}, the parameter is {wanted}")
    try:
        return store.set(name, param_from_field(msg.param_value, msg.param_type)), None
    except (ParamError, ValueError) as e:
        return known, param_refusal(name, str(e))


def apply_ext_set(store: ParamStore, msg) -> tuple[mavlink.MAVLink_param_ext_ack_message, str | None, str | None]:
    """PARAM_EXT_SET (MAVLink's extended parameter protocol, REAL64 only: ``wire.param_ext_set``) ->
    (PARAM_EXT_ACK, the canonical name when the value was taken, the refusal text otherwise). The value is
    set unrounded, checked as a PARAM_SET's (a known name, in range, a stable loop); the ACK carries the value
    now in force: PARAM_ACK_ACCEPTED, or PARAM_ACK_VALUE_UNSUPPORTED and nothing changes."""
    name = param_id(msg)
    try:
        canonical = store.set(name, param_ext_value(msg))
    except (ParamError, ValueError) as e:
        known = name.upper() if name.upper() in BY_NAME else None
        value = store.get(known) if known is not None else 0.0
        return param_ext_ack(name, value, mavlink.PARAM_ACK_VALUE_UNSUPPORTED), None, param_refusal(name, str(e))
    return param_ext_ack(canonical, store.get(canonical), mavlink.PARAM_ACK_ACCEPTED), canonical, None


def param_ext_ack(name: str, value: float, result: int) -> mavlink.MAVLink_param_ext_ack_message:
    return mavlink.MAVLink_param_ext_ack_message(name.encode("ascii", "replace")[:16], struct.pack("<d", value),
                                                 mavlink.MAV_PARAM_EXT_TYPE_REAL64, result)


def is_hash_check(msg) -> bool:
    """A PARAM_REQUEST_READ or PARAM_SET that names ``_HASH_CHECK`` (PX4 compares it exactly)."""
    return param_id(msg) == HASH_CHECK


def param_id(msg) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.split("\0", 1)[0]


# @PARAM/param.pck, the packed parameter file served over MAVFTP (``ftp``), in the format QGroundControl's
# ParameterManager::_parseParamFile and MAVProxy read: a header (magic, count, total: uint16 each), then per
# parameter a type byte (low nibble: 3 INT32, 4 FLOAT; high nibble: flags, 1 = a default follows), a length
# byte (high nibble: name length - 1, low nibble: characters shared with the previous name), the rest of the
# name, the value and, with the flag, the default (4 bytes little-endian each).
PCK_MAGIC, PCK_MAGIC_WITH_DEFAULTS = 0x671B, 0x671C
PCK_INT32, PCK_FLOAT = 3, 4
PCK_HAS_DEFAULT = 0x10
PCK_NAME_CHARS = 16
PCK_COMMON_MAX = 15    # the shared prefix must fit its nibble


def _common_prefix(a: str, b: str) -> int:
    n = 0
    while n < min(len(a), len(b), PCK_COMMON_MAX) and a[n] == b[n]:
        n += 1
    return min(n, len(b) - 1)   # at least one character of the name is written


def packed(store: ParamStore, with_defaults: bool = False) -> bytes:
    """Every parameter in the packed format, in index order; ``with_defaults``: the 0x671C variant, where a
    parameter away from its default carries the default too (MAVProxy asks ``?withdefaults=1``)."""
    out = bytearray(struct.pack("<HHH", PCK_MAGIC_WITH_DEFAULTS if with_defaults else PCK_MAGIC,
                                len(store.names), len(store.names)))
    previous = ""
    for name in store.names:
        p = BY_NAME[name]
        kind = param_type(name)
        value = value_bytes(store, name)
        default = struct.pack("<f", param_field(float(p.default), kind))
        flags = PCK_HAS_DEFAULT if with_defaults and default != value else 0
        common = _common_prefix(previous, name)
        rest = name[common:].encode("ascii")
        out += bytes([(PCK_INT32 if kind == mavlink.MAV_PARAM_TYPE_INT32 else PCK_FLOAT) | flags,
                      (len(rest) - 1) << 4 | common]) + rest + value + (default if flags else b"")
        previous = name
    return bytes(out)
