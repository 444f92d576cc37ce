"""Figures of a sweep, made from its results table (``sweep.py``'s rows), never during the runs.

- ``metrics_vs_<NAME>.png`` for every varied parameter: settling time, final position error and
  the error statistics against that parameter, one series per run (ESO-PD against PID, say);
  unstable vehicles are marked along the bottom of each panel.
- ``stability_<A>_<B>.png`` for every pair of varied parameters (an observer gain against the
  control rate, say): each vehicle stable or unstable as simulated, one panel per run, with the
  linear prediction's boundary (spectral radius 1, ``control.stability``) drawn over it.

Figures are ``matplotlib.figure.Figure`` objects saved directly (no pyplot, no global backend).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.tri import Triangulation

PLOT_METRICS = (
    ("settling_time_s", "settling time (s)"),
    ("final_position_error_m", "final position error (m)"),
    ("position_rms_m", "position RMS (m)"),
    ("attitude_rms_deg", "attitude RMS (deg)"),
)
MAX_PAIRS = 6  # stability maps drawn at most for this many parameter pairs
DPI = 110


def _column(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r.get(key, np.nan) for r in rows], dtype=float)


def _varying(rows: list[dict], names: list[str]) -> list[str]:
    return [n for n in names if len(set(_column(rows, n))) > 1]


MAX_SERIES_VALUES = 6  # a second varied parameter with at most this many values gets a line per value


def _series(rows: list[dict], name: str, others: list[str], runs: list[str]) -> tuple[list[tuple[str, list[dict]]], bool]:
    """(label, rows) per line of a metrics panel, and whether to join the points: per run, and per
    value of the one other varied parameter when it has few values; scattered points otherwise."""
    if not others:
        return [(run, [r for r in rows if r["run"] == run]) for run in runs], True
    if len(others) == 1 and len(set(_column(rows, others[0]))) <= MAX_SERIES_VALUES:
        o = others[0]
        values = sorted(set(_column(rows, o)))
        return [(f"{run}, {o}={v:g}", [r for r in rows if r["run"] == run and r[o] == v])
                for run in runs for v in values], True
    return [(run, [r for r in rows if r["run"] == run]) for run in runs], False


def metrics_vs_parameter(rows: list[dict], name: str, others: list[str], runs: list[str], path: Path) -> Path:
    """One panel per metric of PLOT_METRICS against parameter ``name``; ``others`` are the other varied
    parameters (a line per value of one of them with few values, scattered points otherwise)."""
    present = [(k, label) for k, label in PLOT_METRICS if any(k in r for r in rows)]
    n_rows = max(1, (len(present) + 1) // 2)
    fig = Figure(figsize=(10, 2.6 * n_rows + 0.6), layout="constrained")
    axes = fig.subplots(n_rows, 2, squeeze=False).ravel()
    series, joined = _series(rows, name, others, runs)
    for ax, (key, label) in zip(axes, present):
        for series_label, mine in series:
            mine = sorted(mine, key=lambda r: r[name])
            x, y, ok = _column(mine, name), _column(mine, key), _column(mine, "stable") == 1
            line, = ax.plot(x[ok], y[ok], "o-" if joined else "o", ms=3, lw=1, label=series_label)
            if np.any(~ok):  # unstable: a cross on the x axis
                ax.plot(x[~ok], np.zeros(np.sum(~ok)), "x", color=line.get_color(), ms=7,
                        transform=ax.get_xaxis_transform(), clip_on=False, label=f"{series_label}: unstable")
        ax.set_xlabel(name)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[len(present):]:
        ax.set_visible(False)
    if present:
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=min(4, len(labels)), fontsize=8)
    fig.suptitle(f"sweep: metrics against {name} (a cross on the x axis: an unstable vehicle)")
    fig.savefig(path, dpi=DPI)
    return path


def stability_map(rows: list[dict], a: str, b: str, runs: list[str], path: Path) -> Path:
    """Simulated stability over parameters a (x) and b (y), one panel per run, with the predicted
    boundary (the contour where the largest spectral radius of the linear loops crosses 1)."""
    fig = Figure(figsize=(5.0 * len(runs), 4.6), layout="constrained")
    axes = fig.subplots(1, len(runs), squeeze=False).ravel()
    for ax, run in zip(axes, runs):
        mine = [r for r in rows if r["run"] == run]
        x, y = _column(mine, a), _column(mine, b)
        ok, rho = _column(mine, "stable") == 1, _column(mine, "predicted_spectral_radius")
        ax.scatter(x[ok], y[ok], marker="s", s=28, color="tab:green", label="stable (simulated)")
        ax.scatter(x[~ok], y[~ok], marker="s", s=28, color="tab:red", label="unstable (simulated)")
        _predicted_boundary(ax, x, y, rho)
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.set_title(f"{run}: {int(np.sum(~ok))} of {len(mine)} unstable")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=8)
    fig.suptitle(f"stability map over {a} and {b}")
    fig.savefig(path, dpi=DPI)
    return path


def _predicted_boundary(ax, x: np.ndarray, y: np.ndarray, rho: np.ndarray) -> None:
    fin = np.isfinite(rho)
    x, y, rho = x[fin], y[fin], rho[fin]
    if len(rho) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0 or not rho.min() < 1.0 < rho.max():
        return
    # triangulate on the unit square (the two axes differ in scale), contour in data coordinates
    unit = Triangulation((x - x.min()) / np.ptp(x), (y - y.min()) / np.ptp(y))
    ax.tricontour(Triangulation(x, y, unit.triangles), rho, levels=[1.0], colors="k", linestyles="--",
                  linewidths=1)
    ax.plot([], [], "k--", lw=1, label="predicted boundary (spectral radius 1)")


def plot_all(rows: list[dict], variations, runs: list[str], out_dir: Path) -> list[Path]:
    """Every figure that the varied parameters allow; returns the files written."""
    names = _varying(rows, [v.name for v in variations])
    paths = [metrics_vs_parameter(rows, n, [o for o in names if o != n], runs, out_dir / f"metrics_vs_{n}.png")
             for n in names]
    for a, b in itertools.islice(itertools.combinations(names, 2), MAX_PAIRS):
        paths.append(stability_map(rows, a, b, runs, out_dir / f"stability_{a}_{b}.png"))
    return paths
