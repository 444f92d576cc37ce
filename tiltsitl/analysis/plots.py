"""Figures of a run, after the paper's Figs. 7-19, as PNG files (matplotlib, Agg backend).

``plot_run`` draws one flight: position and attitude against their references, the attitude error,
the x-y path (Fig. 10), the roll, pitch and yaw errors (Fig. 11), the horizontal error (Fig. 13), the
observers' disturbance estimates against the true total disturbances (external + mass and inertia
mismatch + gyroscopic: what the observers estimate), the control inputs F_d and M_d, and the
actuators (motor speeds, tilt angles). ``plot_overlay`` overlays several flights (gain sweeps, ESO-PD
against PID; its "z" channel is the z-only panel of Figs. 7-9). Angles are in degrees on every axis. Figures are closed once written; a
channel the flight lacks (None) leaves its figure out.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # noqa: E402  (files only; never opens a window)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tiltsitl.analysis.flightlog import FlightData  # noqa: E402
from tiltsitl.analysis.metrics import attitude_error  # noqa: E402
from tiltsitl.base.math3d import attitude_error_quat, euler_from_quat  # noqa: E402

DPI = 120
PANEL_SIZE_IN = (8.0, 2.2)     # width, height of one row of panels
AXES_XYZ = ("x (north)", "y (east)", "z (down)")
AXES_BODY = ("x (forward)", "y (right)", "z (down)")
EULER = ("roll", "pitch", "yaw")
REFERENCE_STYLE = {"color": "k", "linestyle": "--", "linewidth": 1.0}


def _figure(rows: int, title: str):
    fig, axes = plt.subplots(rows, 1, sharex=True, figsize=(PANEL_SIZE_IN[0], PANEL_SIZE_IN[1] * rows), squeeze=False)
    fig.suptitle(title)
    return fig, axes[:, 0]


def _save(fig, path: Path) -> Path:
    try:
        fig.axes[-1].set_xlabel("time (s)")
        fig.tight_layout()
        fig.savefig(path, dpi=DPI)
    finally:
        plt.close(fig)
    return path


def _euler_deg(quat: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (deg); yaw unwrapped so that it does not jump at +-180."""
    e = euler_from_quat(quat)
    finite = np.isfinite(e[:, 2])
    e[finite, 2] = np.unwrap(e[finite, 2])
    return np.degrees(e)


def _vector_figure(path: Path, title: str, t: np.ndarray, series: list[tuple[str, np.ndarray, dict]],
                   labels: tuple[str, ...], unit: str) -> Path:
    """One panel per component; series: (legend label, (N, k) values, line style)."""
    fig, axes = _figure(len(labels), title)
    for k, (ax, label) in enumerate(zip(axes, labels)):
        for name, values, style in series:
            ax.plot(t, values[:, k], label=name, **style)
        ax.set_ylabel(f"{label} ({unit})")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    return _save(fig, path)


def _present(*arrays) -> bool:
    return all(a is not None and np.isfinite(a).any() for a in arrays)


# legend of the "true" disturbance curve, by where it came from (certificate.total_disturbance_source)
TRUE_LABELS = {"kernel": "true total", "reconstructed": "true total (rebuilt from the log)",
               None: "true external only"}


def true_disturbance(flight: FlightData) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """The "true" curves of the disturbance figures when the caller gives none: the core's total
    disturbance (what the observers estimate) where the flight has it, else the external disturbance."""
    if _present(flight.total_dist_force_ned_n) or _present(flight.total_dist_moment_frd_nm):
        return flight.total_dist_force_ned_n, flight.total_dist_moment_frd_nm, TRUE_LABELS["kernel"]
    return flight.dist_force_ned_n, flight.dist_moment_frd_nm, TRUE_LABELS[None]


def plot_run(flight: FlightData, out_dir: str | Path, title: str,
             truth: tuple[np.ndarray | None, np.ndarray | None, str] | None = None) -> list[Path]:
    """The figures of one flight into out_dir; returns the PNG paths written. ``truth``: the "true"
    disturbance force (N, world), moment (N m, body) and their legend label against which the observers'
    estimates are drawn (default: ``true_disturbance``)."""
    true_force, true_moment, true_label = truth if truth is not None else true_disturbance(flight)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t, f = flight.time_s, flight
    written = []
    ref = {"label": "reference", **REFERENCE_STYLE}
    pos_series = [("position", f.pos_ned_m, {})]
    if _present(f.pos_sp_ned_m):
        pos_series.append(("reference", f.pos_sp_ned_m, REFERENCE_STYLE))
    written.append(_vector_figure(out / "position.png", f"{title}: position", t, pos_series, AXES_XYZ, "m"))
    written.append(_attitude_figure(out / "attitude.png", f"{title}: attitude", flight, ref))
    if _present(f.pos_sp_ned_m):
        written.append(_path_figure(out / "path_xy.png", f"{title}: x-y path (Fig. 10)", flight))
    if _present(f.quat_sp):
        written.append(_vector_figure(out / "attitude_error_euler.png", f"{title}: roll, pitch, yaw errors (Fig. 11)",
                                      t, [("error", euler_error_deg(flight), {"color": "tab:red"})], EULER, "deg"))
    if _present(f.pos_sp_ned_m):
        written.append(_horizontal_figure(out / "horizontal_error.png", f"{title}: horizontal error (Fig. 13)", flight))
    for name, est, true, labels, unit in (
        ("disturbance_force", f.eso_force_ned_n, true_force, AXES_XYZ, "N"),
        ("disturbance_moment", f.eso_moment_frd_nm, true_moment, AXES_BODY, "N m"),
    ):
        series = [(label, values, style) for label, values, style in
                  (("ESO estimate", est, {}), (true_label, true, REFERENCE_STYLE)) if _present(values)]
        if series:
            written.append(_vector_figure(out / f"{name}.png", f"{title}: {name.replace('_', ' ')}", t, series,
                                          labels, unit))
    if _present(f.cmd_force_ned_n, f.cmd_moment_frd_nm):
        written.append(_control_figure(out / "control_inputs.png", f"{title}: control inputs", flight))
    if _present(f.motor_rad_s, f.tilt_rad):
        written.append(_actuator_figure(out / "actuators.png", f"{title}: actuators", flight))
    return written


def _attitude_figure(path: Path, title: str, flight: FlightData, ref_style: dict) -> Path:
    t = flight.time_s
    fig, axes = _figure(4, title)
    euler = _euler_deg(flight.quat)
    euler_sp = _euler_deg(flight.quat_sp) if _present(flight.quat_sp) else None
    for k, ax in enumerate(axes[:3]):
        ax.plot(t, euler[:, k], label="attitude")
        if euler_sp is not None:
            ax.plot(t, euler_sp[:, k], **ref_style)
        ax.set_ylabel(f"{EULER[k]} (deg)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    axes[3].plot(t, np.degrees(attitude_error(flight)), color="tab:red")
    axes[3].set_ylabel("error (deg)")
    axes[3].grid(True, alpha=0.3)
    return _save(fig, path)


def euler_error_deg(flight: FlightData) -> np.ndarray:
    """(N, 3) roll, pitch, yaw (deg) of the error rotation q_e = q^-1 o q_d (body frame, desired minus
    actual for small errors; NaN where the attitude is not tracked)."""
    if flight.quat_sp is None:
        return np.full((len(flight), 3), np.nan)
    q_e = attitude_error_quat(flight.quat, flight.quat_sp)
    q_e = np.where(q_e[:, :1] < 0, -q_e, q_e)  # the shorter way round (Remark 2)
    return np.degrees(euler_from_quat(q_e / np.linalg.norm(q_e, axis=1, keepdims=True)))


def horizontal_error_m(flight: FlightData) -> np.ndarray:
    """(N,) |(p_d - p) projected on the north-east plane| (m)."""
    if flight.pos_sp_ned_m is None:
        return np.full(len(flight), np.nan)
    return np.linalg.norm(flight.pos_sp_ned_m[:, :2] - flight.pos_ned_m[:, :2], axis=1)


def _path_figure(path: Path, title: str, flight: FlightData) -> Path:
    """North against east seen from above (x up the page, as a map), the reference dashed."""
    fig, ax = plt.subplots(figsize=(PANEL_SIZE_IN[0] * 0.7, PANEL_SIZE_IN[0] * 0.7))
    fig.suptitle(title)
    try:
        ax.plot(flight.pos_ned_m[:, 1], flight.pos_ned_m[:, 0], label="path")
        ax.plot(flight.pos_sp_ned_m[:, 1], flight.pos_sp_ned_m[:, 0], label="reference", **REFERENCE_STYLE)
        ax.plot(flight.pos_ned_m[0, 1], flight.pos_ned_m[0, 0], "o", color="tab:green", label="start")
        ax.set_xlabel("y (east) (m)")
        ax.set_ylabel("x (north) (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        fig.tight_layout()
        fig.savefig(path, dpi=DPI)
    finally:
        plt.close(fig)
    return path


def _horizontal_figure(path: Path, title: str, flight: FlightData) -> Path:
    fig, axes = _figure(1, title)
    axes[0].plot(flight.time_s, horizontal_error_m(flight), color="tab:red")
    axes[0].set_ylabel("horizontal error (m)")
    axes[0].grid(True, alpha=0.3)
    return _save(fig, path)


def _control_figure(path: Path, title: str, flight: FlightData) -> Path:
    t = flight.time_s
    fig, axes = _figure(2, title)
    for ax, values, labels, name in ((axes[0], flight.cmd_force_ned_n, AXES_XYZ, "F_d (N, world)"),
                                     (axes[1], flight.cmd_moment_frd_nm, AXES_BODY, "M_d (N m, body)")):
        for k in range(3):
            ax.plot(t, values[:, k], label=labels[k])
        ax.set_ylabel(name)
        ax.legend(loc="best", fontsize="small")
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def _actuator_figure(path: Path, title: str, flight: FlightData) -> Path:
    t = flight.time_s
    fig, axes = _figure(2, title)
    for ax, values, name in ((axes[0], flight.motor_rad_s, "motor speed (rad/s)"),
                             (axes[1], np.degrees(flight.tilt_rad), "tilt (deg)")):
        for k in range(values.shape[1]):
            ax.plot(t, values[:, k], label=f"rotor {k + 1}")
        ax.set_ylabel(name)
        ax.legend(loc="best", fontsize="small", ncol=4)
        ax.grid(True, alpha=0.3)
    if flight.saturated is not None and flight.saturated.any():
        axes[0].fill_between(t, 0, 1, where=flight.saturated, transform=axes[0].get_xaxis_transform(),
                             color="tab:red", alpha=0.15, label="saturated")
    return _save(fig, path)


OVERLAY_CHANNELS = ("position", "attitude", "attitude_error", "z")


def plot_overlay(flights: dict[str, FlightData], out_dir: str | Path, title: str,
                 reference: str | None = "first", channels: tuple[str, ...] = ("position", "attitude")) -> list[Path]:
    """Several flights on common axes, one line per flight (its key is the legend label).

    reference: whose setpoint is drawn dashed: "first" (the first flight's), a key of ``flights``,
    or None for none. channels: any of OVERLAY_CHANNELS ("z" alone is the gain-sweep figure of the
    paper's Figs. 7-9). Returns the PNG paths written."""
    if not flights:
        raise ValueError("plot_overlay needs at least one flight")
    unknown = set(channels) - set(OVERLAY_CHANNELS)
    if unknown:
        raise ValueError(f"unknown overlay channels {sorted(unknown)}; known: {', '.join(OVERLAY_CHANNELS)}")
    if reference not in (None, "first") and reference not in flights:
        raise ValueError(f"reference {reference!r} is not one of the flights {list(flights)}")
    ref_flight = next(iter(flights.values())) if reference == "first" else flights.get(reference)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [_overlay_figure(out / f"overlay_{channel}.png", f"{title}: {channel.replace('_', ' ')}",
                            flights, ref_flight, channel) for channel in channels]


def _overlay_values(flight: FlightData, channel: str, reference: bool) -> np.ndarray | None:
    """(N, k) values of a channel; reference: the setpoint instead of the response."""
    if channel == "position":
        return flight.pos_sp_ned_m if reference else flight.pos_ned_m
    if channel == "z":
        v = flight.pos_sp_ned_m if reference else flight.pos_ned_m
        return None if v is None else v[:, 2:3]
    if channel == "attitude":
        q = flight.quat_sp if reference else flight.quat
        return None if not _present(q) else _euler_deg(q)
    return None if reference else np.degrees(attitude_error(flight))[:, None]


_OVERLAY_AXES = {"position": [f"{a} (m)" for a in AXES_XYZ], "z": ["z (down) (m)"],
                 "attitude": [f"{a} (deg)" for a in EULER], "attitude_error": ["attitude error (deg)"]}


def _overlay_figure(path: Path, title: str, flights: dict[str, FlightData], ref_flight: FlightData | None,
                    channel: str) -> Path:
    labels = _OVERLAY_AXES[channel]
    fig, axes = _figure(len(labels), title)
    ref = _overlay_values(ref_flight, channel, True) if ref_flight is not None else None
    for k, ax in enumerate(axes):
        for name, flight in flights.items():
            ax.plot(flight.time_s, _overlay_values(flight, channel, False)[:, k], label=name)
        if ref is not None and _present(ref):
            ax.plot(ref_flight.time_s, ref[:, k], label="reference", **REFERENCE_STYLE)
        ax.set_ylabel(labels[k])
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    return _save(fig, path)
