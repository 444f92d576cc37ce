"""One log in, ``metrics.json`` and figures out: what ``tilt-gcs fly`` and ``tilt-gcs report`` share
with the headless runner (the same reader, metrics and plots: ``flightlog.read_tlog``,
``metrics.compute``, ``plots.plot_run``).

A flown log holds more than the run: the vehicle's time since boot, the setup before the reference
starts and the landing after it. ``mission_flight`` cuts a flight to mission time: ``t = 0`` where
the run's reference starts (``start_s`` on the vehicle's clock), up to the run's duration, so that
a flown run and its headless twin are judged on the same window.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from tiltsitl.analysis import certificate as certificate_mod
from tiltsitl.analysis import flightlog
from tiltsitl.analysis import metrics as metrics_mod
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base.jsonsafe import jsonable
from tiltsitl.mavlink.wire import read_marker, statustext_text
from tiltsitl.reference.evaluation import Evaluation
from tiltsitl.telemetry import tlog

END_TOLERANCE_S = 1e-6   # a sample at exactly the run's duration belongs to it
OVERLAY_CHANNELS = ("position", "attitude", "z", "attitude_error")   # "z": the panels of Figs. 7-9


@dataclass
class Analysis:
    """What one log produced: the flight on mission time, its metrics, the figures written."""

    flight: flightlog.FlightData
    metrics: dict
    figures: list[Path] = field(default_factory=list)


def mission_flight(flight: flightlog.FlightData, start_s: float = 0.0,
                   duration_s: float | None = None) -> flightlog.FlightData:
    """``flight`` on mission time: time_s - start_s, the samples from 0 up to duration_s (all from 0
    when None). Every channel is cut alike; a flight without samples there is a ValueError."""
    t = flight.time_s - start_s
    keep = t >= -END_TOLERANCE_S
    if duration_s is not None:
        keep &= t <= duration_s + END_TOLERANCE_S
    if not keep.any():
        raise ValueError(f"no sample between mission time 0 and {duration_s} s (the log covers "
                         f"{flight.time_s[0] - start_s:.3f} to {flight.time_s[-1] - start_s:.3f} s of it)")
    cut = {name: (None if value is None else value[keep]) for name, value in flight.channels().items()}
    cut["time_s"] = t[keep]
    return dataclasses.replace(flight, **cut)


def mission_starts(tlog_path: str | Path) -> list[tuple[float, str, bool]]:
    """(vehicle time s, run name, name cut short) of every mission start recorded in a log by ``tilt-gcs fly`` (its
    STATUSTEXT marker, see ``fly.marker``), in log order; empty for a log without any."""
    if flightlog.log_format(tlog_path) == "ulog":   # a ULog's logged strings
        texts = flightlog.ulog_texts(tlog_path)
    else:
        texts = [statustext_text(m.text) for m in tlog.read_messages(tlog_path) if m.get_type() == "STATUSTEXT"]
    return [(mark[0] / 1000.0, mark[1], mark[2]) for text in texts if (mark := read_marker(text)) is not None]


def mission_start_s(tlog_path: str | Path, run_name: str | None = None) -> float | None:
    """The vehicle time at which ``run_name``'s reference started (the last marked start when None or
    when no marker names it); None without markers."""
    starts = mission_starts(tlog_path)
    named = [t for t, name, cut in starts
             if run_name is not None and (name == run_name or (cut and name and run_name.startswith(name)))]
    if named:
        return named[-1]
    return starts[-1][0] if starts else None


def analyse(tlog_path: str | Path, out_dir: str | Path, *, evaluation: Evaluation = Evaluation(),
            title: str = "", start_s: float = 0.0, duration_s: float | None = None, plots: bool = True,
            info: dict | None = None, system_id: int = 1,
            flight: flightlog.FlightData | None = None, airframe: airframe_mod.Airframe | None = None,
            disturbance_bounds: certificate_mod.DisturbanceBounds = certificate_mod.DisturbanceBounds()) -> Analysis:
    """Read ``tlog_path`` (a .tlog or a ULog), cut it to mission time (``mission_flight``), write ``metrics.json`` (with
    ``run_info`` = ``info``) and, unless ``plots`` is false, the figures into ``out_dir``.

    ``flight``: the same flight at full precision (``FlightData.from_out_rows`` of the core's float64
    rows, as the headless runner has it) instead of the log's float32 fields; the log is then not read.
    The stability certificate (``certificate.certify``) uses the gains of ``info["params"]`` over the
    registry's defaults, ``airframe`` (default: the paper's) and ``disturbance_bounds``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log_format = flightlog.log_format(tlog_path)
    metrics_source = log_format if flight is None else "float64 rows"
    source = flight if flight is not None else flightlog.read_log(tlog_path, system_id=system_id)
    flight = mission_flight(source, start_s, duration_s)
    result = Analysis(flight, metrics_mod.compute(flight, evaluation))
    af, gains = airframe or airframe_mod.load(), certificate_mod.Gains.from_params((info or {}).get("params"))
    result.metrics.update(certificate_of(flight, evaluation, (info or {}).get("params"), af, disturbance_bounds))
    # "kernel": the core's own total disturbance; "reconstructed": an older log without it (reports say so)
    dist_source = certificate_mod.total_disturbance_source(flight)
    result.metrics["total_disturbance_source"] = dist_source
    run_info = {log_format: str(tlog_path), "mission_start_s": start_s, "metrics_source": metrics_source,
                **(info or {})}
    (out / "metrics.json").write_text(json.dumps(jsonable({**result.metrics, "run_info": run_info}), indent=2) + "\n")
    if plots:
        from tiltsitl.analysis import plots as plots_mod  # matplotlib loads only when figures are drawn

        truth = (*certificate_mod.total_disturbance_wrench(flight, af, gains), plots_mod.TRUE_LABELS[dist_source])
        result.figures = plots_mod.plot_run(flight, out, title or Path(tlog_path).stem, truth)
    return result


def certificate_of(flight: flightlog.FlightData, evaluation: Evaluation, params: dict | None = None,
                   airframe: airframe_mod.Airframe | None = None,
                   bounds: certificate_mod.DisturbanceBounds = certificate_mod.DisturbanceBounds()) -> dict:
    """``certificate`` (the bounds of Theorems 1-4 over the evaluation window) and ``certificate_holds``."""
    cert = certificate_mod.certify(flight, metrics_mod.window_mask(flight.time_s, evaluation),
                                   airframe or airframe_mod.load(), certificate_mod.Gains.from_params(params), bounds)
    return {"certificate": cert, "certificate_holds": certificate_mod.holds(cert)}


def overlay(analyses: dict, out_dir: str | Path, title: str) -> list[Path]:
    """The overlay figures of several runs (anything with a ``flight``: Analysis, runner.RunResult)."""
    from tiltsitl.analysis import plots as plots_mod  # matplotlib loads only when figures are drawn

    return plots_mod.plot_overlay({name: a.flight for name, a in analyses.items()}, out_dir, title,
                                  channels=OVERLAY_CHANNELS)


SUMMARY_COLUMNS = (
    ("position_rms_m", "pos rms m", "{:.4f}"), ("position_max_m", "pos max m", "{:.4f}"),
    ("attitude_rms_deg", "att rms deg", "{:.3f}"), ("attitude_max_deg", "att max deg", "{:.3f}"),
    ("settling_time_s", "settle s", "{:.2f}"), ("overshoot_pct", "overshoot %", "{:.1f}"),
    ("motor_speed_max_rad_s", "n max", "{:.0f}"), ("tilt_max_deg", "tilt max", "{:.1f}"),
    ("saturated_fraction", "sat frac", "{:.3f}"),
)


def summary_table(rows: list[tuple[str, dict]]) -> str:
    """A plain-text table of metrics, one line per (label, metrics)."""
    head = ["run"] + [h for _, h, _ in SUMMARY_COLUMNS]
    body = []
    for label, m in rows:
        cells = [label]
        for key, _, fmt in SUMMARY_COLUMNS:
            v = m.get(key)
            cells.append("-" if v is None else fmt.format(v))
        body.append(cells)
    widths = [max(len(r[i]) for r in [head] + body) for i in range(len(head))]
    line = lambda r: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(r) for r in body])
