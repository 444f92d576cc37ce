"""The mission microservice without sockets, through the vehicle's MAVLink side as pymavlink frames it:
upload, download, clear, set current for MISSION, FENCE and RALLY; every refusal with its
MAV_MISSION_RESULT and a STATUSTEXT, the old plan intact; timeouts and retries in simulation time."""

import math

import pytest
from mission_support import HOME, M_PER_DEG_LAT, NAN, REL, C, Client, fence_plan, item, lat_e7
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import GCS_COMPONENT, GCS_SYSTEM, Bench

from tiltsitl.base import geodesy
from tiltsitl.mavlink import modes, wire
from tiltsitl.mavlink.framing import Packer, Parser
from tiltsitl.mavlink.plan_item import PlanItem, place_ned
from tiltsitl.sitl.flight import plan
from tiltsitl.sitl.protocol import mission_transfer


def plan_a():
    """Takeoff to 3 m, a waypoint 4 m north with a 1 s hold, land there."""
    return [item(0, C.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 3.0), item(1, north=4.0, p=(1.0, 0.3, 0.0, 90.0)),
            item(2, C.MAV_CMD_NAV_LAND, 4.0, 0.0, 0.0)]


FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z",
          "mission_type")


def same(a, b):
    """Field by field as the wire carries them (float32), NaN equal to NaN (QGroundControl's unset yaw)."""
    (b,) = Parser().parse(Packer(GCS_SYSTEM, GCS_COMPONENT).encode(b))
    return all(getattr(a, f) == getattr(b, f) or (isinstance(getattr(a, f), float) and math.isnan(getattr(a, f))
                                                  and math.isnan(getattr(b, f))) for f in FIELDS)


def test_upload_then_download_gives_back_every_field_and_the_same_opaque_id():
    b = Bench()
    gcs = Client(b)
    ack, requests = gcs.upload(plan_a())
    assert ack.type == C.MAV_MISSION_ACCEPTED
    assert [r.seq for r in requests] == [0, 1, 2]
    (ack_id,) = wire.extension_ids(ack, 4, 1)
    assert ack_id != 0
    count, items = gcs.download()
    assert count.count == 3 and wire.extension_ids(count, 5, 1) == (ack_id,)
    assert all(same(got, sent) for got, sent in zip(items, plan_a()))
    assert "mission of 3 items uploaded" in b.texts()
    # a new upload gets a new id
    ack2, _ = gcs.upload(plan_a()[:2])
    assert wire.extension_ids(ack2, 4, 1)[0] not in (0, ack_id)


def test_mission_current_streams_the_state_and_the_plan_ids_in_its_extension_bytes():
    b = Bench()
    b.read()
    b.run(1.1)
    first = [m for m in b.read() if m.get_type() == "MISSION_CURRENT"][-1]
    assert (first.total, first.mission_state) == (0, C.MISSION_STATE_NO_MISSION)
    ack, _ = Client(b).upload(plan_a())
    b.step()
    cur = [m for m in b.read() if m.get_type() == "MISSION_CURRENT"][-1]
    assert (cur.seq, cur.total, cur.mission_state, cur.mission_mode) == (0, 3, C.MISSION_STATE_NOT_STARTED, 0)
    mission_id, fence_id, rally_id = wire.extension_ids(cur, 6, 3)
    assert mission_id == wire.extension_ids(ack, 4, 1)[0] and fence_id == rally_id == 0


def test_extension_bytes_are_where_the_spec_puts_them():
    """MISSION_CURRENT seq 2, total 5, ACTIVE, mode 1, mission_id 0x01020304: written out by hand."""
    packet = wire.MissionCurrent(2, 5, 3, 1, 0x01020304, 0, 0).pack(mavlink.MAVLink(None, 1, 1))
    payload = packet[10:10 + packet[1]]
    assert payload == bytes([2, 0, 5, 0, 3, 1, 4, 3, 2, 1])  # trailing zero ids trimmed (MAVLink 2)
    packet = wire.MissionAck(255, 190, 0, 1, 7).pack(mavlink.MAVLink(None, 1, 1))
    assert packet[10:10 + packet[1]] == bytes([255, 190, 0, 1, 7])


def refused(b, gcs, items, result, words, mission_type=0):
    """Upload ``items``: the final ACK is ``result``, a STATUSTEXT has ``words``, and the plan on board
    is still plan_a."""
    ack, _ = gcs.upload(items, mission_type)
    assert ack.type == result, (ack, b.texts()[-3:])
    assert any(all(w in t for w in words) for t in b.texts()), b.texts()[-3:]
    _, kept = gcs.download()
    assert len(kept) == 3 and all(same(got, sent) for got, sent in zip(kept, plan_a()))


def test_items_it_cannot_fly_are_refused_with_the_right_result_and_the_old_plan_kept():
    b = Bench(GF_MAX_HOR_DIST=100.0, GF_MAX_VER_DIST=50.0)   # a fence (PX4's default: none)
    gcs = Client(b)
    gcs.upload(plan_a())
    cases = [
        (item(1, C.MAV_CMD_NAV_SPLINE_WAYPOINT, 1.0), C.MAV_MISSION_UNSUPPORTED, ("item 1", "NAV_SPLINE_WAYPOINT")),
        (item(1, frame=C.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), C.MAV_MISSION_UNSUPPORTED_FRAME, ("GLOBAL_TERRAIN_ALT",)),
        (item(1, z=NAN), C.MAV_MISSION_INVALID_PARAM7, ("z is nan",)),
        (item(1, x=91 * 10 ** 7), C.MAV_MISSION_INVALID_PARAM5_X, ("latitude 91",)),
        (item(1, y=-181 * 10 ** 7), C.MAV_MISSION_INVALID_PARAM6_Y, ("longitude -181",)),
        (item(1, p=(math.inf, 0, 0, 0)), C.MAV_MISSION_INVALID_PARAM1, ("param1 is inf",)),
        (item(1, p=(-1.0, 0, 0, 0)), C.MAV_MISSION_INVALID_PARAM1, ("param1 -1",)),
        (item(1, north=150.0), C.MAV_MISSION_INVALID_PARAM5_X, ("GF_MAX_HOR_DIST",)),
        (item(1, z=80.0), C.MAV_MISSION_INVALID_PARAM7, ("GF_MAX_VER_DIST",)),
        # PX4's own refusal (mavlink_mission.cpp): a DO_SET_ROI whose mode is neither a location nor none
        (item(1, C.MAV_CMD_DO_SET_ROI, p=(7, 0, 0, 0)), C.MAV_MISSION_INVALID_PARAM1, ("ROI mode 7",)),
        (item(1, C.MAV_CMD_COMPONENT_ARM_DISARM, p=(2, 0, 0, 0), frame=C.MAV_FRAME_MISSION, x=0, y=0),
         C.MAV_MISSION_INVALID_PARAM1, ("1 arms, 0 disarms",)),
        (item(1, C.MAV_CMD_DO_JUMP, p=(7, 1, 0, 0), frame=C.MAV_FRAME_MISSION, x=0, y=0),
         C.MAV_MISSION_INVALID_PARAM1, ("DO_JUMP to 7",)),
    ]
    for bad, result, words in cases:
        b.run(1.1)  # past the STATUSTEXT flood limit (10 a second), so that each refusal is said
        refused(b, gcs, [plan_a()[0], bad, plan_a()[2]], result, words)


def test_counts_over_mission_max_a_second_uploader_and_items_out_of_order_are_refused():
    b = Bench()
    gcs = Client(b)
    gcs.upload(plan_a())
    (ack,) = gcs.send(C.MAVLink_mission_count_message(1, 1, plan.MISSION_MAX + 1, 0))
    assert ack.type == C.MAV_MISSION_NO_SPACE and f"at most {plan.MISSION_MAX}" in b.texts()[-1]
    # an interleaved upload from another ground station is denied; the first one goes on and succeeds
    other = Client(b, 250, 190)
    (req,) = gcs.send(C.MAVLink_mission_count_message(1, 1, 2, 0))
    assert req.seq == 0
    (denied,) = other.send(C.MAVLink_mission_count_message(1, 1, 5, 0))
    assert denied.type == C.MAV_MISSION_DENIED and (denied.target_system, denied.target_component) == (250, 190)
    assert "busy" in b.texts()[-1]
    (req,) = gcs.send(plan_a()[0])
    assert req.seq == 1
    (done,) = gcs.send(plan_a()[1])
    assert done.type == C.MAV_MISSION_ACCEPTED
    gcs.upload(plan_a())
    # an item ahead of the one asked for, and one with no upload running
    gcs.send(C.MAVLink_mission_count_message(1, 1, 3, 0))
    (ack,) = gcs.send(plan_a()[2])
    assert ack.type == C.MAV_MISSION_INVALID_SEQUENCE and "out of order" in b.texts()[-1]
    (ack,) = other.send(plan_a()[1])
    assert ack.type == C.MAV_MISSION_INVALID_SEQUENCE and "no upload in progress" in b.texts()[-1]
    _, kept = gcs.download()
    assert all(same(got, sent) for got, sent in zip(kept, plan_a()))


def test_duplicates_are_answered_and_a_lost_ack_is_sent_again():
    b = Bench()
    gcs = Client(b)
    (req,) = gcs.send(C.MAVLink_mission_count_message(1, 1, 2, 0))
    (again,) = gcs.send(C.MAVLink_mission_count_message(1, 1, 2, 0))   # our request was lost: the count again
    assert req.seq == again.seq == 0
    (req,) = gcs.send(plan_a()[0])
    (req_dup,) = gcs.send(plan_a()[0])                                   # a duplicate item
    (late_count,) = gcs.send(C.MAVLink_mission_count_message(1, 1, 2, 0))  # a late duplicate of the count
    assert req.seq == req_dup.seq == late_count.seq == 1
    (ack,) = gcs.send(plan_a()[1])
    (ack_again,) = gcs.send(plan_a()[1])                                 # the client did not get the ACK
    assert ack.type == ack_again.type == C.MAV_MISSION_ACCEPTED
    assert wire.extension_ids(ack, 4, 1) == wire.extension_ids(ack_again, 4, 1)


def test_a_silent_client_is_asked_again_then_the_upload_is_cancelled_in_simulation_time():
    b = Bench()
    gcs = Client(b)
    gcs.upload(plan_a())
    t0 = b.fleet.t
    gcs.send(C.MAVLink_mission_count_message(1, 1, 3, 0))
    asked = []
    while b.fleet.t < t0 + mission_transfer.GIVE_UP_S + 1.0:
        b.step()
        asked += [(b.fleet.t, m) for m in b.read() if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK")]
    requests = [t for t, m in asked if m.get_type() == "MISSION_REQUEST_INT"]
    acks = [(t, m) for t, m in asked if m.get_type() == "MISSION_ACK"]
    step = mission_transfer.RETRY_S
    assert len(requests) == round(mission_transfer.GIVE_UP_S / step) - 1       # the first came with the count
    assert all(abs(t2 - t1 - step) < 0.003 for t1, t2 in zip([t0] + requests, requests))
    assert [m.type for _, m in acks] == [C.MAV_MISSION_OPERATION_CANCELLED]
    assert abs(acks[0][0] - t0 - mission_transfer.GIVE_UP_S) < 0.003
    assert "timed out" in b.texts()[-1]
    _, kept = gcs.download()
    assert len(kept) == 3


def test_each_item_that_comes_restarts_the_give_up_time():
    b = Bench()
    gcs = Client(b)
    gcs.send(C.MAVLink_mission_count_message(1, 1, 2, 0))
    b.run(mission_transfer.GIVE_UP_S - 1.0)
    gcs.send(plan_a()[0])
    b.run(mission_transfer.GIVE_UP_S - 1.0)                   # 8 s since the count, 4 since the item
    b.read()                                                  # (the requests for item 1 asked meanwhile)
    (ack,) = gcs.send(plan_a()[1])
    assert ack.type == C.MAV_MISSION_ACCEPTED


def test_legacy_float_messages_are_answered_in_kind():
    b = Bench()
    gcs = Client(b)
    gcs.upload(plan_a())
    _, items = gcs.download(request=C.MAVLink_mission_request_message)
    assert [m.get_type() for m in items] == ["MISSION_ITEM"] * 3
    float32_deg = 4e-6  # MISSION_ITEM carries float32 degrees: 47.4 deg to about 4e-6 deg (0.4 m)
    assert abs(items[1].x - (HOME.lat_deg + 4.0 / M_PER_DEG_LAT)) < float32_deg
    # an upload in MISSION_ITEM (float degrees): the next item is asked for with MISSION_REQUEST (PX4's way)
    (req,) = gcs.send(C.MAVLink_mission_count_message(1, 1, 2, 0))
    f = items[0]
    (req,) = gcs.send(C.MAVLink_mission_item_message(1, 1, 0, f.frame, f.command, 0, 1, f.param1, f.param2,
                                                      f.param3, f.param4, f.x, f.y, f.z, 0))
    assert req.get_type() == "MISSION_REQUEST" and req.seq == 1
    f = items[1]
    (ack,) = gcs.send(C.MAVLink_mission_item_message(1, 1, 1, f.frame, f.command, 0, 1, f.param1, f.param2,
                                                      f.param3, f.param4, f.x, f.y, f.z, 0))
    assert ack.type == C.MAV_MISSION_ACCEPTED
    _, back = gcs.download()
    assert abs(back[1].x - lat_e7(4.0)) <= float32_deg * 1e7


def test_clear_by_count_zero_and_clear_all_and_requests_beyond_the_plan():
    b = Bench()
    gcs = Client(b)
    gcs.upload(plan_a())
    (ack,) = gcs.send(C.MAVLink_mission_count_message(1, 1, 0, 0))
    assert ack.type == C.MAV_MISSION_ACCEPTED and gcs.download()[0].count == 0
    gcs.upload(plan_a())
    (ack,) = gcs.send(C.MAVLink_mission_clear_all_message(1, 1, C.MAV_MISSION_TYPE_ALL))
    assert ack.type == C.MAV_MISSION_ACCEPTED and gcs.download()[0].count == 0
    (ack,) = gcs.send(C.MAVLink_mission_request_int_message(1, 1, 0, 0))
    assert ack.type == C.MAV_MISSION_INVALID_SEQUENCE
    (ack,) = gcs.send(C.MAVLink_mission_count_message(1, 1, 1, 7))
    assert ack.type == C.MAV_MISSION_UNSUPPORTED


def test_fence_and_rally_plans_are_their_own_and_checked():
    b = Bench()
    gcs = Client(b)
    gcs.upload(plan_a())
    ack, _ = gcs.upload(fence_plan(), 1)
    assert ack.type == C.MAV_MISSION_ACCEPTED
    rally = [item(0, C.MAV_CMD_NAV_RALLY_POINT, 6.0, 2.0, 0.0, frame=REL, mission_type=2)]
    assert gcs.upload(rally, 2)[0].type == C.MAV_MISSION_ACCEPTED
    assert [len(gcs.download(t)[1]) for t in (0, 1, 2)] == [3, 5, 1]
    short = fence_plan()[:3] + fence_plan()[4:]                  # a polygon that says 4 vertices, has 3
    for i, it in enumerate(short):
        it.seq = i
    ack, _ = gcs.upload(short, 1)   # PX4 (MavlinkMissionManagerTest.cpp): a circle before the polygon ends
    assert ack.type == C.MAV_MISSION_INVALID and "inside the polygon" in b.texts()[-1]
    assert len(gcs.download(1)[1]) == 5
    ack, _ = gcs.upload([item(0, mission_type=1)], 1)            # a waypoint is no fence item
    assert ack.type == C.MAV_MISSION_UNSUPPORTED
    assert b.vehicle.auto.rally_ned[0][0:2] == approx((6.0, 2.0))


def test_set_current_by_message_and_command_and_refused_beyond_the_plan():
    b = Bench()
    gcs = Client(b)
    gcs.upload(plan_a())
    b.send(C.MAVLink_mission_set_current_message(1, 1, 2))
    cur = [m for m in b.inbox if m.get_type() == "MISSION_CURRENT"][-1]
    assert cur.seq == 2
    b.send(C.MAVLink_mission_set_current_message(1, 1, 9))
    cur = [m for m in b.inbox if m.get_type() == "MISSION_CURRENT"][-1]
    assert cur.seq == 2 and "item 9 is not in the mission of 3 items" in b.texts()[-1]
    ack, follow = b.command(C.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and follow[0].seq == 1
    ack, _ = b.command(C.MAV_CMD_DO_SET_MISSION_CURRENT, 3)
    assert ack.result == mavlink.MAV_RESULT_DENIED


@pytest.mark.parametrize("index", [math.inf, -math.inf, 2.5, 3e38])
def test_an_item_index_that_is_no_whole_number_is_refused_not_a_handler_error(index):
    b = Bench()
    Client(b).upload(plan_a())
    for command in (C.MAV_CMD_DO_SET_MISSION_CURRENT, C.MAV_CMD_MISSION_START):
        ack, _ = b.command(command, index)
        assert ack.result == mavlink.MAV_RESULT_DENIED, command
    assert b.autopilot.handler_errors == 0 and b.vehicle.mode != modes.MISSION


def test_autopilot_version_advertises_the_int_mission_protocol_with_fence_and_rally():
    b = Bench()
    _, (version,) = b.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    want = (C.MAV_PROTOCOL_CAPABILITY_MISSION_INT | C.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
            | C.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
    assert version.capabilities & want == want


def test_places_come_back_through_the_global_position_conversion():
    """An item 30 m north, 40 m east, 12 m up: its NED place, sent back by GLOBAL_POSITION_INT's
    conversion, gives the item's own degE7 and relative altitude."""
    it = PlanItem.from_int(item(0, north=30.0, east=40.0, z=12.0))
    n, e, d = place_ned(it, HOME)
    assert (n, e, d) == (approx(30.0), approx(40.0), approx(-12.0))
    lat, lon, alt = geodesy.ned_to_geodetic([n, e, d], HOME)
    assert (round(float(lat) * 1e7), round(float(lon) * 1e7), float(alt) - HOME.alt_m) == (it.x, it.y, approx(12.0))
    local = PlanItem.from_int(item(0, x=12345, y=-20000, z=-4.0, frame=C.MAV_FRAME_LOCAL_NED))
    assert place_ned(local, HOME) == (1.2345, -2.0, -4.0)


def approx(v):
    return pytest.approx(v, abs=0.01)


def test_a_malformed_item_never_reaches_the_handler_errors():
    b = Bench()
    gcs = Client(b)
    gcs.send(C.MAVLink_mission_count_message(1, 1, 1, 0))
    (ack,) = gcs.send(C.MAVLink_mission_item_message(1, 1, 0, REL, 16, 0, 1, 0, 0, 0, 0, NAN, NAN, 3.0, 0))
    assert ack.type == C.MAV_MISSION_INVALID_PARAM5_X
    assert b.autopilot.handler_errors == 0


def test_the_accepting_ack_is_repeated_for_a_client_that_lost_it():
    b = Bench()
    gcs = Client(b)
    ack, _ = gcs.upload(plan_a())
    t0 = b.fleet.t
    again = []
    while b.fleet.t < t0 + (mission_transfer.ACK_REPEATS + 2) * mission_transfer.RETRY_S:
        b.step()
        again += [(b.fleet.t, m) for m in b.read() if m.get_type() == "MISSION_ACK"]
    assert len(again) == mission_transfer.ACK_REPEATS
    assert all(m.type == C.MAV_MISSION_ACCEPTED and wire.extension_ids(m, 4, 1) == wire.extension_ids(ack, 4, 1)
               for _, m in again)
    times = [t0] + [t for t, _ in again]
    assert all(abs(t2 - t1 - mission_transfer.RETRY_S) < 0.003 for t1, t2 in zip(times, times[1:]))


def test_a_legacy_item_in_another_local_frame_is_scaled_as_metres_and_refused_for_its_frame():
    """MISSION_ITEM x of a local frame is metres (x 1e4 in the integer form, plan_item.LOCAL_FRAMES): 300 m in
    LOCAL_ENU is stored, then refused as the frame it is, not as a coordinate out of range (300 x 1e7 would
    overflow an int32)."""
    b = Bench()
    gcs = Client(b)
    gcs.send(C.MAVLink_mission_count_message(1, 1, 1, 0))
    (ack,) = gcs.send(C.MAVLink_mission_item_message(1, 1, 0, C.MAV_FRAME_LOCAL_ENU, 16, 0, 1, 0, 0, 0, NAN,
                                                      300.0, 0.0, 3.0, 0))
    assert ack.type == C.MAV_MISSION_UNSUPPORTED_FRAME and "frame LOCAL_ENU unsupported" in b.texts()[-1]
