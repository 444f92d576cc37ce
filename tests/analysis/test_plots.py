"""Figures are written as valid PNGs, skipped for missing channels, and never left open."""

from __future__ import annotations

import numpy as np
import pytest

from tiltsitl.analysis import plots, results
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base import math3d

pytestmark = pytest.mark.slow(30)  # about 30 s on an idle machine: started early in a parallel run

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


def drawn_lines(monkeypatch) -> dict[str, list]:
    """Record, per figure file name, the (label, ydata) of every line of its first panel as it is saved."""
    drawn: dict[str, list] = {}
    save = plots._save

    def recording(fig, path):
        drawn[path.name] = [(line.get_label(), np.asarray(line.get_ydata(), dtype=float)) for line in fig.axes[0].lines]
        return save(fig, path)

    monkeypatch.setattr(plots, "_save", recording)
    return drawn


def test_the_true_disturbance_curve_is_the_total_one(tmp_path, monkeypatch):
    f = full_flight()
    rng = np.random.default_rng(9)
    f.total_dist_force_ned_n = rng.normal(size=(N, 3))
    f.total_dist_moment_frd_nm = rng.normal(size=(N, 3))
    drawn = drawn_lines(monkeypatch)
    paths = plots.plot_run(f, tmp_path, "total")
    for name, column in (("disturbance_force.png", f.total_dist_force_ned_n),
                         ("disturbance_moment.png", f.total_dist_moment_frd_nm)):
        assert tmp_path / name in paths
        assert_png(tmp_path / name)
        lines = dict(drawn[name])
        assert list(lines) == ["ESO estimate", "true total"]
        np.testing.assert_array_equal(lines["true total"], column[:, 0])   # the core's total, not DIST_F/DIST_M
    # a flight without the total: the external disturbance, labelled as what it is
    f.total_dist_force_ned_n = f.total_dist_moment_frd_nm = None
    plots.plot_run(f, tmp_path / "old", "old")
    lines = dict(drawn["disturbance_moment.png"])
    assert list(lines) == ["ESO estimate", "true external only"]
    np.testing.assert_array_equal(lines["true external only"], f.dist_moment_frd_nm[:, 0])


def test_analyse_draws_the_total_and_labels_a_rebuilt_one(tmp_path, monkeypatch):
    """results.analyse passes the certificate's total disturbance to the figures: the core's columns when
    the flight has them, else the reconstruction, labelled as rebuilt."""
    f = full_flight()
    f.total_dist_force_ned_n = np.random.default_rng(4).normal(size=(N, 3))
    f.total_dist_moment_frd_nm = np.random.default_rng(5).normal(size=(N, 3))
    drawn = drawn_lines(monkeypatch)
    a = results.analyse(tmp_path / "new.tlog", tmp_path / "new", flight=f)
    assert a.metrics["total_disturbance_source"] == "kernel"
    np.testing.assert_array_equal(dict(drawn["disturbance_force.png"])["true total"], f.total_dist_force_ned_n[:, 0])
    f.total_dist_force_ned_n = f.total_dist_moment_frd_nm = None
    a = results.analyse(tmp_path / "old.tlog", tmp_path / "old", flight=f)
    assert a.metrics["total_disturbance_source"] == "reconstructed"
    rebuilt = dict(drawn["disturbance_force.png"])["true total (rebuilt from the log)"]
    np.testing.assert_allclose(rebuilt, f.dist_force_ned_n[:, 0], rtol=1e-12, atol=1e-15)  # nominal mass: external
