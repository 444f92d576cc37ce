"""Failsafes (``flight.failsafes``) and actuator reports (``flight.actuators``): setpoint loss (HOLD, then
COM_OBL_RC_ACT after COM_FAIL_ACT_T), GCS link loss (COM_DL_LOSS_T, NAV_DLL_ACT), Return as AUTO.RTL, saturation told in
STATUSTEXT and SYS_STATUS (a failed motor: tests/core/test_motor_failure.py).

The timing is tested on the vehicle logic alone (OUT rows made by hand, simulation time passed in);
the whole chains on the real core (``Bench``) and, for the link loss, on the real server."""

import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, Gcs, Server, free_udp_port, heartbeats_every, position_target, velocity_target

from tiltsitl.base import airframe
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import PARAMS
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight import failsafes
from tiltsitl.sitl.flight.vehicle import Vehicle

pytestmark = pytest.mark.slow(50)  # about 50 s on an idle machine: started early in a parallel run

DT = 0.01
MOTOR_OUTPUTS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


class Params:
    def __init__(self, **values):
        self.values = {p.name: float(p.default) for p in PARAMS} | values

    def get(self, name):
        return self.values[name]


AF = airframe.load()


def airborne_row(z=-2.0):
    """Hovering at ``z``: the commanded force holds the weight (the land detector sees no ground contact)."""
    row = np.zeros(OUT.size)
    row[OUT["quat"]] = (1.0, 0.0, 0.0, 0.0)
    row[OUT["pos_ned_m"]] = (0.0, 0.0, z)
    row[OUT["cmd_force_ned_n"]] = (0.0, 0.0, -AF.mass_kg * AF.gravity_m_s2)
    return row


class Clock:
    """A vehicle in the air, armed, stepped in simulation time by hand."""

    def __init__(self, **params):
        self.params = Params(**params)
        self.v = Vehicle(self.params, AF)
        assert self.v.arm(0.0) == mavlink.MAV_RESULT_ACCEPTED
        self.v.events.clear()
        self.t = 0.0
        self.row = airborne_row()
        self.texts = []

    def run(self, seconds, each=None):
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t += DT
            if each is not None:
                each(self.t)
            self.v.update(self.t, self.row)
            self.texts += [e.text for e in self.v.events]
            self.v.events.clear()

    def offboard(self):
        self.v.receive_position_target(position_target(), self.t)
        assert self.v.set_mode(self.t, modes.OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED

    def stream(self, t):
        self.v.receive_position_target(position_target(), t)


def test_setpoint_loss_holds_then_lands_after_com_fail_act_t():
    c = Clock(COM_OF_LOSS_T=1.0, COM_FAIL_ACT_T=5.0)
    c.offboard()
    c.run(2.0, each=c.stream)
    c.run(0.98)
    assert c.v.mode == modes.OFFBOARD
    c.run(0.05)
    assert c.v.mode == modes.HOLD and c.v.failsafes.in_force == failsafes.OFFBOARD_LOSS
    assert c.v.system_status == mavlink.MAV_STATE_CRITICAL
    assert any("no offboard setpoint" in t and "LAND in 5 s" in t and "COM_OBL_RC_ACT" in t for t in c.texts)
    c.run(4.9)
    assert c.v.mode == modes.HOLD
    c.run(0.2)
    assert c.v.mode == modes.LAND
    assert any("LAND after 5 s of HOLD" in t for t in c.texts)


@pytest.mark.parametrize("action, mode, said", [
    (5, modes.HOLD, "HOLD (COM_OBL_RC_ACT)"),
    (4, modes.LAND, "Failsafe: LAND after 1 s of HOLD (COM_FAIL_ACT_T, COM_OBL_RC_ACT)"),
    (3, modes.RTL, "Failsafe: Return (AUTO.RTL) after 1 s of HOLD (COM_FAIL_ACT_T, COM_OBL_RC_ACT)")])
def test_com_obl_rc_act_hold_stays_land_lands_and_return_is_rtl(action, mode, said):
    c = Clock(COM_OBL_RC_ACT=action, COM_FAIL_ACT_T=1.0)
    c.offboard()
    c.run(4.0)
    assert c.v.mode == mode
    assert any(said in t for t in c.texts), c.texts
    if mode == modes.RTL:   # the real RTL: climbing from 2 m to RTL_RETURN_ALT where it is, failsafe in force
        assert c.v.auto.rtl is not None and c.v.failsafes.in_force == failsafes.OFFBOARD_LOSS
        pos, _ = c.v.auto.target(modes.RTL, c.t + 60.0)
        assert pos.pos_ned_m == pytest.approx((0.0, 0.0, 1.0))   # within RTL_MIN_DIST of home: down here
        far = Clock(COM_OBL_RC_ACT=3, COM_FAIL_ACT_T=0.0, RTL_RETURN_ALT=30.0)
        far.row[OUT["pos_ned_m"]] = (20.0, 0.0, -2.0)
        far.offboard()
        far.run(1.05)
        assert far.v.mode == modes.RTL and far.v.auto.rtl.places == [(20.0, 0.0, -30.0), (0.0, 0.0, -30.0),
                                                                     (0.0, 0.0, 1.0)]
        assert any("Return (AUTO.RTL) (COM_OBL_RC_ACT)" in t for t in far.texts), far.texts


def test_nav_dll_act_2_returns_and_a_return_in_progress_goes_on():
    c = Clock(NAV_DLL_ACT=2, COM_DL_LOSS_T=1.0, COM_FAIL_ACT_T=1.0)
    c.v.failsafes.gcs_heartbeat(0.0)
    c.run(2.5)
    assert c.v.mode == modes.RTL and c.v.failsafes.in_force == failsafes.LINK_LOSS
    assert any("Failsafe: Return (AUTO.RTL) after 1 s of HOLD (COM_FAIL_ACT_T, NAV_DLL_ACT)" in t for t in c.texts)
    d = Clock(NAV_DLL_ACT=2, COM_DL_LOSS_T=1.0)
    d.v.failsafes.gcs_heartbeat(0.0)
    assert d.v.set_mode(0.0, modes.RTL) == mavlink.MAV_RESULT_ACCEPTED
    d.run(2.0)
    assert d.v.mode == modes.RTL and any("Return goes on" in t for t in d.texts), d.texts


def test_com_fail_act_t_zero_lands_at_once():
    c = Clock(COM_FAIL_ACT_T=0.0)
    c.offboard()
    c.run(1.05)
    assert c.v.mode == modes.LAND


def test_a_mode_command_during_the_hold_cancels_the_landing():
    c = Clock(COM_FAIL_ACT_T=2.0)
    c.offboard()
    c.run(1.5)
    assert c.v.failsafes.pending is not None
    assert c.v.set_mode(c.t, modes.HOLD) == mavlink.MAV_RESULT_ACCEPTED   # the pilot acknowledges: stay
    c.run(5.0)
    assert c.v.mode == modes.HOLD and c.v.failsafes.in_force is None
    assert any("cancelled" in t for t in c.texts)


def test_link_loss_needs_a_gcs_heard_first():
    c = Clock(NAV_DLL_ACT=3, COM_DL_LOSS_T=2.0)
    c.run(30.0)
    assert c.v.mode == modes.HOLD and not c.v.failsafes.link_lost and not c.texts


def test_link_loss_holds_then_lands_and_a_heartbeat_in_the_hold_cancels():
    c = Clock(NAV_DLL_ACT=3, COM_DL_LOSS_T=2.0, COM_FAIL_ACT_T=3.0)
    c.offboard()
    c.v.failsafes.gcs_heartbeat(c.t)
    c.run(1.9, each=c.stream)                  # setpoints stream, the GCS heartbeat does not
    assert c.v.mode == modes.OFFBOARD
    c.run(0.2, each=c.stream)
    assert c.v.mode == modes.HOLD and c.v.failsafes.link_lost
    assert any("no GCS heartbeat for 2 s (COM_DL_LOSS_T)" in t and "NAV_DLL_ACT" in t for t in c.texts)
    c.run(2.0)
    c.v.failsafes.gcs_heartbeat(c.t)           # back before the action (due 3 s after the loss)
    c.run(1.5)
    assert c.v.mode == modes.HOLD and not c.v.failsafes.link_lost and c.v.failsafes.in_force is None
    assert c.v.system_status == mavlink.MAV_STATE_ACTIVE
    assert any("GCS link regained, failsafe action cancelled" in t for t in c.texts)

    c.run(0.6)                                 # lost again, for good this time
    assert c.v.mode == modes.HOLD and c.v.failsafes.link_lost
    c.run(2.9)
    assert c.v.mode == modes.HOLD
    c.run(0.2)
    assert c.v.mode == modes.LAND


def test_link_loss_timeout_counts_wall_seconds_of_the_link():
    c = Clock(NAV_DLL_ACT=3, COM_DL_LOSS_T=2.0)
    c.v.failsafes.link_time_scale = 4.0        # --speed 4: a GCS heartbeat every 4 s of simulation time
    c.v.failsafes.gcs_heartbeat(c.t)
    c.run(7.9)
    assert not c.v.failsafes.link_lost
    c.run(0.2)
    assert c.v.failsafes.link_lost


def test_nav_dll_act_zero_disables_and_hold_only_holds():
    off = Clock(NAV_DLL_ACT=0, COM_DL_LOSS_T=1.0)
    off.v.failsafes.gcs_heartbeat(0.0)
    off.run(10.0)
    assert not off.v.failsafes.link_lost and off.v.failsafes.in_force is None
    hold = Clock(NAV_DLL_ACT=1, COM_DL_LOSS_T=1.0, COM_FAIL_ACT_T=1.0)
    hold.v.failsafes.gcs_heartbeat(0.0)
    hold.run(10.0)
    assert hold.v.failsafes.link_lost and hold.v.mode == modes.HOLD and hold.v.failsafes.pending is None


def test_a_landing_vehicle_goes_on_landing_and_disarmed_there_is_no_failsafe():
    c = Clock(NAV_DLL_ACT=3, COM_DL_LOSS_T=1.0)
    c.v.failsafes.gcs_heartbeat(0.0)
    c.v.land(0.0)
    c.run(2.0)
    assert c.v.mode == modes.LAND and any("landing goes on" in t for t in c.texts)
    d = Clock(NAV_DLL_ACT=3, COM_DL_LOSS_T=1.0)
    d.v.failsafes.gcs_heartbeat(0.0)
    assert d.v.disarm(0.0, force=True) == mavlink.MAV_RESULT_ACCEPTED
    d.run(5.0)
    assert not d.v.failsafes.link_lost and d.v.failsafes.in_force is None


# --- on the real core -----------------------------------------------------------------------------

def arm_and_take_off(b):
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    b.run(4.5)
    assert b.vehicle.mode == modes.HOLD and b.pos_ned_m[2] == pytest.approx(-2.5, abs=0.1)


def test_setpoint_loss_chain_on_the_core_ends_landed_and_disarmed():
    b = Bench(COM_FAIL_ACT_T=1.0)
    arm_and_take_off(b)
    b.send(position_target(0.5, 0.0, -2.5))
    b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD)
    b.run(2.0, each=lambda: b.send(position_target(0.5, 0.0, -2.5)))
    b.run(2.5)
    assert b.vehicle.mode == modes.LAND
    b.run(9.0)   # 3.6 s down at MPC_LAND_SPEED, landed 5/3 LNDMC_TRIG_TIME later, disarmed COM_DISARM_LAND after
    assert not b.vehicle.armed and b.vehicle.landed
    texts = b.texts()
    assert [t for t in texts if t.startswith("Failsafe")][:2] == [
        "Failsafe: no offboard setpoint for 1 s (COM_OF_LOSS_T): HOLD, LAND in 1 s (COM_OBL_RC_ACT)",
        "Failsafe: LAND after 1 s of HOLD (COM_FAIL_ACT_T, COM_OBL_RC_ACT)"]
    assert "Landing complete, disarmed after 2 s (COM_DISARM_LAND)" in texts


def sys_status(b):
    """SYS_STATUS now (REQUEST_MESSAGE)."""
    _, replies = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    return [m for m in replies if m.get_type() == "SYS_STATUS"][-1]   # the answer comes last


def test_saturation_is_told_when_it_starts_and_ends_and_clears_motor_outputs_health():
    b = Bench(SIM_DIST_TYPE=2)
    arm_and_take_off(b)
    assert sys_status(b).onboard_control_sensors_health & MOTOR_OUTPUTS
    b.store.set("SIM_DIST_FZ", -250.0)          # an upward gust beyond what the rotors can push against
    b.run(0.5)
    assert b.autopilot.actuators.saturated
    assert not sys_status(b).onboard_control_sensors_health & MOTOR_OUTPUTS
    b.store.set("SIM_DIST_FZ", 0.0)
    b.run(3.0)
    assert sys_status(b).onboard_control_sensors_health & MOTOR_OUTPUTS
    texts = b.texts()
    started = [t for t in texts if t.startswith("Actuators saturated: lost |F|")]
    ended = [t for t in texts if t.startswith("Actuators within limits again")]
    assert len(started) == 1 and len(ended) == 1, texts   # one episode, told once each way
    lost_f = float(started[0].split("|F| ")[1].split(" N")[0])
    assert lost_f > 1.0


# --- the real server ----------------------------------------------------------------------------

def test_gcs_heartbeat_loss_on_the_server_holds_then_lands_and_disarms():
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "4", "--param", "COM_DL_LOSS_T=1", "--param", "NAV_DLL_ACT=3",
                    "--param", "COM_FAIL_ACT_T=2", "--param", "MIS_TAKEOFF_ALT=1.5") as srv:
            gcs.connect()
            heartbeats = heartbeats_every(gcs, 0.5)
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=heartbeats).result == 0
            assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, each=heartbeats).result == 0
            gcs.wait("STATUSTEXT", lambda m: "Takeoff complete" in m.text, each=heartbeats)
            hb = gcs.wait("HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL, timeout_s=5)
            assert hb.custom_mode == modes.HOLD and time.monotonic() - heartbeats.last_s >= 0.9  # 1 s of the link, not 1/4
            gcs.wait("HEARTBEAT", lambda m: m.custom_mode == modes.LAND, timeout_s=5)
            gcs.wait("HEARTBEAT", lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=10)
            assert srv.stop() == 0
        console = srv.console()
        assert "Failsafe: no GCS heartbeat for 1 s (COM_DL_LOSS_T): HOLD, LAND in 2 s (NAV_DLL_ACT)" in console
        assert "Landing complete, disarmed" in console
    finally:
        gcs.close()


class Flight:
    """A pymavlink GCS flying the real server in OFFBOARD: ``each`` keeps the setpoint stream and the GCS
    heartbeat going (either can be stopped), ``wait`` keeps the latest LOCAL_POSITION_NED and the heights."""

    def __init__(self, gcs):
        self.gcs, self.target, self.setpoints, self.heartbeats = gcs, position_target(), True, True
        self._sent = self._beat = 0.0
        self.pos = None
        self.heights = []

    def each(self):
        now = time.monotonic()
        if self.setpoints and now - self._sent >= 0.05:
            self._sent = now
            self.gcs.mav.send(self.target)
        if self.heartbeats and now - self._beat >= 0.5:
            self._beat = now
            self.gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def wait(self, type_, condition, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.each()
            m = self.gcs.pump(0.02)
            if m is None:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                self.pos = (m.x, m.y, m.z)
                self.heights.append(-m.z)
            if m.get_type() == type_ and condition(m):
                return m
        raise AssertionError(f"no {type_} within {timeout_s} s; STATUSTEXT seen: {self.gcs.texts}")

    def off_in_offboard(self, x, z):
        """Armed in OFFBOARD and flown to (x, 0, z)."""
        self.target = position_target(x, 0.0, z)
        self.gcs.connect()
        self.wait("HEARTBEAT", lambda m: True, 5.0)
        assert self.gcs.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                modes.MAIN_OFFBOARD, each=self.each).result == 0
        assert self.gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=self.each).result == 0
        self.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), (x, 0.0, z)) < 0.2, 60.0)


def armed(m):
    return bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


RETURN_ALT_M, AWAY_M, HOME_TOLERANCE_M = 4.0, 8.0, 0.3


def returned_home(f):
    """From the start of AUTO.RTL on: up to RTL_RETURN_ALT, home, down and disarmed."""
    f.heights.clear()
    f.wait("HEARTBEAT", lambda m: not armed(m), 90.0)
    assert abs(max(f.heights) - RETURN_ALT_M) < 0.15                                   # climbed to RTL_RETURN_ALT
    assert math.hypot(f.pos[0], f.pos[1]) < HOME_TOLERANCE_M and abs(f.pos[2]) < 0.05   # home, on the ground


RETURNED = "Return complete: landed, disarmed after 2 s (COM_DISARM_LAND)"


@pytest.mark.parametrize("lose, param", [("setpoints", "COM_OBL_RC_ACT=3"), ("heartbeats", "NAV_DLL_ACT=2")])
def test_on_the_server_a_return_failsafe_flies_auto_rtl_home_lands_and_disarms(lose, param):
    """Offboard setpoint loss with COM_OBL_RC_ACT 3, GCS link loss with NAV_DLL_ACT 2: HOLD for
    COM_FAIL_ACT_T, then AUTO.RTL: up to RTL_RETURN_ALT, home, down, landed, disarmed."""
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "2", "--param", param,
                    "--param", "COM_FAIL_ACT_T=1", "--param", "COM_DL_LOSS_T=1",
                    "--param", f"RTL_RETURN_ALT={RETURN_ALT_M:g}") as srv:
            f = Flight(gcs)
            f.off_in_offboard(AWAY_M, -2.0)
            setattr(f, lose, False)
            f.wait("HEARTBEAT", lambda m: m.custom_mode == modes.HOLD, 15.0)
            hb = f.wait("HEARTBEAT", lambda m: m.custom_mode == modes.RTL, 15.0)
            assert hb.system_status == mavlink.MAV_STATE_CRITICAL   # the failsafe stays in force
            returned_home(f)
            assert srv.stop() == 0
        console = srv.console()
        assert "Return (AUTO.RTL) after 1 s of HOLD (COM_FAIL_ACT_T, " + param.split("=")[0] + ")" in console
        assert RETURNED in console
    finally:
        gcs.close()


def test_on_the_server_a_geofence_breach_with_gf_action_3_returns_home_by_auto_rtl():
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "2", "--param", "GF_ACTION=3",
                    "--param", "GF_MAX_HOR_DIST=5", "--param", f"RTL_RETURN_ALT={RETURN_ALT_M:g}") as srv:
            f = Flight(gcs)
            f.off_in_offboard(3.0, -2.0)
            f.target = velocity_target(1.0, 0.0, 0.0)                          # flown out by velocity
            f.wait("HEARTBEAT", lambda m: m.custom_mode == modes.RTL, 30.0)
            assert f.pos[0] > 5.0
            returned_home(f)
            assert srv.stop() == 0
        assert "beyond GF_MAX_HOR_DIST 5 m: Return (AUTO.RTL)" in srv.console() and RETURNED in srv.console()
    finally:
        gcs.close()
