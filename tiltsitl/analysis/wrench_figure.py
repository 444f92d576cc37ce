"""The figure of the attainable wrench set: two plane slices of the world forces the rotors can make at the
hover attitude (level) with no moment (``allocation.attainable.force_slice``), north-east at the weight and
north-down through the hover force, with the forces each run wants overlaid: its reference's rigid-body
inverse over the run and the controller's first answer to each jump of the reference (``preflight``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # noqa: E402  (files only; never opens a window)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tiltsitl.allocation import attainable  # noqa: E402
from tiltsitl.analysis import preflight  # noqa: E402
from tiltsitl.base.airframe import Airframe  # noqa: E402

DPI = 120
FIGURE_VERTICES = 48      # rotor polygon vertices for the figure (the slice moves by < 0.3 %)
DIRECTIONS = 32           # rays per slice
SLICES = (((0, 1), "north (N)", "east (N)", "F_D = -m g"), ((0, 2), "north (N)", "down (N)", "F_E = 0"))
LEVEL = (1.0, 0.0, 0.0, 0.0)


def plot_wrench_set(runs: list, af: Airframe, path: str | Path, title: str, rate_hz: float = 20.0) -> Path:
    """Write the figure for ``runs`` (mission runs) on ``af`` to ``path``; returns the path."""
    sets = attainable.rotor_sets(af, vertices=FIGURE_VERTICES)
    hover = np.array([0.0, 0.0, -af.mass_kg * af.gravity_m_s2])
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 5.0))
    for ax, (plane, xlabel, ylabel, where) in zip(axes, SLICES):
        inner, _ = attainable.force_slice(sets, LEVEL, np.zeros(3), hover, plane, DIRECTIONS)
        closed = np.vstack([inner, inner[:1]])
        ax.fill(closed[:, plane[0]], closed[:, plane[1]], color="#dde8f5", label="attainable, level, M = 0")
        ax.plot(closed[:, plane[0]], closed[:, plane[1]], color="#4477aa", linewidth=1.0)
        for i, run in enumerate(runs):
            color = f"C{i % 10}"
            t = np.arange(int(run.duration_s * rate_hz) + 1) / rate_hz
            F, _, _ = preflight.reference_wrench(run, af, t)
            ax.plot(F[:, plane[0]], F[:, plane[1]], ".", color=color, markersize=3, label=f"{run.name}: reference")
            for tj in preflight.jump_times(run):
                Fj, _, _ = preflight.step_wrench(run, af, tj)
                ax.plot(Fj[plane[0]], Fj[plane[1]], "x", color=color, markersize=9,
                        label=f"{run.name}: first answer to the jump at {tj:g} s")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(f"world force slice at {where} (wanted forces projected on it)", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    if axes[1].get_ylim()[0] < axes[1].get_ylim()[1]:
        axes[1].invert_yaxis()   # down is positive in NED: up on the page is up
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=7)
    fig.suptitle(f"{title}: attainable force set (motors <= {af.motor_max_rad_s:g} rad/s) and the wanted forces")
    fig.tight_layout(rect=(0.0, 0.12, 1.0, 0.95))
    try:
        fig.savefig(path, dpi=DPI)
    finally:
        plt.close(fig)
    return Path(path)
