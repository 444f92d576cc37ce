"""The total disturbance the observers estimate leaves the vehicle as the DEBUG_VECTs TDIST_F and TDIST_M:
what the SITL's own telemetry path (Autopilot and Channel, in process) sends is the core's OUT row at the
message's time stamp, to float32 precision, and it is not the external disturbance alone."""

from __future__ import annotations

import numpy as np
from sitl_support import offboard_hover

from tiltsitl.base.layout import OUT
from tiltsitl.base.params import DIST_PAPER

MAX_STEPS = 100   # 2 control steps each: 200 ms of vehicle time, ten periods of the 50 Hz stream


def _vectors_of_this_step(bench) -> dict[str, object]:
    """Step until the DEBUG_VECTs of one instant arrive; name -> message (a deadline in steps)."""
    for _ in range(MAX_STEPS):
        bench.step()
        got = {m.name: m for m in bench.read() if m.get_type() == "DEBUG_VECT"}
        if got:
            return got
    raise AssertionError(f"no DEBUG_VECT in {MAX_STEPS} steps")


def test_the_sitl_sends_the_rows_total_disturbance_as_tdist_vectors():
    # a wrong mass and inertia and a tilted, turning body: the total differs from the external disturbance
    b = offboard_hover(1.0, SIM_DIST_TYPE=DIST_PAPER, SIM_MASS_SCALE=1.3, SIM_J_SCALE=1.5)
    b.read()   # what the hover sent before now
    compared = 0
    for _ in range(5):
        vectors = _vectors_of_this_step(b)
        row = b.fleet.out[0]
        for name, column in (("TDIST_F", "total_dist_force_ned_n"), ("TDIST_M", "total_dist_moment_frd_nm")):
            m = vectors[name]
            assert m.time_usec == round(row[OUT.time_s] * 1e6)   # the row the message was built from
            sent = np.array([m.x, m.y, m.z])
            np.testing.assert_array_equal(sent, row[OUT[column]].astype(np.float32).astype(float), err_msg=name)
            compared += 1
        external = np.array([vectors["DIST_F"].x, vectors["DIST_F"].y, vectors["DIST_F"].z])
        assert np.abs(np.array([vectors["TDIST_F"].x, vectors["TDIST_F"].y, vectors["TDIST_F"].z])
                      - external).max() > 1.0   # 1.3 x the mass: about 0.3 m g more than the external force
    assert compared == 10
