"""Facts of the wire that more than one side relies on, each written once.

Where pymavlink's ``mavutil`` or its dialect already has a fact (message ids, enum values, PX4 mode
numbers, the packet layout), that is the source and this module names it; what is ours (the run
marker, the reset command, the grouping of the type_mask bits) is defined here.
``tests/mavlink/test_wire.py`` checks each against the dialect, pymavlink's packing and the specs.
"""

from __future__ import annotations

import re
import struct

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import SETPOINT
from tiltsitl.base.params import BY_NAME

# The MAVLink packet: magic byte and header (the magic included), payload, checksum, then in MAVLink 2
# the signature when incompat_flags has MAVLINK_IFLAG_SIGNED.
V1_MAGIC, V2_MAGIC = mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2
V1_HEADER_BYTES, V2_HEADER_BYTES = mavlink.HEADER_LEN_V1, mavlink.HEADER_LEN_V2
CHECKSUM_BYTES = 2                                    # CRC-16/MCRF4XX, little-endian
SIGNATURE_BYTES = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # link id (1), timestamp (6), signature (6)

STATUSTEXT_CHARS = 50   # STATUSTEXT.text is char[50]; longer texts go out as chunks (id, chunk_seq)

# Simulator only, the SITL's and ``tilt-gcs fly``'s: put the vehicle at rest at a pose (params 1-6: x, y,
# z NED m, roll, pitch, yaw deg); the COMMAND_ACK's result_param2 is the time_boot_ms of the reset.
RESET_POSE_COMMAND = mavlink.MAV_CMD_USER_1

# type_mask "ignore" bits of (SET_)POSITION_TARGET_LOCAL_NED and (SET_)ATTITUDE_TARGET, per component
# (x, y, z; roll, pitch, yaw), in field order: what a sender sets for NaN, a receiver reads.
POS_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE,
              mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VEL_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE,
              mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
ACC_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE, mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE,
              mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
HEADING_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
RATE_IGNORE = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
               mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
               mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)

# The SITL refuses a PARAM_SET with a STATUSTEXT "param set refused: NAME: reason" (NAME as the PARAM_SET
# spelt it, at most 16 characters, so it always lies in the first 50-character chunk), then, for a known
# name, the PARAM_VALUE of the value it kept. A ground station ends its wait for the echo on that text alone.
PARAM_SET_REFUSED = "param set refused: "
_PARAM_REFUSAL = re.compile(re.escape(PARAM_SET_REFUSED) + r"([^:\s]+): ")


def param_refusal(name: str, reason: str) -> str:
    """The STATUSTEXT refusing PARAM_SET ``name``; a reason that starts with the name says it only once."""
    lead = f"{name}: "
    return PARAM_SET_REFUSED + lead + (reason[len(lead):] if reason.upper().startswith(lead.upper()) else reason)


def refused_param(text: str) -> str | None:
    """The parameter name (as sent) a STATUSTEXT refuses, or None when the text is no PARAM_SET refusal."""
    m = _PARAM_REFUSAL.match(text)
    return m.group(1) if m else None


# PARAM_VALUE / PARAM_SET carry every value in one float field. PX4 declares
# MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE and does it (src/modules/mavlink/mavlink_parameters.cpp,
# send_param: memcpy of the int32 into param_value): an INT32 (or the UINT32 of _HASH_CHECK) travels as its
# 4 little-endian bytes reinterpreted as a float32, a REAL32 as itself.
_INT_FORMATS = {mavlink.MAV_PARAM_TYPE_INT32: "<i", mavlink.MAV_PARAM_TYPE_UINT32: "<I"}


def param_field(value: float, param_type: int) -> float:
    """The float field of PARAM_VALUE / PARAM_SET that carries ``value`` as ``param_type`` (bytewise)."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return value
    if value != int(value):
        raise ValueError(f"{value:g} is no whole number: an integer parameter carries none")
    return struct.unpack("<f", struct.pack(fmt, int(value)))[0]


def param_from_field(field: float, param_type: int) -> float:
    """The value a PARAM_VALUE / PARAM_SET float field carries as ``param_type`` (bytewise; the inverse of
    ``param_field``)."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(field)
    return float(struct.unpack(fmt, struct.pack("<f", field))[0])


def param_type_of(integer: bool) -> int:
    """PX4's two parameter types on the wire: INT32 for its integer parameters, REAL32 for the rest."""
    return mavlink.MAV_PARAM_TYPE_INT32 if integer else mavlink.MAV_PARAM_TYPE_REAL32


# PX4 starts a parameter list with this one (mavlink_parameters.cpp, HASH_PARAM): the CRC32 of every
# name and value, as UINT32, its param_index PX4's -1 in the uint16 field
HASH_CHECK = "_HASH_CHECK"
HASH_CHECK_INDEX = 0xFFFF


def is_parameter(param_value) -> bool:
    """A received PARAM_VALUE that carries a parameter (not the _HASH_CHECK of a list)."""
    return statustext_text(param_value.param_id) != HASH_CHECK


def param_value_of(msg) -> float:
    """The value a received PARAM_VALUE (or PARAM_SET) carries, decoded by its param_type."""
    return param_from_field(msg.param_value, msg.param_type)


def param_set(target_system: int, target_component: int, name: str, value: float) -> mavlink.MAVLink_param_set_message:
    """PARAM_SET of ``name`` in the registry's type (INT32 for an integer parameter, bytewise; REAL32 for
    the rest and for a name the registry does not know)."""
    p = BY_NAME.get(name.upper())
    kind = param_type_of(p is not None and p.integer)
    return mavlink.MAVLink_param_set_message(target_system, target_component, name.encode("ascii"),
                                             param_field(value, kind), kind)


# tilt-gcs marks in its log when a run's reference started: a STATUSTEXT of its own, ignored by the vehicle
MARKER_PATTERN = re.compile(r"tilt-gcs t0 (\d+) ms run (\S*)$")


def statustext_text(value) -> str:
    """A MAVLink char[] field as text: bytes decoded as UTF-8 ('replace'), cut at the first NUL."""
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    return value.split("\0", 1)[0]


def marker(run_name: str, t0_ms: int):
    """A STATUSTEXT from the ground station that records in its log when the run's reference started
    (the vehicle ignores it; ``report`` reads it back with ``read_marker``)."""
    text = f"tilt-gcs t0 {int(t0_ms)} ms run {run_name}"[:STATUSTEXT_CHARS]
    return mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, text.encode(), 0, 0)


def read_marker(text: str) -> tuple[int, str, bool] | None:
    """(t0_ms, run name, whether the name was cut short) of a ``marker`` text, else None."""
    m = MARKER_PATTERN.match(text)
    return (int(m.group(1)), m.group(2), len(text) >= STATUSTEXT_CHARS) if m else None


def mask_of(bits) -> int:
    """The type_mask with every bit of ``bits`` set (``mask_of(POS_IGNORE)``: the position ignored)."""
    mask = 0
    for bit in bits:
        mask |= bit
    return mask


# --- mission microservice extensions that pymavlink 2.4.50's common dialect lacks ------------------
# MISSION_COUNT.opaque_id, MISSION_ACK.opaque_id (uint32) and MISSION_CURRENT's mission_id, fence_id,
# rally_points_id (uint32 each) are MAVLink 2 extension fields: appended after the base payload, outside
# the CRC_EXTRA (which covers only the base fields), so the dialect's own message with the extra bytes
# packed after it is the extended message. Receivers that know only the base fields ignore them.

EXTENSION_IDS = struct.Struct("<I")
# Payload bytes that the current common.xml adds to a message beyond pymavlink 2.4.50's dialect: a
# parser must take them (and the dialect's decoder ignores them): the opaque ids of the mission
# messages, and SET_ATTITUDE_TARGET's thrust_body (float[3]).
NEWER_EXTENSION_BYTES = {
    mavlink.MAVLINK_MSG_ID_MISSION_COUNT: 4,
    mavlink.MAVLINK_MSG_ID_MISSION_ACK: 4,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 12,
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: 12,
}
MAVLINK2_HEADER = 10   # bytes before the payload of a MAVLink 2 packet


class MissionCount(mavlink.MAVLink_mission_count_message):
    """MISSION_COUNT with its ``opaque_id`` extension (the plan's id; 0: none)."""

    def __init__(self, target_system: int, target_component: int, count: int, mission_type: int = 0,
                 opaque_id: int = 0):
        super().__init__(target_system, target_component, count, mission_type)
        self.opaque_id = opaque_id

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.count, self.target_system, self.target_component, self.mission_type)
        return self._pack(mav, self.crc_extra, payload + EXTENSION_IDS.pack(self.opaque_id), force_mavlink1)


class MissionAck(mavlink.MAVLink_mission_ack_message):
    """MISSION_ACK with its ``opaque_id`` extension (the plan now stored, on an accepted upload)."""

    def __init__(self, target_system: int, target_component: int, type: int, mission_type: int = 0,  # noqa: A002
                 opaque_id: int = 0):
        super().__init__(target_system, target_component, type, mission_type)
        self.opaque_id = opaque_id

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.target_system, self.target_component, self.type, self.mission_type)
        return self._pack(mav, self.crc_extra, payload + EXTENSION_IDS.pack(self.opaque_id), force_mavlink1)


class MissionCurrent(mavlink.MAVLink_mission_current_message):
    """MISSION_CURRENT with the ids of the plans on board (mission_id, fence_id, rally_points_id). Its
    layout (``fieldnames``, ``unpacker``) names the extension fields too, so the batch encoder frames it
    as it frames any message of the dialect."""

    _BASE = mavlink.MAVLink_mission_current_message
    IDS = ("mission_id", "fence_id", "rally_points_id")
    fieldnames = [*_BASE.fieldnames, *IDS]
    ordered_fieldnames = [*_BASE.ordered_fieldnames, *IDS]
    array_lengths = [*_BASE.array_lengths, 0, 0, 0]
    unpacker = struct.Struct(_BASE.unpacker.format + "III")

    def __init__(self, seq: int, total: int, mission_state: int, mission_mode: int, mission_id: int = 0,
                 fence_id: int = 0, rally_points_id: int = 0):
        super().__init__(seq, total, mission_state, mission_mode)
        self.mission_id, self.fence_id, self.rally_points_id = mission_id, fence_id, rally_points_id

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(*(getattr(self, name) for name in self.ordered_fieldnames))
        return self._pack(mav, self.crc_extra, payload, force_mavlink1)


# SET_ATTITUDE_TARGET's thrust_body (float[3], after the 39 bytes of the base payload) and the type_mask
# bit that says it is to be used (common.xml's ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET)
SET_ATTITUDE_TARGET_BASE = 39
THRUST_BODY_SET = 32
THRUST_BODY = struct.Struct("<3f")


class SetAttitudeTarget(mavlink.MAVLink_set_attitude_target_message):
    """SET_ATTITUDE_TARGET with its ``thrust_body`` extension (PX4's fully actuated setpoint)."""

    def __init__(self, time_boot_ms: int, target_system: int, target_component: int, type_mask: int, q, body_roll_rate,
                 body_pitch_rate, body_yaw_rate, thrust, thrust_body=(0.0, 0.0, 0.0)):
        super().__init__(time_boot_ms, target_system, target_component, type_mask, q, body_roll_rate, body_pitch_rate,
                         body_yaw_rate, thrust)
        self.thrust_body = tuple(thrust_body)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.time_boot_ms, *self.q, self.body_roll_rate, self.body_pitch_rate,
                                     self.body_yaw_rate, self.thrust, self.target_system, self.target_component,
                                     self.type_mask)
        return self._pack(mav, self.crc_extra, payload + THRUST_BODY.pack(*self.thrust_body), force_mavlink1)


def thrust_body(msg) -> tuple[float, float, float]:
    """The thrust_body of a received SET_ATTITUDE_TARGET, read from its raw packet (zeros when cut off)."""
    buf = bytes(msg.get_msgbuf())
    payload = buf[MAVLINK2_HEADER:MAVLINK2_HEADER + buf[1]] + bytes(SET_ATTITUDE_TARGET_BASE + THRUST_BODY.size)
    return THRUST_BODY.unpack_from(payload, SET_ATTITUDE_TARGET_BASE)


def extension_ids(msg, base_size: int, count: int) -> tuple[int, ...]:
    """The ``count`` uint32 extension fields after a received MAVLink 2 message's ``base_size`` payload
    bytes, read from its raw packet (``get_msgbuf()``: 10 header bytes, the payload length at byte 1).
    MAVLink 2 trims trailing zero bytes: what is missing is 0."""
    buf = bytes(msg.get_msgbuf())
    payload = buf[MAVLINK2_HEADER:MAVLINK2_HEADER + buf[1]] + bytes(base_size + 4 * count)
    return tuple(EXTENSION_IDS.unpack_from(payload, base_size + 4 * i)[0] for i in range(count))


# PROTOCOL_VERSION (id 300), which pymavlink 2.4.50's common dialect lacks: MAVLink's minimal.xml, its layout
# and CRC_EXTRA 217 as the C library has them (mavlink_msg_protocol_version.h: 22 bytes)
class ProtocolVersion(mavlink.MAVLink_message):
    """PROTOCOL_VERSION: the MAVLink versions the vehicle speaks (version, min_version, max_version as
    100 x the major version) and the hashes of the definitions and library it was built with."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int, spec_version_hash=(0,) * 8,
                 library_version_hash=(0,) * 8):
        mavlink.MAVLink_message.__init__(self, ProtocolVersion.id, ProtocolVersion.msgname)
        self._fieldnames = ProtocolVersion.fieldnames
        self._instance_field, self._instance_offset = None, -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = list(spec_version_hash), list(library_version_hash)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, *self.spec_version_hash,
                                     *self.library_version_hash)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1)


# --- lockstep (tiltsitl serve --lockstep, tilt-gcs fly --lockstep; docs/mavlink.md, "Lockstep") ---
# Simulator only: take (param1 1) or give back (param1 0) the lockstep clock; param2 the hold (ms, >= 0): how far
# past the latest time it names each answer of the holder lets the simulation run (0: only to that time)
LOCKSTEP_COMMAND = mavlink.MAV_CMD_USER_3
LOCKSTEP_TAKE, LOCKSTEP_RELEASE = 1.0, 0.0

# The exact setpoint: one SETPOINT row (tiltsitl.base.layout: position, velocity, acceleration, attitude,
# body rates and their derivative, the two modes) in float64 and the time_boot_ms from which it is in force,
# in a V2_EXTENSION. SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET carry float32, whose rounding
# (1e-7 of the value) would keep a flown run from equalling its headless twin; this carries what they would,
# unrounded. Its message_type lies in MAVLink's range for local experiments (above 32767, common.xml).
EXACT_SETPOINT_TYPE = 0xA11C
_EXACT_FORMAT = struct.Struct(f"<I{SETPOINT.size}d")
V2_EXTENSION_PAYLOAD_BYTES = 249


def exact_setpoint(row, time_boot_ms: int, target_system: int,
                   target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1) -> mavlink.MAVLink_v2_extension_message:
    """The V2_EXTENSION carrying SETPOINT ``row`` (float64) in force from ``time_boot_ms``."""
    data = _EXACT_FORMAT.pack(int(time_boot_ms) % (1 << 32), *(float(v) for v in row))
    payload = list(data) + [0] * (V2_EXTENSION_PAYLOAD_BYTES - len(data))
    return mavlink.MAVLink_v2_extension_message(0, target_system, target_component, EXACT_SETPOINT_TYPE, payload)


def is_exact_setpoint(msg) -> bool:
    return msg.get_type() == "V2_EXTENSION" and msg.message_type == EXACT_SETPOINT_TYPE


def exact_setpoint_of(msg) -> tuple[int, tuple[float, ...]]:
    """(time_boot_ms, SETPOINT row) of an ``exact_setpoint`` message (MAVLink 2 cuts the payload's trailing
    zeros: they are put back)."""
    data = bytes(msg.payload)[:_EXACT_FORMAT.size]
    data += bytes(_EXACT_FORMAT.size - len(data))
    time_boot_ms, *row = _EXACT_FORMAT.unpack(data)
    return time_boot_ms, tuple(row)


# PARAM_EXT_SET with a MAV_PARAM_EXT_TYPE_REAL64 value (its 8 bytes, little-endian, at the start of the
# char[128] param_value, as MAVLink's extended parameter protocol stores a value): a parameter set without
# PARAM_SET's float32 rounding (0.2 stays 0.2), which a flown run needs to equal its headless twin. The
# vehicle answers PARAM_EXT_ACK. pymavlink cuts a char[] field at its first NUL, so the value is read from
# the raw payload (``param_ext_value``).
PARAM_EXT_VALUE_OFFSET = 18    # payload bytes before param_value: target_system, target_component, param_id[16]


def param_ext_set(target_system: int, target_component: int, name: str,
                  value: float) -> mavlink.MAVLink_param_ext_set_message:
    return mavlink.MAVLink_param_ext_set_message(target_system, target_component, name.encode("ascii"),
                                                 struct.pack("<d", float(value)), mavlink.MAV_PARAM_EXT_TYPE_REAL64)


def param_ext_value(msg) -> float:
    """The REAL64 value of a received PARAM_EXT_SET or PARAM_EXT_ACK (ValueError for another type)."""
    if msg.param_type != mavlink.MAV_PARAM_EXT_TYPE_REAL64:
        raise ValueError(f"param_type {msg.param_type}: only MAV_PARAM_EXT_TYPE_REAL64 is taken")
    offset = PARAM_EXT_VALUE_OFFSET if msg.get_type() == "PARAM_EXT_SET" else PARAM_EXT_VALUE_OFFSET - 2
    buf = bytes(msg.get_msgbuf())
    payload = buf[V2_HEADER_BYTES:V2_HEADER_BYTES + buf[1]]   # the packet's payload, trailing zeros cut
    raw = payload[offset:offset + 8]
    return struct.unpack("<d", raw + bytes(8 - len(raw)))[0]
