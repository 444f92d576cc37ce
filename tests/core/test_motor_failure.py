"""SIM_MOT_FAIL in flight: the core allocates on the other three rotors; the SITL names the motor, says
after MOTOR_REPORT_S whether the three hold the commanded wrench (else what is lost), clears the
MOTOR_OUTPUTS health bit; and how well three rotors hold the pose, measured.

Measured here (2.5 m hover, 1 kHz control): with ideal actuators (the default) the allocation is square
(six inputs, six wrench components) and three rotors hold exactly as four do, under the paper's case c
disturbance too; a motor lag (SIM_MOT_TC 20 ms) costs a transient of about a millimetre and 0.3 deg; a
tilt-servo lag up to 5 ms a transient of 0.3 deg; 10 ms (SIM_SRV_TC) 1 mm and 0.79 deg, the servo turning
the shorter way across +-180 deg; a tilt-servo lag of 50 ms loses the attitude and the vehicle tumbles:
at hover the rotor opposite the failed one runs at almost no thrust (the other two carry the vehicle,
tilted about 29 deg), so the direction of its small force, and with it its tilt, swings faster than
the servo follows."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import hovering

from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import wire
from tiltsitl.sitl.flight.actuators import MOTOR_REPORT_S, tracking_errors

MOTOR_OUTPUTS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
# the allocation's part alone: the attitude target kept level (CA_MOTFAIL_TILT 0), not turned to where three
# rotors share the load (sitl/flight/motor_failure.py; its tests: tests/sitl/flight/test_motor_failure_fly_on.py)
KEEP = {"CA_MOTFAIL_TILT": 0}


def param_set(name, value):
    return wire.param_set(1, 1, name, value)   # SIM_MOT_FAIL is INT32, bytewise


def motor_outputs_healthy(b) -> bool:
    _, replies = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    status = [m for m in replies if m.get_type() == "SYS_STATUS"][-1]
    return bool(status.onboard_control_sensors_health & MOTOR_OUTPUTS)


def peak_errors(b, seconds):
    """(peak position error m, peak attitude error deg) over ``seconds``."""
    peaks = np.zeros(2)
    end = b.fleet.t + seconds
    while b.fleet.t < end:
        b.step()
        peaks = np.maximum(peaks, tracking_errors(b.fleet.out[0]))
    return tuple(peaks)


@pytest.mark.slow(6)   # seconds on an idle machine: make test-slow
@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_a_motor_failed_in_flight_is_named_and_three_ideal_rotors_hold_the_pose(motor):
    b = hovering(**KEEP)
    here = b.pos_ned_m.copy()
    assert motor_outputs_healthy(b)
    b.send(param_set("SIM_MOT_FAIL", motor))
    b.run(MOTOR_REPORT_S + 0.5)
    texts = b.texts()
    others = ", ".join(str(i) for i in range(1, 5) if i != motor)
    assert f"Motor {motor} failed (SIM_MOT_FAIL): allocating on rotors {others}" in texts
    held = [t for t in texts if t.startswith(f"Motor {motor} out")]
    assert len(held) == 1 and "commanded wrench held" in held[0], texts
    assert b.fleet.out[0][OUT["motor_rad_s"]][motor - 1] == 0.0
    assert not motor_outputs_healthy(b)
    pos_m, att_deg = peak_errors(b, 3.0)
    assert pos_m < 1e-3 and att_deg < 0.01
    np.testing.assert_allclose(b.pos_ned_m, here, atol=1e-3)
    b.send(param_set("SIM_MOT_FAIL", 0))
    b.run(0.1)
    assert "Motor %d restored: allocating on 4 rotors" % motor in b.texts() and motor_outputs_healthy(b)


def test_under_the_paper_disturbance_three_rotors_hold_as_well_as_four():
    b = hovering(SIM_DIST_TYPE=1, **KEEP)
    four = peak_errors(b, 4.0)
    b.send(param_set("SIM_MOT_FAIL", 1))
    three = peak_errors(b, 4.0)
    assert three[0] < 1.2 * four[0] + 1e-4 and three[1] < 1.2 * four[1] + 0.01, (four, three)  # 1.5 mm, 0.65 deg
    assert not any("cannot hold" in t for t in b.texts())


def test_a_motor_lag_costs_a_millimetre_of_transient():
    b = hovering(SIM_MOT_TC=0.02, **KEEP)
    b.send(param_set("SIM_MOT_FAIL", 1))
    pos_m, att_deg = peak_errors(b, 3.0)
    assert pos_m < 0.005 and att_deg < 1.0
    assert any("commanded wrench held" in t for t in b.texts())


def test_with_servo_lag_three_rotors_cannot_hold_and_say_what_is_lost():
    b = hovering(SIM_SRV_TC=0.05, **KEEP)
    b.send(param_set("SIM_MOT_FAIL", 1))
    b.run(MOTOR_REPORT_S + 0.5)
    report = [t for t in b.texts() if t.startswith("Motor 1 out")]
    assert len(report) == 1 and "cannot hold the commanded wrench: lost |F| up to" in report[0], b.texts()
    assert any(t.startswith("Actuators saturated") for t in b.texts())
    assert tracking_errors(b.fleet.out[0])[1] > 10.0     # the attitude is gone
