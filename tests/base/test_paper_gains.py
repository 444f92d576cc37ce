"""The registry's defaults are the paper's Tables 1 and 2, with Table 2's misprint corrected
(docs/paper-corrections.md): k_wx,d is printed 8.0 and is 0.8."""

import math

import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import defaults

AF = airframe.load()

# Tables 1 and 2 written out (k_wx,d as corrected).
TABLES = {
    "POS_K_X": 2.0, "POS_K_Y": 2.0, "POS_K_Z": 2.0, "ATT_K_Q": 3.8,
    "VEL_KP_X": 8.0, "VEL_KP_Y": 8.0, "VEL_KP_Z": 8.0, "VEL_KD_X": 0.8, "VEL_KD_Y": 0.8, "VEL_KD_Z": 0.8,
    "RATE_KP_X": 8.0, "RATE_KP_Y": 8.0, "RATE_KP_Z": 8.0, "RATE_KD_X": 0.8, "RATE_KD_Y": 0.8, "RATE_KD_Z": 0.8,
    "ESO_F_B1": 300.0, "ESO_F_B2": 30000.0, "ESO_M_B1": 300.0, "ESO_M_B2": 30000.0,
}


def test_defaults_are_tables_1_and_2():
    d = defaults()
    assert {name: d[name] for name in TABLES} == TABLES


def step_error_deg(euler_rad, params):
    """Attitude error (deg) of a step from level hover to ``euler_rad``, sampled at 100 Hz for 3 s."""
    f = core.Fleet.create(AF, params, pos_ned_m=(0.0, 0.0, -3.0))
    f.advance(0.5, core.hold_setpoint((0.0, 0.0, -3.0)))
    q_d = m3.quat_from_euler(*euler_rad)
    log = f.advance(3.0, core.hold_setpoint((0.0, 0.0, -3.0), q_d), log_hz=100.0)[0]
    return np.degrees(m3.attitude_error_rad(log[:, OUT["quat"]], q_d))


@pytest.mark.parametrize("printed, alike", [(False, True), (True, False)])
def test_roll_and_pitch_respond_alike_only_with_the_corrected_gain(printed, alike):
    """The vehicle is symmetric under a quarter turn about z (J_xx = J_yy, a rotor every 90 degrees), so with
    equal roll and pitch gains a 10 degree roll step and a 10 degree pitch step have the same error history;
    the printed k_wx,d = 8.0 would make roll alone ten times more damped (slower by degrees)."""
    params = {"RATE_KD_X": 8.0} if printed else {}
    step = math.radians(10.0)
    roll, pitch = step_error_deg((step, 0.0, 0.0), params), step_error_deg((0.0, step, 0.0), params)
    assert roll[0] == pytest.approx(10.0) and pitch[-1] < 0.05
    difference = np.abs(roll - pitch).max()
    assert (difference < 1e-6) if alike else (difference > 1.0)
