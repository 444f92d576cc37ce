"""Column layouts: one name per column, the same in Python and in compiled code, and the runtime columns
(armed, disturbance clock) declared with the parameter row rather than appended by hand."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base.layout import CTRL, OUT, SETPOINT, STATE, layout
from tiltsitl.base.params import AIRFRAME_COLUMNS, CONTROLLER_COLUMNS, PARAMS, ROW, RUNTIME_COLUMNS

LAYOUTS = (STATE, CTRL, SETPOINT, OUT, ROW)


@pytest.mark.parametrize("lay", LAYOUTS, ids=lambda lay: type(lay).__name__)
def test_fields_tile_the_row_without_gaps(lay):
    covered = np.zeros(lay.size, dtype=int)
    for name in lay.names():
        covered[lay[name]] += 1
        assert getattr(lay, name) == lay[name].start
    assert np.all(covered == 1)


def test_a_hand_built_layout():
    lay = layout("DEMO", ("a", 3), ("b", 1), ("c", 4))
    assert (lay.a, lay.b, lay.c, lay.size) == (0, 3, 4, 8)
    assert lay["c"] == slice(4, 8)
    assert lay.names() == ["a", "b", "c"]
    assert lay[1] == 3  # still a tuple of first columns


def test_a_field_may_not_shadow_the_layouts_own_names():
    with pytest.raises(ValueError, match="size"):
        layout("BAD", ("pos", 3), ("size", 1))


@nb.njit(cache=False)
def _compiled_columns():
    return OUT.quat, OUT.on_ground, ROW.armed, ROW.dist_t0_s, STATE.tilt_rad


def test_compiled_code_reads_the_same_columns():
    assert _compiled_columns() == (OUT["quat"].start, OUT["on_ground"].start, ROW["armed"].start,
                                   ROW["dist_t0_s"].start, STATE["tilt_rad"].start)


def test_parameter_row_order_airframe_parameters_runtime_user_controller():
    names = ROW.names()
    builtin = [p for p in PARAMS if p.in_row and p.slot < 0]   # a loaded user controller's have slots
    n_air, n_par = len(AIRFRAME_COLUMNS), len(builtin)
    assert names[:n_air] == [n for n, _ in AIRFRAME_COLUMNS]
    assert names[n_air:n_air + n_par] == [p.name for p in builtin]
    assert names[n_air + n_par:] == [n for n, _ in RUNTIME_COLUMNS] + [n for n, _ in CONTROLLER_COLUMNS]
    assert names[n_air + n_par:n_air + n_par + 3] == ["armed", "dist_t0_s", "noise_index"]


def test_a_new_vehicle_is_armed_on_the_disturbance_clock_of_time_zero():
    row = core.parameter_row(airframe.load(), {"SIM_DIST_SCALE": 2.0})
    assert row.shape == (ROW.size,)
    assert row[ROW.armed] == 1.0 and row[ROW.dist_t0_s] == 0.0 and row[ROW.noise_index] == 0.0
    fleet = core.Fleet.create(airframe.load(), n=3)         # each vehicle its own noise: numbered in its fleet
    assert list(fleet.row[:, ROW.noise_index]) == [0.0, 1.0, 2.0]
    assert row[ROW.SIM_DIST_SCALE] == 2.0
