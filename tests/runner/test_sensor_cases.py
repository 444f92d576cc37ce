"""Case c's hover on sensors (mission/sweep_eso_noise.toml, shortened to 6 s with the errors over 2-6 s), what
the physics gives (the numbers of 20 s runs are in docs/cases.md):

- GNSS-class noise and delay raise ESO-PD's position error several times over the true state's, while
  motion-capture noise is lost under case c's disturbances (within a quarter of the true state's error);
- the observers' bandwidth: over ESO_BW_SCALE 0.25 -> 1 -> 4 the attitude error keeps falling on both sensor
  sets; the disturbance, not the noise, sets the best beta, which lies near the forward-Euler observer's
  stability limit (docs/cases.md), not inside Table 1's range. The brief's expectation of an interior
  optimum for GNSS is not what this plant and these sensors give for attitude, and GNSS position error is
  flat in beta (set by the estimate's noise), so neither is asserted."""

from __future__ import annotations

import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT

AF = airframe.load()
Q_D = m3.quat_from_euler(*np.radians([10.0, 15.0, 20.0]))
TARGET = (0.0, 0.0, -3.0)
CALIBRATED = {"SIM_DIST_TYPE": 1, "SIM_GYR_BIAS": 0.0, "SIM_ACC_BIAS": 0.0}
CASES = [(0, 1.0), (1, 1.0), (2, 1.0), (1, 0.25), (1, 4.0), (2, 0.25), (2, 4.0)]


@pytest.fixture(scope="module")
def errors():
    """{(preset, s): (position RMS m, attitude RMS deg)} over 2-6 s, one batch."""
    rows = [{**CALIBRATED, "SIM_SENS_PRESET": p, "ESO_BW_SCALE": s} for p, s in CASES]
    fleet = core.Fleet.create(AF, rows, pos_ned_m=TARGET, quat=Q_D)
    log = fleet.advance(6.0, core.hold_setpoint(TARGET, Q_D), log_hz=200.0)[:, 400:]
    pos = np.sqrt((np.sum((log[..., OUT["pos_ned_m"]] - TARGET) ** 2, axis=-1)).mean(axis=1))
    q_e = np.array([[m3.qmul(m3.qconj(tuple(Q_D)), tuple(q)) for q in qs] for qs in log[..., OUT["quat"]]])
    att = np.degrees(2.0 * np.arctan2(np.linalg.norm(q_e[..., 1:], axis=-1), np.abs(q_e[..., 0])))
    att = np.sqrt((att**2).mean(axis=1))
    assert np.all(np.isfinite(pos)) and np.all(pos < 0.05)   # every vehicle held the hover
    return {case: (pos[i], att[i]) for i, case in enumerate(CASES)}


def test_eso_pd_position_error_grows_with_gnss_noise_not_with_mocap(errors):
    truth, mocap, gnss = errors[(0, 1.0)][0], errors[(1, 1.0)][0], errors[(2, 1.0)][0]
    assert gnss > 3.0 * truth
    assert abs(mocap / truth - 1.0) < 0.25


@pytest.mark.parametrize("preset", [1, 2])
def test_attitude_error_keeps_falling_with_the_observer_bandwidth(errors, preset):
    low, table1, high = (errors[(preset, s)][1] for s in (0.25, 1.0, 4.0))
    assert low > 2.0 * table1 > 2.0 * high
