"""The metrics of a batch of vehicles folded in as it flies: exactly the numbers that
``tiltsitl.analysis.metrics.compute`` gives on each vehicle's whole 50 Hz log, from slices of that log
that are dropped once folded in.

What the metrics need from the end of a flight is known before it flies: the log's sample times
(the core's clock, t0 + k / rate within each call) and the reference at the end of the step (the
setpoint table, which every vehicle of a batch shares). ``Schedule`` works both out in advance and
``InFlight`` checks them against the log it is fed (a mismatch is an error, never a silent
difference). Per vehicle it keeps a few dozen numbers, however long the flight: running sums of
squares in sample order (``metrics.sum_in_order``), maxima, the last finite errors, and for the
settling time the last sample outside the band with the error there and one sample later.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltsitl.analysis import metrics
from tiltsitl.analysis.flightlog import saturated_rows
from tiltsitl.base.layout import ATT_MODE_ATTITUDE, OUT, POS_MODE_POSITION, SETPOINT
from tiltsitl.base.math3d import attitude_error_quat, attitude_error_rad
from tiltsitl.reference.evaluation import Evaluation

# the keys of metrics.compute, in its order (the columns of a sweep's table follow it)
METRIC_KEYS = ("window_s", "position_rms_m", "position_max_m", "attitude_rms_deg", "attitude_max_deg",
               "final_position_error_m", "final_attitude_error_deg", "settle_on", "settling_time_s", "overshoot_pct",
               "motor_speed_max_rad_s", "tilt_max_deg", "saturated_fraction")
_POS, _QUAT = OUT["pos_ned_m"], OUT["quat"]
_SP_POS, _SP_QUAT = OUT["sp_pos_ned_m"], OUT["sp_quat"]


def call_times(durations_s: list[float], rate_hz: float, log_hz: float) -> list[np.ndarray]:
    """The times of the samples that ``core.Fleet.advance(d, ..., log_hz)`` logs in each call of a
    flight made of calls of ``durations_s`` from t = 0: within a call from t0, steps k = 0, k_log,
    2 k_log, ... below round(d rate), at t0 + k / rate (the core's own arithmetic, to the bit)."""
    dt = 1.0 / rate_hz
    log_every = int(round(rate_hz / log_hz))
    t0, out = 0.0, []
    for d in durations_s:
        k = np.arange(0, int(round(d * rate_hz)), log_every)
        out.append(t0 + k * dt)
        t0 += d
    return out


def logged_reference(sp: np.ndarray, sp_dt: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(position target (3,), attitude target (4,)) that the core logs at time t for the setpoint
    table ``sp`` (row j from j sp_dt, held after the last), NaN where the row's mode ignores them."""
    j = min(max(int(t / sp_dt + 1e-6), 0), sp.shape[0] - 1)  # the core's row lookup
    row = sp[j]
    pos = row[SETPOINT["pos_ned_m"]] if int(row[SETPOINT.pos_mode]) == POS_MODE_POSITION else np.full(3, np.nan)
    quat = row[SETPOINT["quat"]] if int(row[SETPOINT.att_mode]) == ATT_MODE_ATTITUDE else np.full(4, np.nan)
    return pos.astype(float), quat.astype(float)


@dataclass(frozen=True)
class Schedule:
    """Where the evaluation of one batch's flight looks: its sample times, the window of the
    statistics, the step's first and last samples (None: fewer than two samples after the step)
    and the reference at the last one."""

    time_s: np.ndarray
    inside: np.ndarray
    i0: int | None
    i_end: int | None
    target_pos: np.ndarray
    target_quat: np.ndarray

    @classmethod
    def of(cls, evaluation: Evaluation, time_s: np.ndarray, sp: np.ndarray, sp_dt: float) -> "Schedule":
        inside = metrics.window_mask(time_s, evaluation)
        if not inside.any():  # the message of metrics.compute
            raise ValueError(f"evaluation window {evaluation.window_s} s holds no sample of the flight "
                             f"({time_s[0]:.3f} to {time_s[-1]:.3f} s)")
        last = int(np.flatnonzero(inside)[-1])
        after = np.flatnonzero((np.arange(len(time_s)) <= last) & (time_s >= evaluation.step_time_s))
        i0, i_end = (int(after[0]), int(after[-1])) if len(after) >= 2 else (None, None)
        target_pos, target_quat = logged_reference(sp, sp_dt, float(time_s[last]))
        return cls(time_s, inside, i0, i_end, target_pos, target_quat)


def _run_of(mask: np.ndarray) -> slice:
    """The slice of a boolean mask's True entries, which form one run (a window within a slice)."""
    idx = np.flatnonzero(mask)
    if idx[-1] - idx[0] + 1 != len(idx):
        raise RuntimeError("a window of the evaluation is not one run of samples")
    return slice(int(idx[0]), int(idx[-1]) + 1)


def _finite_max(values: np.ndarray) -> np.ndarray:
    """(N,) largest finite value of each row of (N, S), -inf where none."""
    return np.max(np.where(np.isfinite(values), values, -np.inf), axis=1, initial=-np.inf)


def _last_where(mask: np.ndarray) -> np.ndarray:
    """(N,) column of the last True in each row of (N, S), -1 where none."""
    s = mask.shape[1]
    last = s - 1 - np.argmax(mask[:, ::-1], axis=1)
    return np.where(mask.any(axis=1), last, -1)


class _Stat:
    """Running statistics of one error over the window, per vehicle: what metrics._rms, _max, _last give."""

    def __init__(self, n: int):
        self.sumsq, self.count = np.zeros(n), np.zeros(n, dtype=np.int64)
        self.max, self.last = np.full(n, -np.inf), np.full(n, np.nan)

    def fold(self, e: np.ndarray) -> None:
        finite = np.isfinite(e)
        sq = np.where(finite, e * e, 0.0)  # adding 0.0 leaves a non-negative sum as it is
        self.sumsq = np.cumsum(np.concatenate([self.sumsq[:, None], sq], axis=1), axis=1)[:, -1]
        self.count += finite.sum(axis=1)
        self.max = np.maximum(self.max, _finite_max(e))
        col = _last_where(finite)
        has = col >= 0
        self.last[has] = e[has, col[has]]

    def rms(self, k: int) -> float | None:
        return float(np.sqrt(self.sumsq[k] / self.count[k])) if self.count[k] else None

    def maximum(self, k: int) -> float | None:
        return float(self.max[k]) if self.count[k] else None

    def final(self, k: int) -> float | None:
        return float(self.last[k]) if self.count[k] else None


class InFlight:
    """The metrics of ``n`` vehicles flying one schedule, folded in slice by slice (``fold``), read
    out per vehicle (``metrics_of``) once the whole log has gone through."""

    def __init__(self, evaluation: Evaluation, schedule: Schedule, n: int):
        self.evaluation, self.schedule, self.n = evaluation, schedule, n
        self.seen = 0
        self.pos, self.att = _Stat(n), _Stat(n)
        self.motor_max, self.tilt_max = np.full(n, -np.inf), np.full(n, -np.inf)
        self.motor_count, self.tilt_count = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        self.saturated, self.window_samples = np.zeros(n, dtype=np.int64), 0
        self.step: dict | None = None  # set at the step's first sample

    # --- folding ----------------------------------------------------------------------------

    def fold(self, log: np.ndarray) -> None:
        """Fold in the next samples (N, S, OUT.size) of every vehicle."""
        sch, s = self.schedule, log.shape[1]
        g = np.arange(self.seen, self.seen + s)
        if g[-1] >= len(sch.time_s) or not np.all(log[:, :, OUT.time_s] == sch.time_s[g]):
            raise RuntimeError(f"the core logged samples at other times than scheduled (samples {g[0]}..{g[-1]})")
        self.seen += s
        inside = sch.inside[g]
        on = (g >= sch.i0) & (g <= sch.i_end) if sch.i0 is not None else np.zeros(s, dtype=bool)
        used = inside | on
        if not used.any():
            return
        # the window and the step are each one run of samples: slices (views), never copies
        span = _run_of(used)
        w = log[:, span]
        e_pos = metrics.norm3(w[:, :, _POS] - w[:, :, _SP_POS])  # once for both the window and the step
        e_att = attitude_error_rad(w[:, :, _QUAT], w[:, :, _SP_QUAT])
        if inside.any():
            win = _run_of(inside[span])
            self._fold_window(w[:, win], e_pos[:, win], e_att[:, win])
        if sch.i0 is not None:
            if g[0] <= sch.i0 <= g[-1]:
                self._begin_step(log[:, sch.i0 - g[0]])
            if g[0] <= sch.i_end <= g[-1]:
                self._check_target(log[:, sch.i_end - g[0]])
            if on.any():
                st = _run_of(on[span])
                self._fold_step(w[:, st], g[span][st], e_pos[:, st], e_att[:, st])

    def _fold_window(self, w: np.ndarray, e_pos: np.ndarray, e_att: np.ndarray) -> None:
        self.pos.fold(e_pos)
        self.att.fold(e_att)
        for name, attr in (("motor_rad_s", "motor"), ("tilt_rad", "tilt")):
            v = np.abs(w[:, :, OUT[name]]) if name == "tilt_rad" else w[:, :, OUT[name]]
            v = v.reshape(self.n, -1)
            setattr(self, f"{attr}_max", np.maximum(getattr(self, f"{attr}_max"), _finite_max(v)))
            getattr(self, f"{attr}_count")[:] += np.isfinite(v).sum(axis=1)
        self.saturated += saturated_rows(w[:, :, OUT["lost_force_frd_n"]], w[:, :, OUT["cmd_force_ned_n"]],
                                         w[:, :, OUT["lost_moment_frd_nm"]],
                                         w[:, :, OUT["cmd_moment_frd_nm"]]).sum(axis=1)
        self.window_samples += w.shape[1]

    def _fold_step(self, w: np.ndarray, g: np.ndarray, e_pos: np.ndarray, e_att: np.ndarray) -> None:
        """Samples ``g`` (global indices) of the step: its running maximum of progress and the last
        sample outside the settling band."""
        st = self.step
        is_pos, unit = st["is_pos"], st["unit"][:, None, :]
        progress = np.empty(e_pos.shape)
        e = np.empty(e_pos.shape)
        for quantity, which in (("position", is_pos), ("attitude", ~is_pos)):
            if not which.any():
                continue
            allv = bool(which.all())  # one quantity for the whole batch: no copies of subsets
            sub = w if allv else w[which]
            u = unit if allv else unit[which]
            if quantity == "position":
                p0 = st["p0"][:, None, :] if allv else st["p0"][which][:, None, :]
                prog = metrics.dot3(sub[:, :, _POS] - p0, u)
            else:
                q0 = st["q0"][:, None, :] if allv else st["q0"][which][:, None, :]
                prog = metrics.dot3(metrics.rotation_vector(attitude_error_quat(q0, sub[:, :, _QUAT])), u)
            err = e_pos if quantity == "position" else e_att
            if allv:
                progress, e = prog, err
            else:
                progress[which], e[which] = prog, err[which]
        st["max_progress"] = np.fmax(st["max_progress"], np.fmax.reduce(progress, axis=1))
        # the sample after the last one outside the band, when that one closed the previous slice
        pending = st["pending"]
        st["e_next"][pending] = e[pending, 0]
        outside = ~(e <= st["threshold"][:, None])  # NaN counts as outside
        col = _last_where(outside)
        has = col >= 0
        st["last"][has] = g[col[has]]
        st["e_last"][has] = e[has, col[has]]
        nxt = has & (col + 1 < e.shape[1])
        st["e_next"][nxt] = e[nxt, col[nxt] + 1]
        st["pending"] = has & ~nxt

    def _begin_step(self, row: np.ndarray) -> None:
        """At the step's first sample: its size and direction per vehicle, and which quantity settles
        (metrics._step and choose_settle_on, over the batch)."""
        ev, sch = self.evaluation, self.schedule
        p0, q0 = row[:, _POS].copy(), row[:, _QUAT].copy()
        pos_ok, att_ok = bool(np.isfinite(sch.target_pos).all()), bool(np.isfinite(sch.target_quat).all())
        delta = sch.target_pos - p0
        size_pos = metrics.norm3(delta)
        target_rv = metrics.rotation_vector(attitude_error_quat(q0, np.broadcast_to(sch.target_quat, q0.shape)))
        size_att = metrics.norm3(target_rv)
        if ev.settle_on not in metrics.SETTLE_ON:
            raise ValueError(f"settle_on must be one of {metrics.SETTLE_ON}, got {ev.settle_on!r}")
        if ev.settle_on == "auto":
            rel_pos = (size_pos if pos_ok else np.zeros(self.n)) / metrics.STEP_SCALE["position"]
            rel_att = (size_att if att_ok else np.zeros(self.n)) / metrics.STEP_SCALE["attitude"]
            is_pos = ~(rel_att > rel_pos)  # max() over the dict keeps "position" unless attitude is larger
        else:
            is_pos = np.full(self.n, ev.settle_on == "position")
        exists = np.where(is_pos, pos_ok, att_ok) & (ev.settle_on != "none")
        size = np.where(is_pos, size_pos, size_att)
        min_step = np.where(is_pos, metrics.MIN_STEP["position"], metrics.MIN_STEP["attitude"])
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where(is_pos[:, None], delta / size_pos[:, None], target_rv / size_att[:, None])
        self.step = {"is_pos": is_pos, "valid": exists & ~(size < min_step), "size": size, "unit": unit,
                     "p0": p0, "q0": q0, "threshold": ev.settle_band * size,
                     "max_progress": np.full(self.n, np.nan), "last": np.full(self.n, -1, dtype=np.int64),
                     "e_last": np.full(self.n, np.nan), "e_next": np.full(self.n, np.nan),
                     "pending": np.zeros(self.n, dtype=bool)}

    def _check_target(self, row: np.ndarray) -> None:
        sch = self.schedule
        same = (np.array_equal(row[:, _SP_POS], np.broadcast_to(sch.target_pos, (self.n, 3)), equal_nan=True)
                and np.array_equal(row[:, _SP_QUAT], np.broadcast_to(sch.target_quat, (self.n, 4)), equal_nan=True))
        if not same:
            raise RuntimeError("the core logged another reference at the end of the step than the setpoint table's")

    # --- reading out ------------------------------------------------------------------------

    def metrics_of(self, k: int) -> dict:
        """Vehicle k's metrics: the dict of metrics.compute, key for key and bit for bit."""
        sch = self.schedule
        if self.seen != len(sch.time_s):
            raise RuntimeError(f"{self.seen} of {len(sch.time_s)} samples folded in")
        t_in = sch.time_s[sch.inside]
        deg = lambda v: None if v is None else math.degrees(v)  # noqa: E731  (metrics._deg)
        values = {
            "window_s": [float(t_in[0]), float(t_in[-1])],
            "position_rms_m": self.pos.rms(k),
            "position_max_m": self.pos.maximum(k),
            "attitude_rms_deg": deg(self.att.rms(k)),
            "attitude_max_deg": deg(self.att.maximum(k)),
            "final_position_error_m": self.pos.final(k),
            "final_attitude_error_deg": deg(self.att.final(k)),
            "settle_on": None,
            "settling_time_s": None,
            "overshoot_pct": None,
            "motor_speed_max_rad_s": float(self.motor_max[k]) if self.motor_count[k] else None,
            "tilt_max_deg": deg(float(self.tilt_max[k]) if self.tilt_count[k] else None),
            "saturated_fraction": float(self.saturated[k] / self.window_samples),
        }
        values.update(self._settling(k))
        return {key: values[key] for key in METRIC_KEYS}

    def _settling(self, k: int) -> dict:
        """metrics._settling for vehicle k from the running values."""
        st, sch, ev = self.step, self.schedule, self.evaluation
        if st is None:
            return {}
        quantity = "position" if st["is_pos"][k] else "attitude"
        if ev.settle_on != "auto":
            quantity = ev.settle_on
        if not st["valid"][k]:
            return {"settle_on": quantity if quantity != "none" else None}
        t, i0, last, size = sch.time_s, sch.i0, int(st["last"][k]), float(st["size"][k])
        if last < 0:
            settle = 0.0
        elif last == sch.i_end:
            settle = None
        else:  # metrics.settling_time_s at the last crossing
            e0, e1, threshold = st["e_last"][k], st["e_next"][k], ev.settle_band * size
            frac = (e0 - threshold) / (e0 - e1) if np.isfinite(e0) and e0 != e1 else 1.0
            settle = float(t[last] + frac * (t[last + 1] - t[last]) - t[i0])
        return {"settle_on": quantity,
                "settling_time_s": None if settle is None else settle + float(t[i0] - ev.step_time_s),
                "overshoot_pct": metrics.overshoot_pct(np.array([st["max_progress"][k]]), size)}
