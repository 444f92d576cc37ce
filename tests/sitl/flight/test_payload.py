"""DO_SET_ACTUATOR and the payload outputs (sitl/flight/payload.py, sitl/protocol/payload_commands.py): the
outputs 9-16 whose PWM_MAIN_FUNCn is Offboard Actuator Set 1..6 follow param1..6, as PX4's mixer maps
them (-1..1 onto 1000..2000 us, no value the disarmed 900 us), shown in SERVO_OUTPUT_RAW and
ACTUATOR_OUTPUT_STATUS; the same as mission items when reached; over UDP through pymavlink and MAVSDK's
Action.set_actuator, read back through MAVSDK's Telemetry.actuator_output_status."""

import asyncio
import math

import pytest
from mission_support import do, fly, item, reached, start
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, Gcs, Server, free_udp_port, until

from tiltsitl.base.layout import OUT
from tiltsitl.base.params import ParamError

pytestmark = pytest.mark.slow(25)  # about 25 s on an idle machine: started early in a parallel run

C = mavlink
NAN = math.nan
ACCEPTED = C.MAV_RESULT_ACCEPTED
OUTPUTS = {"PWM_MAIN_FUNC9": 301, "PWM_MAIN_FUNC10": 302, "PWM_MAIN_FUNC11": 1}


def pwm_of(value):
    """PX4's output for a value on the default range [1000, 2000] us: the line through (-1, 1000), (1, 2000)."""
    return 1500 + 500 * value


def set_actuator(b, *values, index=0.0):
    p = list(values) + [NAN] * (6 - len(values))
    ack, _ = b.command(C.MAV_CMD_DO_SET_ACTUATOR, *p, index)
    return ack.result


def requested(b, message_id, name):
    b.read()   # the telemetry streamed before: the answer is the one after the ACK
    _, replies = b.command(C.MAV_CMD_REQUEST_MESSAGE, message_id)
    return [m for m in replies if m.get_type() == name][-1]


def servo(b):
    msg = requested(b, C.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, "SERVO_OUTPUT_RAW")
    return [msg.servo9_raw, msg.servo10_raw, msg.servo11_raw, msg.servo12_raw]


def status(b):
    return requested(b, C.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, "ACTUATOR_OUTPUT_STATUS")


def test_outputs_follow_their_actuator_set_when_armed_and_show_the_disarmed_value_before():
    b = Bench(**OUTPUTS)
    assert servo(b) == [900, 900, 900, 0]          # disarmed, not prearmed (COM_PREARM_MODE 1, no button)
    assert set_actuator(b, 0.5) == ACCEPTED
    assert servo(b)[0] == 900                       # the value is kept for when it is armed
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert servo(b) == [pwm_of(0.5), 900, pwm_of(-1.0), 0]   # set 2 has no value yet; 11 is constant min
    assert set_actuator(b, NAN, -0.25) == ACCEPTED            # NaN leaves set 1 as it was
    assert servo(b) == [pwm_of(0.5), pwm_of(-0.25), pwm_of(-1.0), 0]
    set_actuator(b, 3.0)                                      # beyond 1: clipped, as PX4's interpolate
    assert servo(b)[0] == 2000
    msg = status(b)
    assert msg.active == 11 and msg.actuator[8:12] == [1.0, -0.25, -1.0, 0.0]
    motors = b.fleet.out[0][OUT.motor_rad_s:OUT.motor_rad_s + 4]
    assert msg.actuator[:4] == pytest.approx(motors, rel=1e-6) and msg.actuator[12:16] == [0.0] * 4


def test_prearm_mode_always_lets_them_move_disarmed_and_bad_sets_change_nothing():
    b = Bench(COM_PREARM_MODE=2, PWM_MAIN_FUNC12=306)
    assert set_actuator(b, NAN, NAN, NAN, NAN, NAN, 0.2) == ACCEPTED
    assert servo(b)[3] == pwm_of(0.2)
    assert set_actuator(b, NAN, NAN, NAN, NAN, NAN, -0.6, index=1.0) == ACCEPTED   # actuators 7-12: no set here
    assert "only set 0 exists" in b.texts()[-1] and servo(b)[3] == pwm_of(0.2)
    assert set_actuator(b, 0.7, index=0.4) == ACCEPTED                              # rounds to set 0 (PX4: + 0.5)
    assert "no output has function 301" in b.texts()[-1]
    assert status(b).active == 12
    with pytest.raises(ParamError):
        b.store.set("PWM_MAIN_FUNC1", 301)          # the airframe's motors and tilt servos are wired for good
    b.store.set("PWM_MAIN_FUNC9", 301)              # the kept set 1 value shows once an output takes it
    assert servo(b)[0] == pwm_of(0.7)
    assert b.autopilot.handler_errors == 0


def test_set_actuator_and_disarm_as_mission_items_run_when_reached():
    """Items: takeoff, DO_SET_ACTUATOR, a disarm in the air (denied and said; the mission goes on), a
    waypoint, land, a disarm: disarmed at once on the ground, before COM_DISARM_LAND would."""
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=2.0),
               do(1, C.MAV_CMD_DO_SET_ACTUATOR, 0.8, -0.4),
               do(2, C.MAV_CMD_COMPONENT_ARM_DISARM, 0),
               item(3, north=1.0, z=2.0),
               item(4, C.MAV_CMD_NAV_LAND, north=1.0, z=0.0),
               do(5, C.MAV_CMD_COMPONENT_ARM_DISARM, 0)], **OUTPUTS)
    fly(b, 10.0, until=lambda b: b.vehicle.auto.mission.current >= 3)
    assert servo(b)[:2] == [pwm_of(0.8), pwm_of(-0.4)]
    assert b.vehicle.armed and any("mission item 2: COMPONENT_ARM_DISARM DENIED" in t for t in b.texts())
    fly(b, 60.0, until=lambda b: b.vehicle.landed)
    touchdown = b.fleet.t
    fly(b, 5.0)
    assert b.fleet.t - touchdown < 0.5 * b.store.get("COM_DISARM_LAND")
    assert reached(b) == [0, 1, 2, 3, 4, 5]
    assert servo(b)[:2] == [900, 900]               # disarmed: the disarmed value


@pytest.fixture(scope="module")
def server():
    pymav, sdk = free_udp_port(), free_udp_port()
    args = [a for k, v in {**OUTPUTS, "COM_PREARM_MODE": 2}.items() for a in ("--param", f"{k}={v}")]
    with Server("--endpoint", f"udpout:127.0.0.1:{pymav}", "--endpoint", f"udpout:127.0.0.1:{sdk}", "--speed", "4",
                *args) as srv:
        yield srv, pymav, sdk
    assert srv.returncode == 0


def test_pymavlink_sets_an_output_seen_in_servo_output_raw(server):
    srv, port, _ = server
    gcs = Gcs(port)
    try:
        gcs.connect()
        assert gcs.command(C.MAV_CMD_DO_SET_ACTUATOR, NAN, 0.6, NAN, NAN, NAN, NAN, 0).result == ACCEPTED
        msg = gcs.wait("SERVO_OUTPUT_RAW", lambda m: m.servo10_raw == pwm_of(0.6))
        assert msg.servo11_raw == pwm_of(-1.0) and msg.servo12_raw == 0 and 1000 <= msg.servo1_raw <= 2000
    finally:
        gcs.close()


async def mavsdk_set_actuator(port):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: PLC0415 - the client of this test
    from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: PLC0415
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: PLC0415
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        action, tel = ActionAsync(system), TelemetryAsync(system)
        await tel.set_rate_actuator_output_status(10.0)
        await action.set_actuator(1, -0.3)           # MAVSDK: param1 of set (1 - 1) // 6 = 0
        seen = []

        async def shows():
            seen.append(await tel.actuator_output_status())
            return abs(seen[-1].actuator[8] - -0.3) < 1e-6
        await until(shows, 10.0, "output 9 at -0.3 in ACTUATOR_OUTPUT_STATUS")
        return seen[-1]


def test_mavsdk_action_set_actuator_moves_output_9_seen_by_its_telemetry(server):
    _, _, port = server
    got = asyncio.run(asyncio.wait_for(mavsdk_set_actuator(port), timeout=60))
    assert got.active == 11 and got.actuator[10] == -1.0
