"""No valid home (COM_HOME_EN 0), as PX4 has it. A failsafe's Return, which cannot run without a home, falls
through to Land where the vehicle is (PX4 commander/failsafe/framework.cpp getSelectedAction); the pilot's
Return is refused (Commander.cpp VEHICLE_CMD_NAV_RETURN_TO_LAUNCH: TEMPORARILY_REJECTED, printRejectMode);
a mission's RTL item lands where it is. On the real core (``Bench``) and, for the link loss, the real server."""

import math

import pytest
from mission_support import ACCEPTED, fly, item, start
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port, heartbeats_every, hovering, position_target

from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight.vehicle import NO_HOME_LAND

C = mavlink
AWAY_M = 3.0          # flown this far north of home before the failsafe
ON_SPOT_M = 0.3       # landed this close (horizontally) to where the failsafe found it, 3 m from home
SETPOINT_EVERY = 50   # Bench steps (2 control periods each) between setpoints of the stream: 10 Hz


def armed(m) -> bool:
    return bool(m.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED)


def gcs_heartbeat():
    return C.MAVLink_heartbeat_message(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


class Away:
    """Armed, taken off, flown AWAY_M north in OFFBOARD (a setpoint stream), a GCS heard."""

    def __init__(self, **params):
        self.b = hovering(**params)
        self.b.send(gcs_heartbeat())
        self.setpoints, self.heartbeats, self._n = True, True, 0
        self.target = position_target(AWAY_M, 0.0, -2.5)
        self.b.send(self.target)
        assert self.b.command(C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              modes.MAIN_OFFBOARD)[0].result == ACCEPTED
        self.run(6.0)
        assert math.dist(self.b.pos_ned_m, (AWAY_M, 0.0, -2.5)) < 0.2

    def each(self):
        self._n += 1
        if self._n % SETPOINT_EVERY == 0:
            if self.setpoints:
                self.b.send(self.target)
            if self.heartbeats:
                self.b.send(gcs_heartbeat())

    def run(self, seconds):
        self.b.run(seconds, each=self.each)

    def lands_where_it_is(self, max_s=20.0):
        modes_seen = set()
        fly(self.b, max_s, until=lambda b: modes_seen.add(b.vehicle.mode) or not b.vehicle.armed)
        assert modes.RTL not in modes_seen and modes.LAND in modes_seen
        x, y, z = self.b.pos_ned_m
        assert math.hypot(x - AWAY_M, y) < ON_SPOT_M and abs(z) < 0.05   # down where it was, not at home


@pytest.mark.slow(6)   # seconds on an idle machine: make test-slow
@pytest.mark.parametrize("lose, param", [("heartbeats", "NAV_DLL_ACT"), ("setpoints", "COM_OBL_RC_ACT")])
def test_a_return_failsafe_without_a_home_holds_then_lands_where_it_is(lose, param):
    a = Away(COM_HOME_EN=0, NAV_DLL_ACT=2, COM_OBL_RC_ACT=3, COM_DL_LOSS_T=1.0, COM_OF_LOSS_T=1.0,
             COM_FAIL_ACT_T=1.0)
    setattr(a, lose, False)
    a.run(1.5)
    assert a.b.vehicle.mode == modes.HOLD
    a.lands_where_it_is()
    failsafe = [t for t in a.b.texts() if t.startswith("Failsafe")]
    note = f"{param}; no home to return to: COM_HOME_EN 0"
    assert failsafe[0].endswith(f": HOLD, LAND in 1 s ({note})"), failsafe
    assert failsafe[1] == f"Failsafe: LAND after 1 s of HOLD (COM_FAIL_ACT_T, {note})"


def test_with_a_home_the_same_failsafe_returns_home():
    """The control: COM_HOME_EN 1 (PX4's default), the same link loss flies AUTO.RTL."""
    a = Away(NAV_DLL_ACT=2, COM_DL_LOSS_T=1.0, COM_FAIL_ACT_T=1.0)
    a.heartbeats = False
    a.run(3.0)
    assert a.b.vehicle.mode == modes.RTL


def test_a_geofence_return_without_a_home_lands_where_it_is():
    a = Away(COM_HOME_EN=0, GF_ACTION=3)
    a.b.send(C.MAVLink_param_set_message(1, 1, b"GF_MAX_HOR_DIST", 2.0, C.MAV_PARAM_TYPE_REAL32))  # now beyond it
    a.run(0.5)
    assert a.b.vehicle.mode == modes.LAND and NO_HOME_LAND in a.b.texts()
    a.setpoints = False
    a.lands_where_it_is()


def test_the_pilots_return_without_a_home_is_refused_and_the_vehicle_stays():
    b = hovering(COM_HOME_EN=0)
    ack, _ = b.command(C.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert ack.result == C.MAV_RESULT_TEMPORARILY_REJECTED and b.vehicle.mode == modes.HOLD
    assert b.texts()[-1] == "Switching to AUTO_RTL is currently not available (no home: COM_HOME_EN 0)"
    ack, _ = b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_AUTO_RTL)
    assert ack.result == C.MAV_RESULT_TEMPORARILY_REJECTED and b.vehicle.mode == modes.HOLD


def test_a_missions_rtl_item_without_a_home_lands_where_it_is():
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=2.0), item(1, north=AWAY_M, z=2.0),
               item(2, C.MAV_CMD_NAV_RETURN_TO_LAUNCH, x=0, y=0, z=0.0)], COM_HOME_EN=0)
    rows = fly(b, 40.0)
    assert max(-r[2][2] for r in rows) < 2.1                     # no climb to RTL_RETURN_ALT either
    x, y, z = b.pos_ned_m
    assert math.hypot(x - AWAY_M, y) < ON_SPOT_M and abs(z) < 0.05


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_on_the_server_a_link_loss_return_without_a_home_lands_where_it_is():
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "4", "--param", "COM_HOME_EN=0",
                    "--param", "NAV_DLL_ACT=2", "--param", "COM_DL_LOSS_T=1", "--param", "COM_FAIL_ACT_T=1",
                    "--param", "MIS_TAKEOFF_ALT=1.5") as srv:
            gcs.connect()
            heartbeats = heartbeats_every(gcs, 0.25)
            assert gcs.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=heartbeats).result == 0
            assert gcs.command(C.MAV_CMD_NAV_TAKEOFF, each=heartbeats).result == 0
            gcs.wait("STATUSTEXT", lambda m: "Takeoff complete" in m.text, each=heartbeats)
            seen = []
            gcs.wait("HEARTBEAT", lambda m: seen.append(m.custom_mode) or not armed(m),
                     timeout_s=15)
            assert modes.LAND in seen and modes.RTL not in seen
            assert srv.stop() == 0
        assert ("Failsafe: LAND after 1 s of HOLD (COM_FAIL_ACT_T, NAV_DLL_ACT; no home to return to: COM_HOME_EN 0)"
                in srv.console())
    finally:
        gcs.close()
