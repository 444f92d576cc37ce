"""Facts of the wire that more than one side relies on, each written once.

Where pymavlink's ``mavutil`` or its dialect already has a fact (message ids, enum values, PX4 mode
numbers, the packet layout), that is the source and this module names it; what is ours (the run
marker, the reset command, the grouping of the type_mask bits) is defined here.
``tests/mavlink/test_wire.py`` checks each against the dialect, pymavlink's packing and the specs.
"""

from __future__ import annotations

import re

from pymavlink.dialects.v20 import common as mavlink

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
