"""Figures are written as valid PNGs, skipped for missing channels, and never left open."""

from __future__ import annotations

import numpy as np
import pytest

from tiltsitl.analysis import plots
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base import math3d

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 5_000
N = 200


def full_flight(seed: int = 0) -> FlightData:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, N)
    vec = lambda: np.cumsum(rng.normal(size=(N, 3)), axis=0) * 0.01  # noqa: E731
    quat = np.array([math3d.quat_from_euler(0.1 * np.sin(x), 0.05 * x, 3.0 * x) for x in t])  # yaw wraps
    quat_sp = np.tile(math3d.quat_from_euler(0.1, 0.2, 0.3), (N, 1))
    quat_sp[:20] = np.nan  # rate mode for a while
    return FlightData(time_s=t, pos_ned_m=vec(), quat=quat, pos_sp_ned_m=np.tile([0.0, 0.0, -3.0], (N, 1)),
                      quat_sp=quat_sp, motor_rad_s=400 + vec(), tilt_rad=np.radians(10) * np.ones((N, 4)),
                      eso_force_ned_n=vec(), dist_force_ned_n=vec(), eso_moment_frd_nm=vec(),
                      dist_moment_frd_nm=vec(), cmd_force_ned_n=vec(), cmd_moment_frd_nm=vec(),
                      lost_force_frd_n=np.where(t[:, None] < 1.0, 1.0, 0.0) * np.ones((N, 3)),
                      lost_moment_frd_nm=np.zeros((N, 3)))


def assert_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path
    assert len(data) > MIN_PNG_BYTES, path


@pytest.fixture(autouse=True)
def no_figures_left_open():
    yield
    assert plots.plt.get_fignums() == []


def test_plot_run_writes_every_figure(tmp_path):
    paths = plots.plot_run(full_flight(), tmp_path / "run", "test run")
    assert [p.name for p in paths] == ["position.png", "attitude.png", "path_xy.png", "attitude_error_euler.png",
                                       "horizontal_error.png", "disturbance_force.png",
                                       "disturbance_moment.png", "control_inputs.png", "actuators.png"]
    for p in paths:
        assert p.parent == tmp_path / "run"
        assert_png(p)


def test_plot_run_skips_missing_channels(tmp_path):
    f = full_flight()
    bare = FlightData(time_s=f.time_s, pos_ned_m=f.pos_ned_m, quat=f.quat)
    paths = plots.plot_run(bare, tmp_path, "foreign")
    assert [p.name for p in paths] == ["position.png", "attitude.png"]
    for p in paths:
        assert_png(p)


def test_plot_overlay(tmp_path):
    flights = {"k = 0.5": full_flight(1), "k = 1": full_flight(2), "k = 2": full_flight(3)}
    paths = plots.plot_overlay(flights, tmp_path, "gain sweep", channels=plots.OVERLAY_CHANNELS)
    assert [p.name for p in paths] == [f"overlay_{c}.png" for c in plots.OVERLAY_CHANNELS]
    for p in paths:
        assert_png(p)
    assert plots.plot_overlay(flights, tmp_path, "z", reference="k = 2", channels=("z",))[0].exists()
    assert plots.plot_overlay(flights, tmp_path, "z", reference=None, channels=("z",))[0].exists()


def test_overlay_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="reference 'PID'"):
        plots.plot_overlay({"ESO": full_flight()}, tmp_path, "c", reference="PID")
    with pytest.raises(ValueError, match="unknown overlay channels"):
        plots.plot_overlay({"ESO": full_flight()}, tmp_path, "c", channels=("speed",))
    with pytest.raises(ValueError, match="at least one"):
        plots.plot_overlay({}, tmp_path, "c")


def test_figure_closed_when_saving_fails(tmp_path):
    (tmp_path / "position.png").mkdir()  # savefig cannot write over a directory
    with pytest.raises(OSError):
        plots.plot_run(full_flight(), tmp_path, "x")


def test_euler_and_horizontal_errors_of_known_offsets():
    n = 5
    q_d = np.tile(math3d.quat_from_euler(0.2, -0.1, 1.0), (n, 1))
    # the vehicle sits at q_d o r^-1 with r = a roll of 0.05 rad: q^-1 o q_d = r
    r = np.array([np.cos(0.025), np.sin(0.025), 0.0, 0.0])
    q = np.array([math3d.qmul(qd, math3d.qconj(r)) for qd in q_d])
    pos = np.zeros((n, 3))
    pos_sp = np.tile([3.0, -4.0, 7.0], (n, 1))
    f = FlightData(time_s=np.arange(n, dtype=float), pos_ned_m=pos, quat=-q, pos_sp_ned_m=pos_sp, quat_sp=q_d)
    np.testing.assert_allclose(plots.euler_error_deg(f), np.tile([np.degrees(0.05), 0.0, 0.0], (n, 1)), atol=1e-12)
    np.testing.assert_allclose(plots.horizontal_error_m(f), 5.0, rtol=1e-15)
