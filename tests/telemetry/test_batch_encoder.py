"""The live links' vectorised packer against pymavlink's own packing, byte for byte, signing included."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import one_row_messages

from tiltsitl import core
from tiltsitl.base import airframe, math3d
from tiltsitl.base import geodesy
from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import modes, wire
from tiltsitl.sitl.protocol import replies
from tiltsitl.telemetry import batch_encoder as be
from tiltsitl.telemetry import messages as T
from tiltsitl.telemetry import tlog

MOTOR_MAX = 1300.0
KEY = bytes(range(32))
# the vehicle state one_row_messages' HEARTBEAT shows by default
STATE = {"armed": True, "custom_mode": modes.OFFBOARD, "system_status": mavlink.MAV_STATE_ACTIVE}


@pytest.fixture(scope="module")
def rows() -> np.ndarray:
    """Rows of a real disturbed run; one with a NaN position target, one far beyond any latitude."""
    q = math3d.quat_from_euler(*np.radians([10.0, 15.0, 20.0]))
    fleet = core.Fleet.create(airframe.load(), {"SIM_DIST_TYPE": 1})
    log = fleet.advance(1.0, core.hold_setpoint((0.0, 0.0, -3.0), q), log_hz=50.0)[0].copy()
    log[3, OUT["sp_pos_ned_m"]] = np.nan
    log[5, OUT["pos_ned_m"]] = [1e9, 0.0, 0.0]   # GLOBAL_POSITION_INT cannot carry it: lat beyond int32
    return log


def links(signed: bool):
    """Three links as the SITL has them: two of system 7 (one signed when asked), one of system 3."""
    out = []
    for sysid, seq, sign in ((7, 250, signed), (7, 0, False), (3, 17, False)):
        mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        mav.seq = seq
        if sign:
            mav.signing.secret_key = KEY
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 4
            mav.signing.timestamp = 123_456_789_000
        out.append(mav)
    return out


def reference(rows, jobs_spec, mavs, home) -> list[list[bytes]]:
    """pymavlink: each job's messages packed in STREAMED order; a message struct cannot pack is skipped."""
    out = []
    for link, row, names in jobs_spec:
        mav, packets = mavs[link], []
        for name in sorted(names, key=T.STREAMED.index):
            for msg in one_row_messages(name, rows[row], home, MOTOR_MAX):
                try:
                    packets.append(msg.pack(mav))
                except Exception:  # noqa: BLE001 - struct.error: what no message can carry
                    continue
                mav.seq = (mav.seq + 1) % 256
        out.append(packets)
    return out


@pytest.mark.parametrize("signed", [False, True])
def test_packets_equal_pymavlink_packing(rows, signed):
    home = geodesy.Home(47.0, 8.0, 400.0)
    spec = [(0, 0, be.ROW_STREAMS), (1, 1, ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")),
            (0, 3, be.ROW_STREAMS), (2, 5, ("GLOBAL_POSITION_INT", "ATTITUDE")),
            (0, 5, ("DEBUG_VECT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")), (2, 7, be.ROW_STREAMS)]
    expected = reference(rows, spec, links(signed), home)
    mavs = links(signed)
    packed = be.pack(rows, [be.Job(mavs[link], row, tuple(names)) for link, row, names in spec],
                     be.RowContext(home, MOTOR_MAX, **STATE))
    for got, want in zip(packed.packets, expected):
        assert [p.hex() for p in got] == [p.hex() for p in want]
    assert packed.failed == {"GLOBAL_POSITION_INT": 2}
    ref = links(signed)
    reference(rows, spec, ref, home)
    assert [m.seq for m in mavs] == [m.seq for m in ref]                       # sequences moved on alike
    assert [m.signing.timestamp for m in mavs] == [m.signing.timestamp for m in ref]
    if signed:
        assert all(p[2] & be.MAVLINK_IFLAG_SIGNED for p in packed.packets[0])
        assert not any(p[2] & be.MAVLINK_IFLAG_SIGNED for p in packed.packets[1])


def test_a_signed_packet_is_verified_by_a_receiver_with_the_key(rows):
    """An independent check of the signature: pymavlink's parser with the key takes the packets, one
    with another key refuses them."""
    mav = links(True)[0]
    packets = be.pack(rows, [be.Job(mav, 2, be.ROW_STREAMS)], be.RowContext(motor_max_rad_s=MOTOR_MAX, **STATE)).packets[0]
    for key, taken in ((KEY, len(packets)), (bytes(32), 0)):
        rx = mavlink.MAVLink(None)
        rx.signing.secret_key = key
        rx.signing.allow_unsigned_callback = lambda *a: False
        taken_here = 0
        for packet in packets:
            try:
                taken_here += rx.parse_char(packet) is not None
            except mavlink.MAVError:  # "Invalid signature"
                pass
        assert taken_here == taken


def test_nothing_asked_nothing_packed(rows):
    mav = links(False)[0]
    assert be.pack(rows, [be.Job(mav, 0, ())]).packets == [[]]
    assert mav.seq == 250


def test_a_heartbeat_without_the_vehicle_state_is_refused(rows):
    with pytest.raises(ValueError, match="HEARTBEAT needs the vehicle.s state"):
        be.pack(rows, [be.Job(links(False)[0], 0, ("HEARTBEAT",))])


def test_carriable_flags_out_of_range_fields():
    cls = mavlink.MAVLink_global_position_int_message
    f = {name: np.zeros(3, dtype=np.int64) for name in cls.fieldnames}
    f["lat"] = np.array([0, 2**31, -2**31])
    f["hdg"] = np.array([65535, 0, 0])
    assert be.carriable(cls, f, 3).tolist() == [True, False, True]
    cls = mavlink.MAVLink_local_position_ned_message
    f = {name: np.zeros(2) for name in cls.fieldnames}
    f["x"] = np.array([np.nan, 1e39])   # NaN packs (struct takes it), 1e39 does not fit a float32
    assert be.carriable(cls, f, 2).tolist() == [True, False]


def test_rows_of_many_vehicles_each_about_its_own_home(rows):
    """A Home of arrays (one per row): each row's GLOBAL_POSITION_INT as pymavlink packs it about that home."""
    homes = [geodesy.Home(47.0 + 0.001 * k, 8.0 - 0.002 * k, 400.0 + k) for k in range(4)]
    mav = links(False)[2]
    home = geodesy.Home(*(np.array([getattr(h, f) for h in homes]) for f in ("lat_deg", "lon_deg", "alt_m")))
    packed = be.pack(rows[:4], [be.Job(mav, k, ("GLOBAL_POSITION_INT",)) for k in range(4)], be.RowContext(home))
    ref = links(False)[2]
    for k in range(4):
        want = one_row_messages("GLOBAL_POSITION_INT", rows[k], homes[k], MOTOR_MAX)[0].pack(ref)
        ref.seq += 1
        assert packed.packets[k] == [want]
    assert len({p[0][14:18] for p in packed.packets}) == 4   # the latitudes differ


@pytest.mark.parametrize("signed", [False, True])
def test_pack_payloads_equals_pymavlink(signed):
    cls = mavlink.MAVLink_adsb_vehicle_message
    msgs = [cls(1000 + k, 470000000 + k, 80000000 - k, 1, 500000 + k, 9000 + k, 120, -30, f"TILT{k:03d}".encode(),
                14, 1, 0x1FF, 0) for k in range(5)]
    fields = {name: np.array([getattr(m, name) for m in msgs]) for name in cls.fieldnames}
    mav, ref = links(signed)[0], links(signed)[0]
    got = be.pack_payloads(cls, tlog.encode_payloads(cls, fields, 5), mav)
    want = []
    for m in msgs:
        want.append(m.pack(ref))
        ref.seq = (ref.seq + 1) % 256
    assert [p.hex() for p in got] == [p.hex() for p in want]
    assert mav.seq == ref.seq == (250 + 5) % 256          # numbered across the wrap


def test_heartbeats_of_many_vehicles_each_show_its_own_state(rows):
    """Per-row armed flag, mode and state (a swarm's rows): each HEARTBEAT and HOME_POSITION as pymavlink
    packs that vehicle's."""
    states = [(True, modes.OFFBOARD, mavlink.MAV_STATE_ACTIVE), (False, modes.HOLD, mavlink.MAV_STATE_STANDBY),
              (True, modes.MISSION, mavlink.MAV_STATE_CRITICAL)]
    homes = [geodesy.Home(47.0 + 0.01 * k, 8.0, 400.0 - k) for k in range(3)]
    arr = lambda k: np.array([s[k] for s in states])  # noqa: E731
    context = be.RowContext(geodesy.Home(*(np.array([getattr(h, f) for h in homes]) for f in ("lat_deg", "lon_deg", "alt_m"))),
                            MOTOR_MAX, armed=arr(0), custom_mode=arr(1), system_status=arr(2))
    mav, ref = links(False)[1], links(False)[1]
    packed = be.pack(rows[:3], [be.Job(mav, k, ("HEARTBEAT", "HOME_POSITION")) for k in range(3)], context)
    for k, (armed, mode, status) in enumerate(states):
        want = []
        for name in ("HEARTBEAT", "HOME_POSITION"):
            for m in one_row_messages(name, rows[k], homes[k], MOTOR_MAX, armed, mode, status):
                want.append(m.pack(ref))
                ref.seq = (ref.seq + 1) % 256
        assert [p.hex() for p in packed.packets[k]] == [p.hex() for p in want]
    assert packed.packets[1][0] != packed.packets[0][0]   # the states differ on the wire
    # the same from the vehicles' own contexts, gathered as a swarm gathers them
    mav = links(False)[1]
    again = be.pack(rows[:3], [be.Job(mav, k, ("HEARTBEAT", "HOME_POSITION")) for k in range(3)],
                    be.RowContext.of_vehicles([be.RowContext(homes[k], MOTOR_MAX, armed=a, custom_mode=m, system_status=st)
                                                for k, (a, m, st) in enumerate(states)]))
    assert again.packets == packed.packets


def test_status_streams_of_many_vehicles_equal_pymavlink_built_message_by_message(rows):
    """SYS_STATUS, EXTENDED_SYS_STATE and SYSTEM_TIME from each row's vehicle values, framed with the
    rows' streams, against pymavlink's own constructors fed the same values by hand (clipped as the
    message's fields require), one link per vehicle, one of them signing."""
    n = 3
    vals = {"decode_errors": np.array([0, 7, 70000]), "drop_rate_comm": np.array([0, 120, 20000]),
            "motor_outputs_healthy": np.array([True, False, True]), "signing_dropped": np.array([0, 2, 99999]),
            "unhealthy": np.array([0, 0, mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO]),
            "landed_state": np.array([mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_IN_AIR,
                                      mavlink.MAV_LANDED_STATE_LANDING]),
            "start_unix_us": np.array([1_700_000_000_000_000, 1_700_000_000_500_000, 1_800_000_000_000_000])}
    mavs, ref = links(True), links(True)
    names = ("LOCAL_POSITION_NED", "SYS_STATUS", "EXTENDED_SYS_STATE", "SYSTEM_TIME")
    context = be.RowContext(geodesy.Home(), MOTOR_MAX, armed=True, custom_mode=modes.HOLD,
                            system_status=mavlink.MAV_STATE_ACTIVE, values=vals)
    packed = be.pack(rows[:n], [be.Job(mavs[k], k, names) for k in range(n)], context, replies.BATCHED_STREAMS)
    motors = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    for k in range(n):
        ms, us = round(rows[k, OUT.time_s] * 1e3), round(rows[k, OUT.time_s] * 1e6)
        health = replies.SENSORS if vals["motor_outputs_healthy"][k] else replies.SENSORS & ~motors
        health &= ~int(vals["unhealthy"][k])   # an injected failure's sensor
        want_msgs = [
            one_row_messages("LOCAL_POSITION_NED", rows[k], geodesy.Home(), MOTOR_MAX)[0],
            mavlink.MAVLink_sys_status_message(replies.SENSORS, replies.SENSORS, health, 0, 65535, -1, -1,
                                               min(int(vals["drop_rate_comm"][k]), 10000),
                                               min(int(vals["decode_errors"][k]), 65535),
                                               min(int(vals["signing_dropped"][k]), 65535), 0, 0, 0),
            mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, int(vals["landed_state"][k])),
            mavlink.MAVLink_system_time_message(int(vals["start_unix_us"][k]) + us, ms)]
        want = []
        for m in want_msgs:
            want.append(m.pack(ref[k]))
            ref[k].seq = (ref[k].seq + 1) % 256
        assert [p.hex() for p in packed.packets[k]] == [p.hex() for p in want], k
    assert [m.signing.timestamp for m in mavs] == [m.signing.timestamp for m in ref]


def test_a_vehicle_asked_no_status_stream_may_leave_its_values_out_of_the_gathered_context(rows):
    """Three vehicles' contexts gathered as a swarm gathers them; the second is asked only
    LOCAL_POSITION_NED and brings no status values: every vehicle's bytes equal those framed with every
    value given (the gap is never read)."""
    vals = [{"decode_errors": 3 * k, "drop_rate_comm": 10 * k, "motor_outputs_healthy": k != 2, "signing_dropped": k,
             "unhealthy": mavlink.MAV_SYS_STATUS_SENSOR_GPS if k == 0 else 0,
             "landed_state": mavlink.MAV_LANDED_STATE_ON_GROUND, "start_unix_us": 1_700_000_000_000_000 + k}
            for k in range(3)]
    names = [("LOCAL_POSITION_NED", "SYS_STATUS", "SYSTEM_TIME"), ("LOCAL_POSITION_NED",),
             ("SYS_STATUS", "EXTENDED_SYS_STATE")]

    def framed(give_all: bool):
        contexts = [be.RowContext(geodesy.Home(), MOTOR_MAX, armed=False, custom_mode=modes.HOLD,
                                  system_status=mavlink.MAV_STATE_STANDBY,
                                  values=vals[k] if give_all or k != 1 else {}) for k in range(3)]
        mavs = links(False)
        return be.pack(rows[:3], [be.Job(mavs[k], k, names[k]) for k in range(3)],
                       be.RowContext.of_vehicles(contexts), replies.BATCHED_STREAMS).packets

    assert framed(False) == framed(True)
    assert [len(p) for p in framed(False)] == [3, 1, 2]


def test_mission_current_of_many_vehicles_with_its_extension_ids_equals_the_message_packed_alone(rows):
    """MISSION_CURRENT (plan ids in its extension fields) of three vehicles framed in one pass: each
    packet equals the one message packed by itself, and pymavlink's parser reads its base fields back."""
    values = [{"seq": k, "total": 3 + k, "mission_state": mavlink.MISSION_STATE_ACTIVE, "mission_mode": k % 2,
               "mission_id": 0x01020304 * k, "fence_id": 7 * k, "rally_points_id": 0} for k in range(3)]
    assert set(replies.STATUS_VALUES) >= set(values[0])
    contexts = [be.RowContext(geodesy.Home(), MOTOR_MAX, armed=False, custom_mode=modes.HOLD,
                              system_status=mavlink.MAV_STATE_STANDBY, values=v) for v in values]
    mavs, ref = links(True), links(True)
    packed = be.pack(rows[:3], [be.Job(mavs[k], k, ("MISSION_CURRENT",)) for k in range(3)],
                     be.RowContext.of_vehicles(contexts), replies.BATCHED_STREAMS)
    reader = mavlink.MAVLink(None)
    for k, v in enumerate(values):
        assert packed.packets[k] == [wire.MissionCurrent(**v).pack(ref[k])]
        msg = reader.parse_char(packed.packets[k][0])
        assert (msg.seq, msg.total, msg.mission_state, msg.mission_mode) == (k, 3 + k, v["mission_state"], k % 2)
        assert wire.extension_ids(msg, 6, 3) == (v["mission_id"], v["fence_id"], 0)
