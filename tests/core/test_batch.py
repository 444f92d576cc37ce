"""A batch of different vehicles steps exactly as the same vehicles one at a time.

The core advances N vehicles in one compiled call (threads over vehicles for large N); a sweep
is only trustworthy if vehicle i of a batch is the vehicle i of a single run. The cases differ in
every way a row can: inertia and mass scale, disturbance profile, controller type, control rate
and physics sub-steps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base.layout import OUT, SETPOINT, STATE
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.base.params import CTL_PID, DIST_GUST, DIST_PAPER, ROW
from tiltsitl.core import Fleet

TOLERANCE = 1e-9
DURATION_S = 0.6
LOG_HZ = 50.0
SP_DT_S = 0.1

CASES = [
    {},
    {"SIM_J_SCALE": 0.5},
    {"SIM_J_SCALE": 1.5, "SIM_DIST_TYPE": DIST_PAPER},
    {"CTL_TYPE": CTL_PID, "SIM_DIST_TYPE": DIST_PAPER},
    {"CTL_RATE_HZ": 500.0},
    {"CTL_RATE_HZ": 250.0, "SIM_PHYS_MULT": 4, "SIM_MASS_SCALE": 1.3},
    {"SIM_DIST_TYPE": DIST_GUST, "SIM_GUST_AMP": 8.0, "SIM_GUST_PER": 0.4, "SIM_GUST_LEN": 0.2},
    {"ESO_F_B1": 150.0, "ESO_F_B2": 7500.0, "SIM_MOT_TC": 0.02},
    {"CTL_TYPE": CTL_PID, "SIM_J_SCALE": 3.0, "CTL_RATE_HZ": 2000.0},
]
assert len(CASES) >= core.PARALLEL_MIN_VEHICLES, "the batch must be large enough to take the parallel driver"


def _setpoints() -> np.ndarray:
    """A table that changes every SP_DT_S: climb to 3 m, then roll/pitch/yaw steps and a move north."""
    rows = []
    for j in range(int(DURATION_S / SP_DT_S)):
        s = np.zeros(SETPOINT.size)
        s[SETPOINT["pos_ned_m"]] = (0.2 * max(j - 2, 0), 0.0, -3.0)
        euler_deg = (10.0, 15.0, 20.0) if j >= 2 else (0.0, 0.0, 0.0)
        s[SETPOINT["quat"]] = quat_from_euler(*np.radians(euler_deg))
        rows.append(s)
    return np.array(rows)


def _run(params: list[dict], pieces: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state x, controller c, log) after DURATION_S, advanced in ``pieces`` equal calls."""
    fleet = Fleet.create(airframe.load(), params)
    logs = [fleet.advance(DURATION_S / pieces, _setpoints(), sp_t0=0.0, sp_dt=SP_DT_S, log_hz=LOG_HZ)
            for _ in range(pieces)]
    return fleet.x.copy(), fleet.c.copy(), np.concatenate(logs, axis=1)


def _singles() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    runs = [_run([case]) for case in CASES]
    return tuple(np.concatenate([r[i] for r in runs]) for i in range(3))


def _assert_close(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape
    assert np.isfinite(a).sum() == np.isfinite(b).sum()
    np.testing.assert_allclose(a, b, rtol=TOLERANCE, atol=TOLERANCE, equal_nan=True)


@pytest.fixture(scope="module")
def singles():
    return _singles()


def test_cases_really_differ(singles):
    """Guard against a vacuous comparison: no two cases end in the same state."""
    x = singles[0]
    for i in range(len(CASES)):
        for j in range(i):
            assert np.max(np.abs(x[i] - x[j])) > 1e-6, (CASES[i], CASES[j])


def test_vehicles_fly(singles):
    """Every case climbed towards 3 m: the comparison is between flights, not between vehicles at rest."""
    z = singles[0][:, STATE["pos_ned_m"]][:, 2]
    assert np.all(z < -1.0)


def test_batch_equals_single_runs(singles):
    batch = _run(CASES)
    for got, want in zip(batch, singles):
        _assert_close(got, want)


def test_log_rows_at_their_times(singles):
    """50 Hz logs of vehicles at 250 Hz .. 2 kHz all sample the same instants."""
    t = singles[2][:, :, OUT.time_s]
    expected = np.arange(round(DURATION_S * LOG_HZ)) / LOG_HZ
    np.testing.assert_allclose(t, np.broadcast_to(expected, t.shape), atol=1e-12)


def test_parallel_and_serial_drivers_agree(monkeypatch):
    monkeypatch.setattr(core, "PARALLEL_MIN_VEHICLES", 1)
    parallel = _run(CASES)
    monkeypatch.setattr(core, "PARALLEL_MIN_VEHICLES", math.inf)
    serial = _run(CASES)
    for a, b in zip(parallel, serial):
        _assert_close(a, b)


def test_advancing_in_pieces_equals_one_call(singles):
    """What a sweep's progress bar relies on: three calls of 0.2 s are one call of 0.6 s."""
    pieces = _run(CASES, pieces=3)
    for got, want in zip(pieces, singles):
        _assert_close(got, want)


@pytest.mark.parametrize("duration_s", [0.3, 3.0])   # serial, and beyond PARALLEL_MIN_VEHICLE_STEPS parallel
def test_advance_each_flies_every_vehicle_on_its_own_setpoint_as_alone(duration_s):
    """N vehicles with N setpoints in one call end exactly where each would alone (a swarm's step)."""
    af = airframe.load()
    targets = [(0.5 * k, -0.3 * k, -1.0 - 0.2 * k) for k in range(9)]
    sps = np.stack([core.hold_setpoint(p) for p in targets])
    fleet = core.Fleet.create(af, n=len(targets))
    fleet.row[:, ROW.armed] = 1.0
    assert (9 * duration_s * 1000 >= core.PARALLEL_MIN_VEHICLE_STEPS) == (duration_s > 1)
    fleet.advance_each(duration_s, sps)
    for k in (0, 4, 8):
        alone = core.Fleet.create(af)
        alone.row[0, ROW.armed] = 1.0
        alone.advance(duration_s, sps[k])
        np.testing.assert_array_equal(fleet.x[k], alone.x[0])
        np.testing.assert_array_equal(fleet.out[k], alone.out[0])
    assert fleet.t == pytest.approx(duration_s)
    assert not np.allclose(fleet.x[0], fleet.x[8])          # they did fly to different targets
    with pytest.raises(ValueError, match="setpoints need shape"):
        fleet.advance_each(0.1, sps[:3])
