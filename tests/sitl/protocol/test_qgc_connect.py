"""QGroundControl's connect sequence replayed against the real server by pymavlink, step by step, each
answer required within QGroundControl's own timeout, measured on the vehicle's clock (time_boot_ms of
its telemetry; at --speed 1 that clock runs as QGroundControl's).

The sequence (qgroundcontrol src/Vehicle/InitialConnectStateMachine.cc, _rgStates): REQUEST_MESSAGE
AUTOPILOT_VERSION, REQUEST_MESSAGE PROTOCOL_VERSION (without it QGroundControl falls back to MAVLink 1),
the standard modes (StandardModes.cc: AVAILABLE_MODES), component information
(ComponentInformation/RequestMetaDataTypeStateMachine.cc: COMPONENT_METADATA, then COMPONENT_INFORMATION),
the parameters (src/FactSystem/ParameterManager.cc: PARAM_REQUEST_LIST; ``_tryftp`` is for ArduPilot
only, so for PX4 by the PARAM protocol, ``_HASH_CHECK`` first for the cache), then the mission, the
geofence and the rally points (MissionManager, GeoFenceManager, RallyPointManager on PlanManager.cc).
QGroundControl itself cannot be installed here."""

from __future__ import annotations

import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port, px4_crc32

from tiltsitl.base.params import PARAMS
from tiltsitl.mavlink import wire

# QGroundControl's timeouts (ms)
COMMAND_ACK_MS = 3000        # Vehicle.h _mavCommandAckTimeoutMSecs (a REQUEST_MESSAGE try; 3 tries)
PARAM_FIRST_MS = 5000        # ParameterManager.cc _initialRequestTimeoutTimer: the first PARAM_VALUE
PARAM_GAP_MS = 3000          # ParameterManager.cc _waitingParamTimeoutTimer: between PARAM_VALUEs
PLAN_ACK_MS = 1500           # PlanManager.h _ackTimeoutMilliseconds: MISSION_COUNT after MISSION_REQUEST_LIST
WALL_BOUND_S = 30.0          # no wait for ever on a loaded machine (the vehicle clock judges)
AVAILABLE_MODES, COMPONENT_INFORMATION, COMPONENT_METADATA = 435, 395, 397
# the parameters PX4 makes sure exist for QGroundControl (src/modules/mavlink/mavlink_parameters.cpp,
# "parameters QGC can't tolerate not finding") that this vehicle has
REQUIRED = ("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR", "CAL_ACC0_ID", "CAL_GYRO0_ID", "CAL_MAG0_ID", "CAL_MAG0_ROT", "CAL_MAG1_ID", "CAL_MAG1_ROT",
            "CAL_MAG2_ID", "CAL_MAG2_ROT", "CAL_MAG3_ID", "CAL_MAG3_ROT", "SENS_BOARD_ROT", "SENS_BOARD_X_OFF",
            "SENS_BOARD_Y_OFF", "SENS_BOARD_Z_OFF", "SENS_DPRES_OFF", "SYS_PARAM_VER")
# setup complete for QGroundControl: non-zero (AutoPilotPlugins/PX4/Sensors/SensorsComponent.cc,
# AirframeComponent.cc)
CALIBRATED = ("CAL_GYRO0_ID", "CAL_ACC0_ID", "CAL_MAG0_ID", "SYS_AUTOSTART")


class Qgc(Gcs):
    """A pymavlink ground station that keeps the vehicle's clock: the latest time_boot_ms it sent."""

    vehicle_ms = 0

    def pump(self, timeout_s: float = 0.0):
        msg = super().pump(timeout_s)
        if msg is not None and msg.get_type() == f"UNKNOWN_{wire.ProtocolVersion.id}":
            msg = protocol_version(msg)
        ms = getattr(msg, "time_boot_ms", None)
        if ms is not None and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
            self.vehicle_ms = max(self.vehicle_ms, ms)
        return msg

    def within(self, limit_ms: int, type_: str, condition=lambda m: True):
        """The next ``type_`` message satisfying ``condition``, required before the vehicle's clock moved
        on by ``limit_ms`` from now."""
        start = self.vehicle_ms
        deadline = time.monotonic() + WALL_BOUND_S
        while time.monotonic() < deadline:
            msg = self.pump(0.02)
            if msg is not None and msg.get_type() == type_ and condition(msg):
                assert self.vehicle_ms - start <= limit_ms, f"{type_} after {self.vehicle_ms - start} ms"
                return msg
            assert self.vehicle_ms - start <= limit_ms, f"no {type_} within {limit_ms} ms of the vehicle's clock"
        raise AssertionError(f"no {type_} within {WALL_BOUND_S} s")

    def request_message(self, message_id: int):
        """QGroundControl's Vehicle::requestMessage: REQUEST_MESSAGE to the autopilot, its COMMAND_ACK."""
        self.mav.command_long_send(1, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                   message_id, 0, 0, 0, 0, 0, 0)
        return self.within(COMMAND_ACK_MS, "COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_REQUEST_MESSAGE)


def protocol_version(unknown) -> wire.ProtocolVersion:
    """PROTOCOL_VERSION from the packet pymavlink could not name (its dialects lack it): the payload after
    the 10 header bytes, its length at byte 1; MAVLink 2 cuts trailing zero bytes, which are put back."""
    packet = bytes(unknown.data)
    payload = packet[wire.MAVLINK2_HEADER:wire.MAVLINK2_HEADER + packet[1]].ljust(wire.ProtocolVersion.unpacker.size,
                                                                                  b"\0")
    fields = wire.ProtocolVersion.unpacker.unpack(payload)
    return wire.ProtocolVersion(*fields[:3], fields[3:11], fields[11:19])


@pytest.fixture(scope="module")
def qgc():
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "1") as srv:
        gcs = Qgc(port)
        try:
            gcs.connect()
            yield gcs
        finally:
            gcs.close()
        assert srv.stop() == 0


def test_1_autopilot_version_with_px4s_capabilities(qgc):
    ack = qgc.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    version = qgc.within(COMMAND_ACK_MS, "AUTOPILOT_VERSION")
    for bit in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
        assert version.capabilities & bit, bit
    assert not version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


def test_2_protocol_version_keeps_qgc_on_mavlink_2(qgc):
    assert qgc.request_message(wire.ProtocolVersion.id).result == mavlink.MAV_RESULT_ACCEPTED
    proto = qgc.within(COMMAND_ACK_MS, "PROTOCOL_VERSION")
    assert (proto.version, proto.min_version, proto.max_version) == (200, 100, 200)


@pytest.mark.parametrize("message_id", [AVAILABLE_MODES, COMPONENT_METADATA, COMPONENT_INFORMATION])
def test_3_standard_modes_and_component_information_get_a_quick_unsupported(qgc, message_id):
    """QGroundControl then uses its own PX4 modes and its built-in parameter metadata, without waiting
    for 3 tries of 3 s."""
    assert qgc.request_message(message_id).result == mavlink.MAV_RESULT_UNSUPPORTED


def test_4_parameters_hash_check_first_then_all_within_qgcs_timeouts(qgc):
    qgc.mav.param_request_list_send(1, mavlink.MAV_COMP_ID_AUTOPILOT1)
    first = qgc.within(PARAM_FIRST_MS, "PARAM_VALUE")
    assert wire.statustext_text(first.param_id) == wire.HASH_CHECK and first.param_type == mavlink.MAV_PARAM_TYPE_UINT32
    values, raw = {}, []
    while len(values) < first.param_count:
        v = qgc.within(PARAM_GAP_MS, "PARAM_VALUE")
        values[wire.statustext_text(v.param_id)] = wire.param_value_of(v)
        raw.append(v)
    assert list(values) == [p.name for p in PARAMS]
    assert all(name in values for name in REQUIRED)
    assert all(values[name] != 0 for name in CALIBRATED)
    # the cache check QGroundControl makes (ParameterManager::_tryCacheHashLoad): the CRC of its copy
    crc = 0
    for v in sorted(raw, key=lambda v: v.param_index):
        crc = px4_crc32(struct.pack("<f", v.param_value), px4_crc32(wire.statustext_text(v.param_id).encode(), crc))
    assert struct.pack("<I", crc) == struct.pack("<f", first.param_value)
    # its cache is current: QGroundControl says so with PARAM_SET _HASH_CHECK, which the vehicle takes silently
    qgc.mav.param_set_send(1, 1, wire.HASH_CHECK.encode(), first.param_value, mavlink.MAV_PARAM_TYPE_UINT32)
    qgc.mav.param_request_read_send(1, 1, b"SYS_PARAM_VER", -1)
    after = qgc.within(COMMAND_ACK_MS, "PARAM_VALUE")
    assert wire.statustext_text(after.param_id) == "SYS_PARAM_VER" and not qgc.texts


@pytest.mark.parametrize("mission_type", [mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                                          mavlink.MAV_MISSION_TYPE_RALLY])
def test_5_mission_fence_and_rally_download(qgc, mission_type):
    qgc.mav.mission_request_list_send(1, mavlink.MAV_COMP_ID_AUTOPILOT1, mission_type)
    count = qgc.within(PLAN_ACK_MS, "MISSION_COUNT", lambda m: m.mission_type == mission_type)
    assert count.count == 0
    qgc.mav.mission_ack_send(1, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_MISSION_ACCEPTED, mission_type)
