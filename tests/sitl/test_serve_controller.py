"""A user controller (control/user.py) flown on the real ``tiltsitl serve`` by a pymavlink ground station:
its parameters through the PARAM protocol, a hold it flies, and a NaN it gives that stops the motors and is
said in a STATUSTEXT."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port, position_target

from tiltsitl.mavlink import modes

HOLD = (0.0, 0.0, -1.0)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
# the template's PD (examples/controllers/template.py) in short, and a parameter that makes it give NaN
LAW = '''
from tiltsitl.base import math3d as m3
from tiltsitl.control import userlib as ul
from tiltsitl.control.user import Controller, Parameter


def control(t, state, reference, dt, airframe, params, memory, wrench):
    m, g = airframe[ul.MASS], airframe[ul.GRAVITY]
    e_p, e_v, a_ref = ul.translation_errors(state, reference)
    for i in range(3):
        wrench[i] = m * (a_ref[i] + params[0] * e_p[i] + 6.0 * e_v[i])
    wrench[2] -= m * g
    q_e, w_ref, _ = ul.attitude_reference(state, reference)
    s = 2.0 if q_e[0] >= 0.0 else -2.0
    w = ul.vec3(state, ul.OMEGA)
    for i in range(3):
        wrench[3 + i] = airframe[ul.INERTIA + i] * (-100.0 * s * q_e[1 + i] - 20.0 * w[i])
    if params[1] != 0.0:
        wrench[0] = math.nan


CONTROLLER = Controller("test PD", control, params=(
    Parameter("UTEST_KP", 9.0, 0.0, 100.0, "1/s^2", "position stiffness"),
    Parameter("UTEST_NAN", 0, 0, 1, "", "1: give NaN")))
'''


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    law = tmp_path_factory.mktemp("law") / "law.py"
    law.write_text("import math\n" + LAW)
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "4", "--controller", str(law),
                    "--param", "UTEST_KP=7") as srv:
            gcs.connect()
            yield srv, gcs
            assert srv.stop() == 0, srv.console()
    finally:
        gcs.close()


def param(gcs, name: str, value: float | None = None, each=None):
    """PARAM_SET (with ``value``) or PARAM_REQUEST_READ of ``name`` -> its PARAM_VALUE."""
    if value is None:
        gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
    else:
        gcs.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    return gcs.wait("PARAM_VALUE", lambda m: m.param_id == name, each=each)


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_its_parameters_are_read_and_set_over_the_param_protocol(served):
    _, gcs = served
    assert param(gcs, "UTEST_KP").param_value == 7.0   # --param at start
    assert param(gcs, "UTEST_KP", 9.0).param_value == 9.0
    assert param(gcs, "UTEST_NAN").param_type == mavlink.MAV_PARAM_TYPE_REAL32


def test_it_flies_the_hold_then_a_nan_stops_the_motors_and_is_said(served):
    _, gcs = served
    stream = lambda: gcs.mav.send(position_target(*HOLD))   # noqa: E731 - a setpoint with every message
    stream()
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=stream).result == ACCEPTED
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD, 0,
                      each=stream)
    assert ack.result == ACCEPTED
    start = gcs.wait("LOCAL_POSITION_NED", each=stream).time_boot_ms
    held = gcs.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), HOLD) < 0.05 and abs(m.vz) < 0.05,
                    timeout_s=30.0, each=stream)
    assert held.time_boot_ms - start < 6000   # on the vehicle's clock: the PD's time constant is under a second
    assert param(gcs, "UTEST_NAN", 1.0, each=stream).param_value == 1.0
    gcs.wait("STATUSTEXT", lambda m: "Controller NaN/inf at" in m.text and "motors stopped" in m.text,
             timeout_s=15.0, each=stream)
    falling = gcs.wait("LOCAL_POSITION_NED", lambda m: m.vz > 1.0, timeout_s=15.0, each=stream)
    assert falling.z > HOLD[2]   # below the hold: nothing holds it up
