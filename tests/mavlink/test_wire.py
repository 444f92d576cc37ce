"""Every wire fact the project names once, checked against a source outside the project: the fields of
pymavlink's message classes, the common dialect's enums, the numbers of the MAVLink and PX4 specs
written out by hand, and the conventions of the shell."""

from __future__ import annotations

import argparse
import signal
import struct
import subprocess

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from tiltsitl.base import exitcodes
from tiltsitl.base.params import BY_NAME, ParamError, lookup
from tiltsitl.mavlink import modes, wire
from tiltsitl.mavlink.framing import Parser
from tiltsitl.sitl.protocol import replies

# --- STATUSTEXT ---------------------------------------------------------------------------------------

def test_statustext_chars_is_the_length_of_the_text_field():
    cls = mavlink.MAVLink_statustext_message
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    assert types["text"] == "char" and lengths["text"] == wire.STATUSTEXT_CHARS == 50


def test_a_text_of_statustext_chars_is_one_message_and_one_more_is_two_chunks():
    """What the field holds survives a pack/unpack whole; the vehicle's STATUSTEXTs cut at that length."""
    text = "".join(chr(ord("a") + i % 26) for i in range(wire.STATUSTEXT_CHARS))
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, text.encode(), 0, 0).pack(sender)
    decoded = mavlink.MAVLink(None).decode(bytearray(packet))
    assert wire.statustext_text(decoded.text) == text
    assert len(replies.statustexts(mavlink.MAV_SEVERITY_INFO, text, 1)) == 1
    chunks = replies.statustexts(mavlink.MAV_SEVERITY_INFO, text + "!", 7)
    assert [(c.id, c.chunk_seq) for c in chunks] == [(7, 0), (7, 1)]
    assert [len(c.text) for c in chunks] == [wire.STATUSTEXT_CHARS, 1]


# --- commands and type_mask bits -----------------------------------------------------------------------

def test_the_reset_command_is_mav_cmd_user_1():
    assert wire.RESET_POSE_COMMAND == 31010   # MAVLink common.xml: MAV_CMD_USER_1
    assert mavlink.enums["MAV_CMD"][wire.RESET_POSE_COMMAND].name == "MAV_CMD_USER_1"


@pytest.mark.parametrize("group, enum, names, values", [
    (wire.POS_IGNORE, "POSITION_TARGET_TYPEMASK", ("X", "Y", "Z"), (1, 2, 4)),
    (wire.VEL_IGNORE, "POSITION_TARGET_TYPEMASK", ("VX", "VY", "VZ"), (8, 16, 32)),
    (wire.ACC_IGNORE, "POSITION_TARGET_TYPEMASK", ("AX", "AY", "AZ"), (64, 128, 256)),
    (wire.RATE_IGNORE, "ATTITUDE_TARGET_TYPEMASK", ("BODY_ROLL_RATE", "BODY_PITCH_RATE", "BODY_YAW_RATE"), (1, 2, 4)),
])
def test_type_mask_groups_are_the_dialects_bits_in_field_order(group, enum, names, values):
    """The bits of common.xml (written out), each the enum entry of its component, x before y before z."""
    assert group == values
    assert [mavlink.enums[enum][bit].name for bit in group] == [f"{enum}_{n}_IGNORE" for n in names]
    assert wire.mask_of(group) == sum(values)


def test_heading_ignore_is_yaw_and_yaw_rate():
    entries = mavlink.enums["POSITION_TARGET_TYPEMASK"]
    assert wire.HEADING_IGNORE == 1024 | 2048
    assert {entries[1024].name, entries[2048].name} == {"POSITION_TARGET_TYPEMASK_YAW_IGNORE",
                                                         "POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE"}
    assert wire.mask_of(()) == 0


# --- PX4 modes -----------------------------------------------------------------------------------------

def test_px4_main_and_sub_mode_numbers_are_px4s():
    """px4_custom_mode.h (PX4-Autopilot src/modules/commander), written out."""
    assert (modes.MAIN_MANUAL, modes.MAIN_ALTCTL, modes.MAIN_POSCTL, modes.MAIN_AUTO, modes.MAIN_ACRO,
            modes.MAIN_OFFBOARD, modes.MAIN_STABILIZED) == (1, 2, 3, 4, 5, 6, 7)
    assert (modes.SUB_AUTO_READY, modes.SUB_AUTO_TAKEOFF, modes.SUB_AUTO_LOITER, modes.SUB_AUTO_MISSION,
            modes.SUB_AUTO_RTL, modes.SUB_AUTO_LAND) == (1, 2, 3, 4, 5, 6)


@pytest.mark.parametrize("mode, name", [
    (modes.MANUAL, "MANUAL"), (modes.ALTCTL, "ALTCTL"), (modes.POSCTL, "POSCTL"), (modes.ACRO, "ACRO"),
    (modes.OFFBOARD, "OFFBOARD"), (modes.STABILIZED, "STABILIZED"), (modes.TAKEOFF, "TAKEOFF"),
    (modes.HOLD, "LOITER"), (modes.MISSION, "MISSION"), (modes.RTL, "RTL"), (modes.LAND, "LAND"),
])
def test_pymavlinks_px4_decoder_reads_every_mode(mode, name):
    """mavutil.interpret_px4_mode unpacks custom_mode by its own masks, not by ours."""
    assert mavutil.interpret_px4_mode(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode) == name


# --- exit codes ----------------------------------------------------------------------------------------

def test_exit_codes_follow_the_shell():
    assert exitcodes.EXIT_INTERRUPTED == 128 + signal.SIGINT
    assert subprocess.run(["true"]).returncode == exitcodes.EXIT_OK
    assert subprocess.run(["false"]).returncode == exitcodes.EXIT_FAILURE
    with pytest.raises(SystemExit) as usage:
        argparse.ArgumentParser(prog="t").parse_args(["--no-such-option"])
    assert usage.value.code == exitcodes.EXIT_USAGE


# --- the packet layout ---------------------------------------------------------------------------------

def test_packet_layout_is_what_pymavlink_packs():
    """Lengths of real packets: MAVLink 2 plain and signed, MAVLink 1; the magic bytes of the spec."""
    msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    v2 = msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    assert v2[0] == wire.V2_MAGIC == 0xFD
    assert len(v2) == wire.V2_HEADER_BYTES + v2[1] + wire.CHECKSUM_BYTES
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(32), True
    signed = msg.pack(signer)
    assert signed[2] & mavlink.MAVLINK_IFLAG_SIGNED
    assert len(signed) == wire.V2_HEADER_BYTES + signed[1] + wire.CHECKSUM_BYTES + wire.SIGNATURE_BYTES
    v1 = msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1), force_mavlink1=True)
    assert v1[0] == wire.V1_MAGIC == 0xFE
    assert len(v1) == wire.V1_HEADER_BYTES + v1[1] + wire.CHECKSUM_BYTES


def test_a_param_set_refusal_names_its_parameter_in_the_first_chunk():
    longest = max(BY_NAME, key=len)
    for name, reason in ((longest, f"{longest}: 1e+06 is out of range [0, 1]"),   # ParamError: name first
                         ("foo", "unknown parameter 'foo'"),
                         ("ATT_K_Q", "CTL_RATE_HZ = 50 Hz: the attitude loop is unstable")):
        text = wire.param_refusal(name, reason)
        assert text.count(name) == (2 if name == "foo" else 1)   # said once; the unknown name is quoted back
        assert wire.refused_param(text) == name
        assert wire.refused_param(text[:wire.STATUSTEXT_CHARS]) == name   # the first chunk alone says whose
    assert len(wire.PARAM_SET_REFUSED) + len(longest) + 2 <= wire.STATUSTEXT_CHARS
    with pytest.raises(ParamError) as e:
        lookup("MPC_LAND_SPEEDXY")
    assert wire.refused_param(wire.param_refusal("MPC_LAND_SPEEDXY", str(e.value))) == "MPC_LAND_SPEEDXY"
    for other in ("Cannot keep up with speed x8: running at x0.04", "param set refused", "MPC_LAND_SPEED: 1",
                  "param read refused: unknown parameter 'X'"):
        assert wire.refused_param(other) is None


def crc_extra(name: str, fields: list[tuple[str, str, int]]) -> int:
    """MAVLink's CRC_EXTRA of a message definition (fields in wire order: type, name, array length 0 for a
    scalar), computed as mavgen does: CRC-16/MCRF4XX over "NAME ", then "type name " per field and the
    array length byte, the two bytes folded."""
    crc = x25crc()
    crc.accumulate_str(name + " ")
    for kind, field, length in fields:
        crc.accumulate_str(kind + " ")
        crc.accumulate_str(field + " ")
        if length:
            crc.accumulate([length])
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


def test_protocol_version_is_minimal_xmls_message_with_its_crc_extra():
    """minimal.xml: PROTOCOL_VERSION (300), three uint16 then two uint8[8]; 22 payload bytes."""
    fields = [("uint16_t", "version", 0), ("uint16_t", "min_version", 0), ("uint16_t", "max_version", 0),
              ("uint8_t", "spec_version_hash", 8), ("uint8_t", "library_version_hash", 8)]
    assert crc_extra("PROTOCOL_VERSION", fields) == wire.ProtocolVersion.crc_extra == 217
    assert wire.ProtocolVersion.unpacker.size == 22
    # the recipe gives the dialect's own value for a message it has
    ping = [("uint64_t", "time_usec", 0), ("uint32_t", "seq", 0), ("uint8_t", "target_system", 0),
            ("uint8_t", "target_component", 0)]
    assert crc_extra("PING", ping) == mavlink.MAVLink_ping_message.crc_extra


@pytest.mark.parametrize("value", [0, 3, -1, -5, 1310988, 2**31 - 1, -2**31])
def test_an_int32_travels_as_its_four_bytes_in_the_float_field(value):
    field = wire.param_field(value, mavlink.MAV_PARAM_TYPE_INT32)
    assert struct.pack("<f", field) == struct.pack("<i", value)
    msg = mavlink.MAVLink_param_value_message(b"X", field, mavlink.MAV_PARAM_TYPE_INT32, 1, 0)
    (back,) = Parser().parse(msg.pack(mavlink.MAVLink(None, 1, 1)))   # through pymavlink's packing, NaN patterns too
    assert wire.param_value_of(back) == value
    assert wire.param_field(2.5, mavlink.MAV_PARAM_TYPE_REAL32) == 2.5
    with pytest.raises(ValueError):
        wire.param_field(2.5, mavlink.MAV_PARAM_TYPE_INT32)
