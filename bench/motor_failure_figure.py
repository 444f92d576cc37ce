"""``python -m bench.motor_failure_figure [OUT.png]``: the transient of a motor failure in hover, flown on three
rotors (sitl/flight/motor_failure.py) and, for comparison, left level (CA_MOTFAIL_TILT 0, PX4's way).

A Bench vehicle (the SITL's flight logic without sockets) takes off to 2.5 m with 20 ms tilt-servo lag
(SIM_SRV_TC), hovers, and rotor 1 stops (SIM_MOT_FAIL 1) at t = 0 of the figure. Plotted against the vehicle's
own clock: the position error, the roll and pitch (and their targets), and the four tilt angles; the figure's
numbers are printed (docs/control.md, "Three rotors", quotes them).
"""

from __future__ import annotations

import sys

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bench.harness import Bench
from tiltsitl.base.layout import OUT
from tiltsitl.base.math3d import euler_from_quat
from tiltsitl.mavlink import modes

BEFORE_S, AFTER_S = 0.5, 2.5
HOVER = (0.0, 0.0, -2.5)


def transient(tilt_on: int) -> tuple[np.ndarray, float | None]:
    """OUT rows from BEFORE_S before the failure to AFTER_S after it, and when the vehicle knew (s after)."""
    b = Bench(SIM_SRV_TC=0.02, CA_MOTFAIL_TILT=tilt_on)
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    b.run(4.5 - BEFORE_S)
    assert b.vehicle.mode == modes.HOLD, b.texts()
    rows: list[np.ndarray] = []
    b.run(BEFORE_S, lambda: rows.append(b.fleet.out[0].copy()))
    t_fail = b.fleet.t
    b.store.set("SIM_MOT_FAIL", 1)
    known: list[float] = []

    def each():
        rows.append(b.fleet.out[0].copy())
        if b.vehicle.fly_on.failed and not known:
            known.append(b.fleet.t - t_fail)
    b.run(AFTER_S, each)
    log = np.array(rows)
    log[:, OUT.time_s] -= t_fail
    return log, (known[0] if known else None)


def euler_deg(quats: np.ndarray) -> np.ndarray:
    return np.degrees(np.array([euler_from_quat(q) if np.all(np.isfinite(q)) else [np.nan] * 3 for q in quats]))


def numbers(log: np.ndarray) -> dict:
    after = log[:, OUT.time_s] >= 0.0
    err = log[after][:, OUT["pos_ned_m"]] - HOVER
    q = log[after][:, OUT["quat"]]
    tilt = np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))
    final = euler_deg(q[-1:])[0]
    return {"max |altitude error| m": float(np.abs(err[:, 2]).max()),
            "max horizontal error m": float(np.hypot(err[:, 0], err[:, 1]).max()),
            "max tilt deg": float(tilt.max()), "final roll deg": float(final[0]), "final pitch deg": float(final[1])}


def figure(runs: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for label, (log, known_s) in runs.items():
        t = log[:, OUT.time_s]
        err = log[:, OUT["pos_ned_m"]] - HOVER
        axes[0].plot(t, 1e3 * err[:, 2], label=f"{label}: altitude error (down)")
        e = euler_deg(log[:, OUT["quat"]])
        axes[1].plot(t, e[:, 0], label=f"{label}: roll")
        axes[1].plot(t, e[:, 1], label=f"{label}: pitch")
        if known_s is not None:
            for ax in axes:
                ax.axvline(known_s, color="grey", lw=0.6, ls=":")
    log, _ = runs["flying on"]
    t = log[:, OUT.time_s]
    sp = euler_deg(log[:, OUT["sp_quat"]])
    axes[1].plot(t, sp[:, 0], "k--", lw=0.8, label="flying on: roll target")
    axes[1].plot(t, sp[:, 1], "k:", lw=0.8, label="flying on: pitch target")
    for k in range(4):
        axes[2].plot(t, np.degrees(log[:, OUT.tilt_rad + k]), label=f"flying on: tilt {k + 1}")
    axes[0].set_ylabel("mm")
    axes[0].set_ylim(-5.0, 5.0)
    axes[1].set_ylabel("deg")
    axes[1].set_ylim(-40.0, 40.0)
    axes[2].set_ylabel("tilt, deg")
    axes[2].set_xlabel("time after rotor 1 stops (s); dotted: the failure detector's ESC check knew")
    for ax in axes:
        ax.axvline(0.0, color="red", lw=0.8)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_title("Rotor 1 stops in hover, 20 ms tilt-servo lag: flying on (CA_MOTFAIL_TILT 1) and level (0)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str]) -> int:
    path = argv[0] if argv else "motor_failure_transient.png"
    runs = {"flying on": transient(1), "level": transient(0)}
    figure(runs, path)
    for label, (log, known_s) in runs.items():
        vals = ", ".join(f"{k} {v:.4g}" for k, v in numbers(log).items())
        print(f"{label}: detected after {known_s:.3f} s; {vals}" if known_s is not None else f"{label}: {vals}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
