"""The vehicle animation: its geometry against hand-placed rotors, its frame schedule, a real GIF."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from tiltsitl.analysis import animation
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base import math3d

AF = airframe_mod.load()
HOVER = AF.hover_motor_rad_s
S = math.sqrt(0.5)


def test_level_hover_geometry():
    p = np.array([1.0, 2.0, -3.0])
    g = animation.vehicle_frame(AF, p, (1.0, 0.0, 0.0, 0.0), np.zeros(4), np.full(4, HOVER))
    hubs = AF.arm_m * np.array([[S, S, 0], [-S, S, 0], [-S, -S, 0], [S, -S, 0]])   # 45, 135, 225, 315 deg
    np.testing.assert_allclose(g["arms"][:, 0], np.tile(p, (4, 1)), atol=1e-15)
    np.testing.assert_allclose(g["arms"][:, 1], hubs + p, atol=1e-15)
    # hover thrust points up (-z in NED) with the arrow length of hover
    np.testing.assert_allclose(g["thrust"][:, 1] - g["thrust"][:, 0],
                               np.tile([0.0, 0.0, -animation.THRUST_ARROW_M], (4, 1)), atol=1e-12)
    # the discs lie in the horizontal plane at the rotor radius around each hub
    d = g["discs"] - (hubs + p)[:, None, :]
    np.testing.assert_allclose(d[..., 2], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), animation.ROTOR_RADIUS_M, rtol=1e-12)


def test_tilted_rotor_and_rotated_body():
    # rotor 1 (front right) tilted +90 deg pushes along [-sin 45, cos 45, 0]; the body yawed 90 deg
    # turns that (north-west in the body) to the world's [-cos 45, -sin 45, 0] ... written out:
    tilt = np.array([math.pi / 2, 0.0, 0.0, 0.0])
    q = math3d.quat_from_euler(0.0, 0.0, math.pi / 2)
    g = animation.vehicle_frame(AF, np.zeros(3), q, tilt, np.full(4, 2 * HOVER))
    arrow = g["thrust"][0, 1] - g["thrust"][0, 0]
    yaw90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(arrow, 4 * animation.THRUST_ARROW_M * yaw90 @ np.array([-S, S, 0.0]), atol=1e-12)
    # the tilted disc stands upright: perpendicular to its thrust
    d = g["discs"][0] - g["thrust"][0, 0]
    np.testing.assert_allclose(d @ arrow, 0.0, atol=1e-12)


@pytest.mark.parametrize("span_s, frames, speed", [(2.0, 21, 1.0), (45.0, animation.MAX_FRAMES, 450 / (animation.MAX_FRAMES - 1))])
def test_frame_schedule(span_s, frames, speed):
    t = np.arange(0.0, span_s + 1e-9, 0.02)
    idx, sp = animation.frame_indices(t)
    assert len(idx) == frames and idx[0] == 0 and idx[-1] == len(t) - 1
    assert sp == pytest.approx(speed)


def test_animate_writes_a_gif(tmp_path):
    n = 50
    t = np.linspace(0.0, 1.0, n)
    pos = np.zeros((n, 3))
    pos[:, 2] = -3.0 * t
    quat = np.array([math3d.quat_from_euler(0.3 * s, 0.0, s) for s in t])
    f = FlightData(time_s=t, pos_ned_m=pos, quat=quat, pos_sp_ned_m=np.tile([0.0, 0.0, -3.0], (n, 1)),
                   motor_rad_s=np.full((n, 4), HOVER), tilt_rad=np.outer(t, [0.5, -0.5, 0.5, -0.5]))
    path = animation.animate(f, AF, tmp_path / "vehicle.gif", "test", max_frames=6)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 6
    assert animation.plt.get_fignums() == []
    with pytest.raises(ValueError, match="motor speeds and tilt angles"):
        animation.animate(FlightData(time_s=t, pos_ned_m=pos, quat=quat), AF, tmp_path / "x.gif")
