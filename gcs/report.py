"""Reports: ``tilt-gcs report FILE.tlog`` (metrics and figures of any .tlog, ours or one recorded by
MAVProxy or QGroundControl, or of a ULog ``FILE.ulg``) and the HTML page of the demo (every paper mission flown and headless).

The page is plain HTML that links the PNG figures by relative path, so the output folder can be
moved or zipped as a whole. ``comparison_table`` is pure: metrics in, HTML out.
"""

from __future__ import annotations

import html
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

from tiltsitl.analysis import certificate, flightlog
from tiltsitl.analysis import results as analysis
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base.exitcodes import EXIT_OK, EXIT_USAGE
from tiltsitl.base.jsonsafe import jsonable
from tiltsitl.base.params import ParamError
from tiltsitl.base.tomlfile import FileError
from tiltsitl.reference import mission as mission_mod
from tiltsitl.reference.evaluation import Evaluation
from tiltsitl.analysis.results import summary_table

# (metrics key, column title, format): the columns of the comparison table
COLUMNS = (
    ("position_rms_m", "pos rms (m)", "{:.4f}"), ("position_max_m", "pos max (m)", "{:.4f}"),
    ("attitude_rms_deg", "att rms (deg)", "{:.3f}"), ("attitude_max_deg", "att max (deg)", "{:.3f}"),
    ("settling_time_s", "settling (s)", "{:.2f}"), ("overshoot_pct", "overshoot (%)", "{:.1f}"),
    ("motor_speed_max_rad_s", "n max (rad/s)", "{:.0f}"), ("tilt_max_deg", "tilt max (deg)", "{:.1f}"),
)
SOURCES = ("headless", "flown")
HOLDS_TEXT = {True: "holds", False: "FAILS", None: "-"}
STYLE = """body{font-family:sans-serif;margin:2em;max-width:1400px}table{border-collapse:collapse;font-size:90%}
td,th{border:1px solid #bbb;padding:3px 6px;text-align:right}td:first-child,th:first-child{text-align:left}
tr.flown td{background:#f3f7ff}img{max-width:48%;margin:4px;border:1px solid #ddd}
.note{color:#555}details{margin:0.5em 0}"""


@dataclass
class RunEntry:
    """One run of a mission: its metrics and figures per source ("headless", "flown")."""

    mission: str
    run: str
    metrics: dict[str, dict] = field(default_factory=dict)
    figures: dict[str, list[Path]] = field(default_factory=dict)
    info: dict[str, dict] = field(default_factory=dict)


@dataclass
class MissionEntry:
    name: str
    description: str
    runs: list[RunEntry]
    overlays: dict[str, list[Path]] = field(default_factory=dict)   # source -> overlay figures
    errors: dict[str, str] = field(default_factory=dict)            # source -> what failed


def _cell(value, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def _metric_head() -> str:
    return "".join(f"<th>{html.escape(title)}</th>" for _, title, _ in COLUMNS) + "<th>certificate</th>"


def _metric_cells(m: dict) -> str:
    """The COLUMNS cells of one run's metrics and whether its stability certificate held."""
    return ("".join(f"<td>{_cell(m.get(key), fmt)}</td>" for key, _, fmt in COLUMNS)
            + f"<td>{HOLDS_TEXT[m.get('certificate_holds')]}</td>")


def comparison_table(runs: list[RunEntry], sources=SOURCES) -> str:
    """One HTML table: per run a row per source with every COLUMNS metric and whether the stability
    certificate held."""
    rows = [f"<tr><th>run</th><th>source</th>{_metric_head()}</tr>"]
    for entry in runs:
        for source in sources:
            m = entry.metrics.get(source)
            if m is None:
                continue
            cells = _metric_cells(m)
            rows.append(f'<tr class="{source}"><td>{html.escape(entry.mission)}/{html.escape(entry.run)}</td>'
                        f"<td>{source}</td>{cells}</tr>")
    return "<table>\n" + "\n".join(rows) + "\n</table>"


def certificate_table(metrics: dict) -> str:
    """The stability certificate of one run (``metrics["certificate"]``): per bound of Theorems 1-4
    the theorem's bound, the tight bound of the same error (the discrete error dynamics driven by the log's
    measured disturbance changes, docs/certificate.md; Theorems 1 and 2), what the run reached and
    whether each held; empty without a certificate."""
    entries = metrics.get("certificate") or {}
    if not entries:
        return ""
    rows = ["<tr><th>bound</th><th>theorem</th><th>what</th><th>theorem's bound</th><th>tight bound (measured "
            "changes)</th><th>measured</th><th>unit</th><th>holds</th><th>tight holds</th></tr>"]
    for name, e in entries.items():
        rows.append(f"<tr><td>{html.escape(name)}</td><td>{html.escape(e['theorem'])}</td>"
                    f"<td>{html.escape(e['what'])}</td><td>{_cell(e['bound'], '{:.4g}')}</td>"
                    f"<td>{_cell(e.get('tight_bound'), '{:.4g}')}</td>"
                    f"<td>{_cell(e['measured'], '{:.4g}')}</td><td>{html.escape(e['unit'])}</td>"
                    f"<td>{HOLDS_TEXT[e['holds']]}</td><td>{HOLDS_TEXT[e.get('tight_holds')]}</td></tr>")
    return "<table>\n" + "\n".join(rows) + "\n</table>"


RECONSTRUCTED_NOTE = ("this log has no TDIST_F / TDIST_M vectors (an older log, or another vehicle's): the total "
                      "disturbance of the disturbance figures and of the certificate is rebuilt from the external "
                      "disturbance, the mass and inertia mismatch and the gyroscopic term, without ground contact "
                      "or actuator lag")


def disturbance_note(metrics: dict) -> str:
    """A visible note (HTML) when the total disturbance had to be rebuilt from the log; empty otherwise."""
    if metrics.get("total_disturbance_source") != certificate.RECONSTRUCTED:
        return ""
    return f'<p class="note"><b>Note:</b> {html.escape(RECONSTRUCTED_NOTE)}.</p>'


def _images(paths: list[Path], base: Path) -> str:
    return "".join(f'<a href="{html.escape(_rel(p, base))}"><img src="{html.escape(_rel(p, base))}" '
                   f'alt="{html.escape(p.stem)}"></a>' for p in paths)


def _rel(path: Path, base: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(base.resolve()))
    except ValueError:
        return str(Path(path).resolve())


def mission_section(m: MissionEntry, base: Path) -> str:
    parts = [f"<h2>{html.escape(m.name)}</h2>", f'<p class="note">{html.escape(m.description)}</p>']
    for source, text in m.errors.items():
        parts.append(f'<p><b>{source} failed:</b> {html.escape(text)}</p>')
    parts.append(comparison_table(m.runs))
    for source in SOURCES:
        if m.overlays.get(source):
            parts.append(f"<h3>{source}: overlay</h3>{_images(m.overlays[source], base)}")
    for r in m.runs:
        for source in SOURCES:
            parts.append(disturbance_note(r.metrics.get(source, {})))
            if r.metrics.get(source, {}).get("certificate"):
                parts.append(f"<details><summary>{html.escape(m.name)}/{html.escape(r.run)}: {source} stability "
                             f"certificate ({HOLDS_TEXT[r.metrics[source].get('certificate_holds')]})</summary>"
                             f"{certificate_table(r.metrics[source])}</details>")
            if r.figures.get(source):
                parts.append(f"<details><summary>{html.escape(m.name)}/{html.escape(r.run)}: {source} figures"
                             f"</summary>{_images(r.figures[source], base)}</details>")
    return "\n".join(parts)


def html_page(title: str, intro: str, body: str) -> str:
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>\n<h1>{html.escape(title)}</h1>\n{intro}\n{body}\n</body></html>\n")


def write_page(path: Path, title: str, intro: str, missions: list[MissionEntry]) -> Path:
    """The demo page: every mission's table and figures after a table of all runs."""
    base = path.parent
    all_runs = [r for m in missions for r in m.runs]
    body = "<h2>All runs</h2>\n" + comparison_table(all_runs) + "\n" + \
        "\n".join(mission_section(m, base) for m in missions)
    path.write_text(html_page(title, intro, body))
    return path


# --- several vehicles of a swarm: one comparison ------------------------------------------------------

FLEET_JSON = "fleet.json"
FLEET_KEYS = tuple(dict.fromkeys([key for key, _, _ in COLUMNS]
                                 + ["final_position_error_m", "final_attitude_error_deg"]))
FLEET_OVERLAY = ("position", "attitude_error")


@dataclass
class VehicleEntry:
    """One run of one vehicle of a swarm: its system id, the parameters it flew with, what came of it
    (an ``analysis.Analysis``: the flight on mission time, its metrics and figures)."""

    system_id: int
    run: str
    result: analysis.Analysis
    params: dict[str, float] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"vehicle {self.system_id}" + (f"/{self.run}" if self.run else "")


def varied_names(entries: list[VehicleEntry]) -> list[str]:
    """The parameters whose values differ between the vehicles (sorted): what the comparison is over.
    Only a parameter every vehicle's log shows can be compared: a log that missed a vehicle's parameter
    list (a PARAM_VALUE lost on a loaded link, a log opened after the download) says nothing of it."""
    known = set.intersection(*(set(e.params) for e in entries)) if entries else set()
    return [n for n in sorted(known) if len({e.params[n] for e in entries}) > 1]


def fleet_rows(entries: list[VehicleEntry], varied: list[str]) -> list[dict]:
    """One row per vehicle and run: system id, run, the varied parameters, the FLEET_KEYS metrics and
    whether the certificate held (``fleet.json``; the rows of the metric-against-parameter figures,
    whose ``stable`` is 1: a vehicle that flew its run)."""
    return [{"system_id": e.system_id, "run": e.run, **{n: e.params.get(n) for n in varied}, "stable": 1,
             **{k: e.result.metrics.get(k) for k in FLEET_KEYS},
             "certificate_holds": e.result.metrics.get("certificate_holds")} for e in entries]


def fleet_table(entries: list[VehicleEntry], varied: list[str]) -> str:
    """One HTML table, a row per vehicle and run: the varied parameters, every COLUMNS metric, the certificate."""
    head = "".join(f"<th>{html.escape(n)}</th>" for n in varied)
    rows = [f"<tr><th>vehicle</th><th>run</th>{head}{_metric_head()}</tr>"]
    for e in entries:
        values = "".join(f"<td>{_cell(e.params.get(n), '{:.6g}')}</td>" for n in varied)
        rows.append(f"<tr><td>{e.system_id}</td><td>{html.escape(e.run or '-')}</td>{values}"
                    f"{_metric_cells(e.result.metrics)}</tr>")
    return "<table>\n" + "\n".join(rows) + "\n</table>"


def fleet_figures(entries: list[VehicleEntry], varied: list[str], out: Path, title: str) -> list[Path]:
    """The vehicles' positions and attitude errors overlaid (each in its own local frame, so the same
    mission flown from different spawn points lies on one reference), and per varied parameter the
    metrics against it, as a sweep draws them."""
    from tiltsitl.analysis import plots as plots_mod  # matplotlib loads only when figures are drawn
    from tiltsitl.sweep import plots as sweep_plots  # matplotlib, as above

    figures = plots_mod.plot_overlay({e.label: e.result.flight for e in entries}, out, title, channels=FLEET_OVERLAY)
    rows = fleet_rows(entries, varied)
    runs = list(dict.fromkeys(e.run for e in entries))
    for name in varied:
        others = [o for o in varied if o != name]
        figures.append(sweep_plots.metrics_vs_parameter(rows, name, others, runs, out / f"metrics_vs_{name}.png"))
    return figures


def write_fleet_report(out: Path, title: str, intro: str, entries: list[VehicleEntry], plots: bool = True) -> Path:
    """``out/report.html``: the comparison table of every vehicle, the overlay and metric-against-
    parameter figures, then a section per vehicle (its certificate and figures); ``out/fleet.json``: the
    table's rows. Returns the page's path."""
    out.mkdir(parents=True, exist_ok=True)
    varied = varied_names(entries)
    figures = fleet_figures(entries, varied, out, title) if plots else []
    (out / FLEET_JSON).write_text(json.dumps(jsonable({"varied": varied, "vehicles": fleet_rows(entries, varied)}),
                                             indent=2) + "\n")
    parts = [f"<h2>Comparison of {len({e.system_id for e in entries})} vehicles</h2>",
             (f'<p class="note">varied: {html.escape(", ".join(varied))}</p>' if varied else ""),
             fleet_table(entries, varied), _images(figures, out)]
    for e in entries:
        m = e.result.metrics
        parts.append(f"<h2>{html.escape(e.label)}</h2>")
        parts.append(comparison_table([RunEntry(f"vehicle {e.system_id}", e.run or "-", {"flown": m})], ("flown",)))
        if m.get("certificate"):
            parts.append(f"<details><summary>stability certificate ({HOLDS_TEXT[m.get('certificate_holds')]})"
                         f"</summary>{certificate_table(m)}</details>")
        if e.result.figures:
            parts.append(f"<details><summary>figures</summary>{_images(e.result.figures, out)}</details>")
    page = out / "report.html"
    page.write_text(html_page(title, intro, "\n".join(parts)))
    return page


def fleet_summary(entries: list[VehicleEntry]) -> str:
    """The plain-text table of every vehicle's metrics (what the console shows)."""
    return summary_table([(e.label, e.result.metrics) for e in entries])


# --- tilt-gcs report FILE.tlog ----------------------------------------------------------------------

def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "report", help="metrics and figures of any .tlog (ours, MAVProxy's, QGroundControl's) or of a ULog (.ulg)",
        description="Read a .tlog or a ULog (.ulg: tiltsitl serve --ulog, tiltsitl simulate), write metrics.json, the figures and report.html into --out. With --mission "
                    "(and --run for a mission of several runs) the metrics use that run's evaluation window on "
                    "mission time: t = 0 where its reference started, as `tilt-gcs fly` marked it in its log, "
                    "or --start on the vehicle's clock. A log of several vehicles (a swarm's) gets a folder per "
                    "vehicle (--out/v<system id>/) and report.html comparing them; --sysid picks one.")
    p.add_argument("tlog", metavar="LOG", help="the log (.tlog, or .ulg: a ULog, told by its first bytes)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--mission", metavar="M.toml", help="judge the flight as this mission's run")
    p.add_argument("--run", metavar="NAME", help="which run of the mission (default: its only run)")
    p.add_argument("--start", type=float, metavar="S",
                   help="vehicle time (s since boot) of mission time 0 (default: the marker tilt-gcs fly "
                        "recorded, else 0)")
    p.add_argument("--sysid", type=int, metavar="N",
                   help="system id of the vehicle (default: every vehicle of the log; a log of several, a swarm's, "
                        "gets a section per vehicle and a comparison of them)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--animate", action="store_true",
                   help="also write vehicle.gif: the vehicle moving (body, arms, tilted rotors, thrust vectors)")
    p.add_argument("--force-rate-max", type=float, metavar="N/S",
                   help="Assumption 1 as a number: |dF_delta/dt| bound of the certificate (default: measured)")
    p.add_argument("--moment-rate-max", type=float, metavar="NM/S",
                   help="Assumption 2 as a number: |dM_delta/dt| bound of the certificate (default: measured)")
    p.set_defaults(func=run_command)


def _pick_run(mission, name: str | None):
    if name is None:
        if len(mission.runs) != 1:
            raise ValueError(f"{mission.path} has runs {', '.join(r.name for r in mission.runs)}: say which with --run")
        return mission.runs[0]
    return mission.select([name])[0]


def _non_negative(option: str, value: float | None) -> float | None:
    if value is not None and not (value >= 0.0 and value != float("inf")):
        raise ValueError(f"{option} must be a finite number >= 0, got {value:g}")
    return value


def run_command(args) -> int:
    tlog, out = Path(args.tlog), Path(args.out)
    try:
        if args.run and not args.mission:
            raise ValueError("--run needs --mission")
        mission = mission_mod.load(args.mission) if args.mission else None
        run = _pick_run(mission, args.run) if mission else None
        start = args.start if args.start is not None else analysis.mission_start_s(tlog, run.name if run else None)
        label = f"{Path(args.mission).stem}/{run.name}" if run else tlog.stem
        bounds = certificate.DisturbanceBounds(_non_negative("--force-rate-max", args.force_rate_max),
                                               _non_negative("--moment-rate-max", args.moment_rate_max))
        af = airframe_mod.load(mission.airframe_path) if mission else None
        judge = dict(evaluation=run.evaluation if run else Evaluation(), start_s=start or 0.0,
                     duration_s=run.duration_s if run else None, plots=not args.no_plots,
                     info={"mission": args.mission, "run": run.name if run else None,
                           "params": run.params if run else None},
                     airframe=af, disturbance_bounds=bounds)
        problems = flightlog.log_problems(tlog)   # a ULog cut short or damaged: its readable part is used
        for problem in problems:
            print(f"tilt-gcs report: warning: {tlog}: {problem}", file=sys.stderr)
        judge["info"]["log_problems"] = problems
        found = flightlog.log_vehicles(tlog) if args.sysid is None else {args.sysid: {}}
        if len(found) > 1:   # a swarm's log: a section per vehicle and their comparison
            if args.animate:
                raise ValueError(f"--animate draws one vehicle: {tlog} holds systems "
                                 f"{', '.join(map(str, found))}; pick one with --sysid")
            return _report_fleet(tlog, out, label, run, start, found, judge)
        result = analysis.analyse(tlog, out, title=label, system_id=next(iter(found), 1), **judge)
        if args.animate:
            from tiltsitl.analysis import animation  # matplotlib loads only when asked for the animation

            result.figures.append(animation.animate(result.flight, af or airframe_mod.load(), out / "vehicle.gif", label))
    except (FileError, ParamError, ValueError, OSError) as e:
        print(f"tilt-gcs report: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    entry = RunEntry(label.split("/")[0], run.name if run else "-", {"flown": result.metrics},
                     {"flown": result.figures})
    kind = {"ulog": "ULog", "tlog": ".tlog"}[flightlog.log_format(tlog)]
    warnings = "".join(f"<br><b>warning:</b> {html.escape(p)}" for p in problems)
    intro = (f"<p>read {kind} {html.escape(str(tlog))}; mission time 0 = vehicle time {start or 0.0:.3f} s; "
             f"window {json.dumps(result.metrics.get('window_s'))} s{warnings}</p>")
    page = out / "report.html"
    page.write_text(html_page(f"tilt-gcs report: {label}", intro,
                              comparison_table([entry], ("flown",)) + disturbance_note(result.metrics)
                              + "<h2>Stability certificate</h2>" + certificate_table(result.metrics)
                              + _images(result.figures, out)))
    print(summary_table([(label, result.metrics)]))
    failing = [name for name, e in result.metrics.get("certificate", {}).items() if e["holds"] is False]
    print(f"stability certificate: {HOLDS_TEXT[result.metrics.get('certificate_holds')]}"
          + (f" ({', '.join(failing)})" if failing else ""))
    if disturbance_note(result.metrics):
        print(f"note: {RECONSTRUCTED_NOTE}")
    print(f"read {kind} {tlog}; results in {out}/ ({page.name})")
    return EXIT_OK


def _report_fleet(tlog: Path, out: Path, label: str, run, start: float | None, found: dict, judge: dict) -> int:
    """``tilt-gcs report`` of a log of several vehicles: each analysed into ``out/v<system id>/``, then
    the comparison (``write_fleet_report``); the parameters are those the log last shows per vehicle."""
    entries = []
    for sysid, params in found.items():
        result = analysis.analyse(tlog, out / f"v{sysid}", title=f"{label}: vehicle {sysid}", system_id=sysid, **judge)
        entries.append(VehicleEntry(sysid, run.name if run else "", result, params))
    intro = (f"<p>{html.escape(str(tlog))}: systems {', '.join(map(str, found))}; mission time 0 = vehicle time "
             f"{start or 0.0:.3f} s</p>")
    page = write_fleet_report(out, f"tilt-gcs report: {label}", intro, entries, judge["plots"])
    print(fleet_summary(entries))
    print(f"results in {out}/ ({page.name}, {FLEET_JSON}, v<system id>/)")
    return EXIT_OK
