"""MAVSDK-Python's Failure plugin (``Failure.inject``, the blocking API) against the real ``tiltsitl serve``: as a PX4
user's test program injects failures and checks the failsafes. One server with failure injection off, one with it
on (PX4's own motor-failure test's parameters: CA_FAILURE_MODE 1, COM_ACT_FAIL_ACT 2 Land; the GNSS sensor
preset), each shared by its tests; judged by the vehicle's own telemetry, every wait bounded."""

import threading
import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.failure import Failure, FailureError, FailureResult, FailureType, FailureUnit
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, Telemetry
from sitl_support import Server, free_udp_port

SPEED = "4"
POLL_S = 0.05
ENABLED = ("--param", "SYS_FAILURE_EN=1", "--param", "CA_FAILURE_MODE=1", "--param", "COM_ACT_FAIL_ACT=2",
           "--param", "COM_FAIL_ACT_T=1", "--param", "SIM_SENS_PRESET=2")


class Drone:
    """A MAVSDK ground station on its own port, the server sending to it; STATUSTEXTs collected."""

    def __init__(self, *server_args: str):
        port = free_udp_port()
        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        self.server = Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED, *server_args).start()
        system = self.sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, self.server.console()
        self.failure, self.action, self.telemetry, self.param = (Failure(system), Action(system), Telemetry(system),
                                                                 Param(system))
        self.texts: list[str] = []
        self._lock = threading.Lock()
        self.telemetry.subscribe_status_text(lambda status, _: self._said(status.text))

    def _said(self, text: str) -> None:
        with self._lock:
            self.texts.append(text)

    def said(self, text: str) -> bool:
        with self._lock:
            return text in self.texts

    def inject(self, unit, type_, instance) -> FailureResult:
        try:
            return self.failure.inject(unit, type_, instance)
        except FailureError as e:
            return e.result

    def until(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(POLL_S)
        raise AssertionError(f"timed out waiting for {what}; STATUSTEXT: {self.texts[-8:]}")

    def take_off(self) -> None:
        self.until(lambda: self.telemetry.health().is_armable, 10.0, "armable")
        self.action.arm()
        self.action.takeoff()
        self.until(lambda: self.telemetry.position().relative_altitude_m > 2.4
                   and self.telemetry.flight_mode() == FlightMode.HOLD, 15.0, "hovering at the takeoff altitude")

    def land_and_disarm(self) -> None:
        if self.telemetry.armed():
            self.action.land()
        self.until(lambda: not self.telemetry.armed(), 20.0, "disarmed")

    def close(self) -> None:
        self.sdk.destroy()   # its systems and plugins first (none may outlive it)
        self.server.stop()


@pytest.fixture(scope="module")
def disabled():
    drone = Drone()
    yield drone
    drone.close()


@pytest.fixture(scope="module")
def enabled():
    drone = Drone(*ENABLED)
    yield drone
    drone.close()


def test_injection_off_is_disabled_for_mavsdk(disabled):
    """SYS_FAILURE_EN 0, an INT32 on the wire as PX4 sends it: MAVSDK's Failure plugin reads it when it finds the
    vehicle (failure_impl.cpp ``enable``) and answers DISABLED without sending. Its read races the plugin's own
    start: when it has not come back (a loaded machine), the plugin sends the command anyway, and the vehicle
    DENIES it aloud. Either way nothing is injected."""
    assert disabled.param.get_param_int("SYS_FAILURE_EN") == 0   # INT32, as PX4: MAVSDK reads it as an int
    result = disabled.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
    assert result in (FailureResult.DISABLED, FailureResult.DENIED), result
    if result == FailureResult.DENIED:
        disabled.until(lambda: disabled.said("Failure injection disabled (SYS_FAILURE_EN 0)"), 5.0, "the refusal")
    assert not disabled.telemetry.armed()


def test_a_combination_not_modelled_is_unsupported(enabled):
    assert enabled.inject(FailureUnit.SENSOR_BARO, FailureType.OFF, 0) == FailureResult.UNSUPPORTED
    assert enabled.inject(FailureUnit.SENSOR_GPS, FailureType.GARBAGE, 0) == FailureResult.UNSUPPORTED
    enabled.until(lambda: enabled.said("Failure GPS garbage unsupported: the GPS takes off, stuck, wrong, ok"), 5.0, "why")


def test_a_motor_the_vehicle_lacks_is_denied_with_a_statustext(enabled):
    assert enabled.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 7) == FailureResult.DENIED
    enabled.until(lambda: enabled.said("Failure injection denied: no motor 7: this vehicle has motors 1-4 (0: all)"),
                  5.0, "the refusal")


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_a_stuck_tilt_servo_in_hover_the_vehicle_holds_its_place(enabled):
    enabled.take_off()
    start = enabled.telemetry.position_velocity_ned().position
    assert enabled.inject(FailureUnit.SYSTEM_SERVO, FailureType.STUCK, 2) == FailureResult.SUCCESS
    enabled.until(lambda: enabled.said("Failure injected: servo 2 stuck"), 5.0, "the failure said")
    deadline = time.monotonic() + 1.5   # 6 s of the vehicle's time
    while time.monotonic() < deadline:
        p = enabled.telemetry.position_velocity_ned().position
        assert abs(p.north_m - start.north_m) + abs(p.east_m - start.east_m) + abs(p.down_m - start.down_m) < 0.3
        time.sleep(POLL_S)
    assert enabled.inject(FailureUnit.SYSTEM_SERVO, FailureType.OK, 0) == FailureResult.SUCCESS
    enabled.land_and_disarm()


def test_motor_off_in_hover_is_detected_and_the_vehicle_lands(enabled):
    enabled.take_off()
    assert enabled.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1) == FailureResult.SUCCESS
    enabled.until(lambda: enabled.said("Motor failure detected: motor 1, the allocation does without it "
                                       "(CA_FAILURE_MODE 1)"), 5.0, "the detection")
    enabled.until(lambda: enabled.telemetry.flight_mode() == FlightMode.LAND, 5.0, "LAND (COM_ACT_FAIL_ACT 2)")
    enabled.until(lambda: not enabled.telemetry.armed(), 20.0, "landed and disarmed")
    assert enabled.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 0) == FailureResult.SUCCESS


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_gps_off_with_the_gnss_preset_the_position_failsafe_descends_and_lands(enabled):
    enabled.take_off()
    assert enabled.telemetry.health().is_global_position_ok
    assert enabled.inject(FailureUnit.SENSOR_GPS, FailureType.OFF, 0) == FailureResult.SUCCESS
    # MAVSDK's health from SYS_STATUS: the GPS bit present but unhealthy
    enabled.until(lambda: not enabled.telemetry.health().is_global_position_ok, 5.0, "GPS unhealthy")
    enabled.until(lambda: enabled.said("Local position lost: no position fix for 5 s"), 10.0, "the position lost")
    enabled.until(lambda: enabled.telemetry.flight_mode() == FlightMode.LAND, 5.0, "Descend (AUTO.LAND)")
    enabled.until(lambda: not enabled.telemetry.armed(), 20.0, "landed and disarmed")
    assert enabled.inject(FailureUnit.SENSOR_GPS, FailureType.OK, 0) == FailureResult.SUCCESS
    enabled.until(lambda: enabled.telemetry.health().is_global_position_ok, 5.0, "GPS healthy again")



@pytest.fixture(scope="module")
def lagging():
    drone = Drone("--param", "SIM_SRV_TC=0.02")
    yield drone
    drone.close()


@pytest.mark.slow(10)   # seconds on an idle machine: make test-slow
def test_a_motor_failing_with_servo_lag_the_vehicle_flies_on_at_the_weight_sharing_attitude(lagging):
    """SIM_MOT_FAIL set by MAVSDK's Param plugin in hover, 20 ms tilt-servo lag, CA_MOTFAIL_TILT 1 (the default):
    MAVSDK's telemetry shows the attitude at which the three rotors share the load (roll 14.0, pitch 13.6 deg:
    sitl/flight/motor_failure.py) and the altitude held; SIM_MOT_FAIL 0 again repairs it."""
    lagging.take_off()
    lagging.param.set_param_int("SIM_MOT_FAIL", 1)
    lagging.until(lambda: lagging.said("Flying on 3 rotors without motor 1: tilting to roll 14.0, pitch 13.6 deg "
                                       "(CA_MOTFAIL_TILT)"), 5.0, "flying on")

    def tilted() -> bool:
        a = lagging.telemetry.attitude_euler()
        return abs(a.roll_deg - 13.95) < 1.0 and abs(a.pitch_deg - 13.56) < 1.0
    lagging.until(tilted, 5.0, "the weight-sharing attitude")
    deadline = time.monotonic() + 0.5   # 2 s of the vehicle's time at --speed 4
    while time.monotonic() < deadline:
        assert abs(lagging.telemetry.position().relative_altitude_m - 2.5) < 0.05 and tilted()
        time.sleep(POLL_S)
    assert lagging.telemetry.flight_mode() == FlightMode.HOLD and lagging.telemetry.armed()
    lagging.param.set_param_int("SIM_MOT_FAIL", 0)
    lagging.until(lambda: lagging.said("Motor 1 restored: allocating on 4 rotors"), 5.0, "the repair")
