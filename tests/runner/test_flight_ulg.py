"""``tiltsitl simulate`` writes ``flight.ulg`` beside ``flight.tlog``: the same flight, read back as the
full-precision flight the metrics came from, within float32."""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import numpy as np

from tiltsitl import runner
from tiltsitl.analysis import flightlog
from tiltsitl.reference import mission

CASE_C = Path(__file__).resolve().parents[2] / "mission" / "case_c.toml"


def test_simulate_writes_a_ulog_of_the_same_flight(tmp_path):
    m = mission.load(CASE_C)
    run = dataclasses.replace(m.runs[0], duration_s=1.0,
                              evaluation=dataclasses.replace(m.runs[0].evaluation, window_s=(0.0, None)))
    result, = runner.execute(dataclasses.replace(m, runs=[run]), tmp_path, plots=False, progress=io.StringIO())
    assert (tmp_path / "flight.tlog").is_file() and flightlog.log_problems(tmp_path / "flight.ulg") == []
    logged = flightlog.read_log(tmp_path / "flight.ulg")
    exact = result.flight   # the float64 rows' flight (mission time = vehicle time here: start 0)
    assert len(logged) == len(exact) == 50   # 1 s at 50 Hz
    for name in ("time_s", "pos_ned_m", "quat", "omega_frd_rad_s", "motor_rad_s", "tilt_rad", "eso_force_ned_n",
                 "lost_moment_frd_nm", "total_dist_force_ned_n"):
        np.testing.assert_allclose(getattr(logged, name), getattr(exact, name), rtol=1e-6, atol=1e-5, err_msg=name)
