"""What a run is judged on (docs/files.md): tracking errors, settling, overshoot, actuator use.

``compute(flight, evaluation)`` -> a JSON-ready dict (floats, None where a value does not exist).
Errors are against the setpoint the vehicle tracked at each sample: position |p - p_sp| (m), attitude
the geodesic angle 2 atan2(|q_v,e|, |q_0,e|) of q_e = q^-1 o q_sp (degrees). Samples where a setpoint is not tracked
(NaN) do not count. All statistics are over the evaluation window; "final" means at its last sample.

Settling and overshoot follow a step of the reference at ``evaluation.step_time_s``: the step runs
from the vehicle's state at that time to the reference at the end of the window (from the step on,
even when the window of the error statistics starts later, as in case c). The response has
settled once its error stays within ``settle_band`` x the step size. ``settle_on="auto"`` settles on
whichever of position and attitude steps more, each measured in units of STEP_SCALE (1 m against
10 degrees, the sizes of the paper's steps per unit of the reference).
"""

from __future__ import annotations

import math

import numpy as np

from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base.math3d import attitude_error_quat, attitude_error_rad
from tiltsitl.reference.evaluation import Evaluation

STEP_SCALE = {"position": 1.0, "attitude": math.radians(10.0)}  # m, rad: what "auto" compares steps in
MIN_STEP = {"position": 1e-3, "attitude": math.radians(0.01)}   # m, rad: smaller is no step (no settling)
SETTLE_ON = ("auto", "position", "attitude", "none")
PERCENT = 100.0


def position_error_m(flight: FlightData) -> np.ndarray:
    """|p - p_sp| per sample (NaN where the position is not tracked)."""
    if flight.pos_sp_ned_m is None:
        return np.full(len(flight), np.nan)
    return norm3(flight.pos_ned_m - flight.pos_sp_ned_m)


def attitude_error(flight: FlightData) -> np.ndarray:
    """Geodesic attitude error (rad) per sample (NaN where the attitude is not tracked)."""
    if flight.quat_sp is None:
        return np.full(len(flight), np.nan)
    return attitude_error_rad(flight.quat, flight.quat_sp)


def window_mask(time_s: np.ndarray, evaluation: Evaluation) -> np.ndarray:
    start, end = evaluation.window_s
    end = math.inf if end is None else end
    return (time_s >= start) & (time_s <= end)


def rotation_vector(q: np.ndarray) -> np.ndarray:
    """log map of unit quaternions (..., 4) -> rotation vectors (..., 3), shortest rotation."""
    q = np.where(q[..., :1] < 0, -q, q)
    s = norm3(q[..., 1:])[..., None]
    angle = 2.0 * np.arctan2(s, q[..., :1])
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return q[..., 1:] * scale


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products over the last axis of length 3, written out: element by element, so that a batch of
    vehicles (tiltsitl.sweep.inflight) gets the same floats as one flight (a matmul may round otherwise)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def norm3(a: np.ndarray) -> np.ndarray:
    """Euclidean norms over the last axis of length 3, element by element like dot3."""
    return np.sqrt(dot3(a, a))


def sum_in_order(values: np.ndarray) -> float:
    """The sum in sample order (not numpy's pairwise order): a running sum over slices of a flight
    gives the same float."""
    return float(np.cumsum(values)[-1]) if len(values) else 0.0


def _step(flight: FlightData, quantity: str, i0: int, i_end: int):
    """(progress along the step (S,), step size, error (S,)) for samples i0..i_end of a quantity, or None."""
    sl = slice(i0, i_end + 1)
    if quantity == "position":
        if flight.pos_sp_ned_m is None or not np.isfinite(flight.pos_sp_ned_m[i_end]).all():
            return None
        delta = flight.pos_sp_ned_m[i_end] - flight.pos_ned_m[i0]
        size = float(norm3(delta))
        progress = dot3(flight.pos_ned_m[sl] - flight.pos_ned_m[i0], delta / size) if size > 0 else None
        return progress, size, position_error_m(flight)[sl]
    if flight.quat_sp is None or not np.isfinite(flight.quat_sp[i_end]).all():
        return None
    q0 = flight.quat[i0]
    target = rotation_vector(attitude_error_quat(q0, flight.quat_sp[i_end]))
    size = float(norm3(target))
    progress = dot3(rotation_vector(attitude_error_quat(q0, flight.quat[sl])), target / size) if size > 0 else None
    return progress, size, attitude_error(flight)[sl]


def settling_time_s(time_s: np.ndarray, error: np.ndarray, threshold: float) -> float | None:
    """Time from time_s[0] until error stays at or below threshold to the end (linear interpolation of
    the last crossing); 0 if it never leaves, None if the last sample is still outside."""
    outside = ~(error <= threshold)  # NaN counts as outside
    if not outside.any():
        return 0.0
    last = int(np.flatnonzero(outside)[-1])
    if last == len(error) - 1:
        return None
    e0, e1 = error[last], error[last + 1]
    frac = (e0 - threshold) / (e0 - e1) if np.isfinite(e0) and e0 != e1 else 1.0
    return float(time_s[last] + frac * (time_s[last + 1] - time_s[last]) - time_s[0])


def overshoot_pct(progress: np.ndarray, size: float) -> float:
    """How far the response went past the target along the step direction, % of the step (>= 0)."""
    return float(max(0.0, (np.nanmax(progress) - size) / size) * PERCENT)


def choose_settle_on(flight: FlightData, evaluation: Evaluation, i0: int, i_end: int) -> str:
    """The settle_on quantity: as given, or for "auto" the one with the larger relative step."""
    if evaluation.settle_on not in SETTLE_ON:
        raise ValueError(f"settle_on must be one of {SETTLE_ON}, got {evaluation.settle_on!r}")
    if evaluation.settle_on != "auto":
        return evaluation.settle_on
    sizes = {q: (s[1] if (s := _step(flight, q, i0, i_end)) else 0.0) / STEP_SCALE[q] for q in STEP_SCALE}
    return max(sizes, key=sizes.get)


def _stat(values: np.ndarray, fn) -> float | None:
    finite = values[np.isfinite(values)]
    return float(fn(finite)) if len(finite) else None


def _rms(values: np.ndarray) -> float | None:
    return _stat(values, lambda v: np.sqrt(sum_in_order(v * v) / len(v)))


def _max(values: np.ndarray) -> float | None:
    return _stat(values, np.max)


def _last(values: np.ndarray) -> float | None:
    finite = np.flatnonzero(np.isfinite(values))
    return float(values[finite[-1]]) if len(finite) else None


def _deg(value: float | None) -> float | None:
    return None if value is None else math.degrees(value)


def compute(flight: FlightData, evaluation: Evaluation) -> dict:
    """The metrics of docs/files.md for ``flight`` over ``evaluation``'s window (JSON-serialisable)."""
    inside = window_mask(flight.time_s, evaluation)
    if not inside.any():
        raise ValueError(f"evaluation window {evaluation.window_s} s holds no sample of the flight "
                         f"({flight.time_s[0]:.3f} to {flight.time_s[-1]:.3f} s)")
    idx = np.flatnonzero(inside)
    t = flight.time_s[inside]
    e_pos, e_att = position_error_m(flight)[inside], attitude_error(flight)[inside]
    result = {
        "window_s": [float(t[0]), float(t[-1])],
        "position_rms_m": _rms(e_pos),
        "position_max_m": _max(e_pos),
        "attitude_rms_deg": _deg(_rms(e_att)),
        "attitude_max_deg": _deg(_max(e_att)),
        "final_position_error_m": _last(e_pos),
        "final_attitude_error_deg": _deg(_last(e_att)),
        "settle_on": None,
        "settling_time_s": None,
        "overshoot_pct": None,
        "motor_speed_max_rad_s": None if flight.motor_rad_s is None else _max(flight.motor_rad_s[inside]),
        "tilt_max_deg": None if flight.tilt_rad is None else _deg(_max(np.abs(flight.tilt_rad[inside]))),
        "saturated_fraction": None if flight.saturated is None else float(np.mean(flight.saturated[inside])),
    }
    # the step response is judged from the step on, even where the window of the statistics starts later
    upto = np.flatnonzero(flight.time_s <= flight.time_s[idx[-1]])
    result.update(_settling(flight, evaluation, upto))
    return result


def _settling(flight: FlightData, evaluation: Evaluation, idx: np.ndarray) -> dict:
    """settle_on, settling_time_s and overshoot_pct of the step at evaluation.step_time_s."""
    after = idx[flight.time_s[idx] >= evaluation.step_time_s]
    if len(after) < 2:
        return {}
    i0, i_end = int(after[0]), int(after[-1])
    quantity = choose_settle_on(flight, evaluation, i0, i_end)
    step = _step(flight, quantity, i0, i_end) if quantity != "none" else None
    if step is None or step[1] < MIN_STEP[quantity]:
        return {"settle_on": quantity if quantity != "none" else None}
    progress, size, error = step
    t = flight.time_s[i0:i_end + 1]
    settle = settling_time_s(t, error, evaluation.settle_band * size)
    return {"settle_on": quantity,
            "settling_time_s": None if settle is None else settle + float(t[0] - evaluation.step_time_s),
            "overshoot_pct": overshoot_pct(progress, size)}
