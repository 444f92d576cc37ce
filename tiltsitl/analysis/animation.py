"""The vehicle itself moving: an animated GIF of body, arms, rotors at their tilt and thrust vectors.

``vehicle_frame`` is pure geometry (one sample of a flight -> line segments in the world); ``animate``
draws the frames with matplotlib's 3-D axes and writes them with its PillowWriter. The camera follows
the vehicle (a box of ``VIEW_HALF_M`` around it) with the path so far and the position target drawn
in; axes are east, north, up so that up is up on the page (the data stay NED, converted only here).

Cheap on purpose: at most ``MAX_FRAMES`` frames of ``FIG_SIZE_IN`` at ``DPI`` (a long flight is shown
faster than real time, the title says how much), a few seconds to write and well under a few MB.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # noqa: E402  (files only; never opens a window)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402

from tiltsitl.allocation.effectiveness import VERTICAL_DIRECTION, lateral_directions  # noqa: E402
from tiltsitl.analysis.flightlog import FlightData  # noqa: E402
from tiltsitl.base.airframe import Airframe  # noqa: E402
from tiltsitl.base.math3d import rotation_matrix  # noqa: E402

FPS = 10                  # frames per second of the GIF
MAX_FRAMES = 48           # longer flights play faster than real time
FIG_SIZE_IN = 4.0
DPI = 72
VIEW_HALF_M = 0.8         # half the edge of the box that follows the vehicle
ROTOR_RADIUS_M = 0.12     # drawn propeller disc (the paper gives none; only for the picture)
THRUST_ARROW_M = 0.3      # arrow length of one rotor at hover thrust (m g / 4)
DISC_POINTS = 16
TRAIL_STYLE = {"color": "tab:blue", "linewidth": 1.0, "alpha": 0.6}
TARGET_STYLE = {"color": "k", "marker": "x", "linestyle": "none"}
_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])   # NED -> (east, north, up)


def thrust_directions_frd(tilt_rad: np.ndarray) -> np.ndarray:
    """(4, 3) unit thrust direction of each rotor in the body: cos(alpha) up plus sin(alpha) along its
    lateral direction (eqs. 30-31; the directions of the allocation matrix (33))."""
    tilt = np.asarray(tilt_rad, dtype=float)[:, None]
    return np.cos(tilt) * VERTICAL_DIRECTION + np.sin(tilt) * lateral_directions()


def vehicle_frame(af: Airframe, pos_ned_m, quat, tilt_rad, motor_rad_s) -> dict[str, np.ndarray]:
    """One sample as world NED geometry: ``arms`` (4, 2, 3) centre to hub, ``discs`` (4, DISC_POINTS+1, 3)
    the propeller circles in their tilted planes, ``thrust`` (4, 2, 3) hub to arrow tip (length
    THRUST_ARROW_M at hover thrust)."""
    R, p = rotation_matrix(quat), np.asarray(pos_ned_m, dtype=float)
    hubs = af.rotor_positions_frd_m()
    axis = thrust_directions_frd(tilt_rad)
    radial = hubs / np.linalg.norm(hubs, axis=1, keepdims=True)          # in every rotor's plane
    other = np.cross(axis, radial)
    phi = np.linspace(0.0, 2.0 * np.pi, DISC_POINTS + 1)[None, :, None]
    discs = hubs[:, None, :] + ROTOR_RADIUS_M * (np.cos(phi) * radial[:, None, :] + np.sin(phi) * other[:, None, :])
    hover = af.mass_kg * af.gravity_m_s2 / 4.0
    length = THRUST_ARROW_M * af.kf_n_s2 * np.asarray(motor_rad_s, dtype=float) ** 2 / hover
    tips = hubs + length[:, None] * axis
    world = lambda body: body @ R.T + p  # noqa: E731
    centre = np.zeros((4, 3))
    return {"arms": world(np.stack([centre, hubs], axis=1)), "discs": world(discs),
            "thrust": world(np.stack([hubs, tips], axis=1))}


def frame_indices(time_s: np.ndarray, fps: float = FPS, max_frames: int = MAX_FRAMES) -> tuple[np.ndarray, float]:
    """Sample indices to draw and the speed-up over real time (>= 1): one frame per 1/fps s of flight,
    spread over at most max_frames."""
    span = float(time_s[-1] - time_s[0])
    frames = int(min(max_frames, max(1, round(span * fps) + 1)))
    speed = max(1.0, span * fps / max(frames - 1, 1))
    wanted = np.linspace(time_s[0], time_s[-1], frames)
    return np.minimum(np.searchsorted(time_s, wanted), len(time_s) - 1), speed


def _enu(points: np.ndarray) -> np.ndarray:
    return points @ _ENU.T


def animate(flight: FlightData, af: Airframe, path: str | Path, title: str = "", fps: float = FPS,
            max_frames: int = MAX_FRAMES) -> Path:
    """Write the flight as an animated GIF to ``path``; needs the motor and tilt channels."""
    if flight.motor_rad_s is None or flight.tilt_rad is None:
        raise ValueError("the animation needs motor speeds and tilt angles (ACTUATOR_OUTPUT_STATUS)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    idx, speed = frame_indices(flight.time_s, fps, max_frames)
    ok = np.isfinite(flight.pos_ned_m).all(axis=1) & np.isfinite(flight.quat).all(axis=1)
    idx = idx[ok[idx]]
    if not len(idx):
        raise ValueError("the flight has no sample with a position and an attitude to draw")
    trail = _enu(flight.pos_ned_m)
    target = None if flight.pos_sp_ned_m is None else _enu(flight.pos_sp_ned_m)

    fig = plt.figure(figsize=(FIG_SIZE_IN, FIG_SIZE_IN))
    ax = fig.add_subplot(projection="3d")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("up (m)")
    ax.set_box_aspect((1, 1, 1))
    ax.locator_params(nbins=3)   # fewer ticks: most of a frame's drawing time is the axes
    ax.tick_params(labelsize="small")
    arms = [ax.plot([], [], [], color="k", linewidth=2)[0] for _ in range(4)]
    discs = [ax.plot([], [], [], color="tab:gray", linewidth=1)[0] for _ in range(4)]
    thrust = [ax.plot([], [], [], color="tab:red", linewidth=1.5)[0] for _ in range(4)]
    trail_line = ax.plot([], [], [], **TRAIL_STYLE)[0]
    target_mark = ax.plot([], [], [], **TARGET_STYLE)[0]
    heading = f"{title}: " if title else ""
    label = fig.suptitle("")

    def draw(k: int):
        i = idx[k]
        g = vehicle_frame(af, flight.pos_ned_m[i], flight.quat[i], np.nan_to_num(flight.tilt_rad[i]),
                          np.nan_to_num(flight.motor_rad_s[i]))
        for lines, segments in ((arms, g["arms"]), (discs, g["discs"]), (thrust, g["thrust"])):
            for line, seg in zip(lines, segments):
                e = _enu(seg)
                line.set_data_3d(e[:, 0], e[:, 1], e[:, 2])
        trail_line.set_data_3d(trail[: i + 1, 0], trail[: i + 1, 1], trail[: i + 1, 2])
        if target is not None and np.isfinite(target[i]).all():
            target_mark.set_data_3d(target[i, :1], target[i, 1:2], target[i, 2:])
        c = trail[i]
        ax.set_xlim(c[0] - VIEW_HALF_M, c[0] + VIEW_HALF_M)
        ax.set_ylim(c[1] - VIEW_HALF_M, c[1] + VIEW_HALF_M)
        ax.set_zlim(c[2] - VIEW_HALF_M, c[2] + VIEW_HALF_M)
        label.set_text(f"{heading}t = {flight.time_s[i]:.1f} s" + (f" (x{speed:.1f})" if speed > 1.0 else ""))
        return [*arms, *discs, *thrust, trail_line, target_mark, label]

    try:
        FuncAnimation(fig, draw, frames=len(idx), blit=False).save(path, writer=PillowWriter(fps=fps), dpi=DPI)
    finally:
        plt.close(fig)
    return path
