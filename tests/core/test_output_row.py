"""An output row is one instant: the motor speeds and tilts it shows are the ones that make its wrench.

Row k's commanded wrench minus its lost wrench is what the rotors apply over step k; the rotor
frames (eqs. 6, 10, 11) turn the row's own motor speeds and tilts into that wrench. A log that showed
the actuators one control step late would miss by a whole step's change of the commands.
"""

from __future__ import annotations

import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import DIST_PAPER
from tiltsitl.plant import dynamics

AF = airframe.load()


@pytest.mark.parametrize("params", [{"SIM_DIST_TYPE": DIST_PAPER}, {"SIM_MOT_FAIL": 2, "SIM_DIST_TYPE": DIST_PAPER}])
def test_the_row_shows_the_actuators_of_its_own_wrench(params):
    fleet = core.Fleet.create(AF, params)
    sp = core.hold_setpoint((0.0, 0.0, -3.0), m3.quat_from_euler(*np.radians([10.0, 15.0, 20.0])))
    log = fleet.advance(0.5, sp, log_hz=1000.0)[0]
    row = fleet.row[0]
    worst, change = 0.0, 0.0
    for k in range(1, log.shape[0]):
        r = log[k]
        F_d_frd = m3.rotate_inv(r[OUT["quat"]], r[OUT["cmd_force_ned_n"]])
        applied = np.r_[np.array(F_d_frd) - r[OUT["lost_force_frd_n"]], r[OUT["cmd_moment_frd_nm"]] - r[OUT["lost_moment_frd_nm"]]]
        F, M = dynamics.rotor_wrench(row, r[OUT["motor_rad_s"]], r[OUT["tilt_rad"]])
        worst = max(worst, np.abs(np.r_[F, M] - applied).max())
        F0, M0 = dynamics.rotor_wrench(row, log[k - 1][OUT["motor_rad_s"]], log[k - 1][OUT["tilt_rad"]])
        change = max(change, np.abs(np.r_[F0, M0] - applied).max())
    assert worst < 1e-9
    assert change > 1e-3  # the commands move from step to step: a row one step late would be caught
