"""Reports: ``tilt-gcs report FILE.tlog`` (metrics and figures of any .tlog, ours or one recorded by
MAVProxy or QGroundControl) and the HTML page of the demo (every paper mission flown and headless).

The page is plain HTML that links the PNG figures by relative path, so the output folder can be
moved or zipped as a whole. ``comparison_table`` is pure: metrics in, HTML out.
"""

from __future__ import annotations

import html
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

from tiltsitl.analysis import certificate
from tiltsitl.analysis import results as analysis
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base.exitcodes import EXIT_OK, EXIT_USAGE
from tiltsitl.base.params import ParamError
from tiltsitl.base.tomlfile import FileError
from tiltsitl.reference import mission as mission_mod
from tiltsitl.reference.evaluation import Evaluation
from tiltsitl.runner import summary_table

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


def comparison_table(runs: list[RunEntry], sources=SOURCES) -> str:
    """One HTML table: per run a row per source with every COLUMNS metric and whether the stability
    certificate held."""
    head = "".join(f"<th>{html.escape(title)}</th>" for _, title, _ in COLUMNS)
    rows = [f"<tr><th>run</th><th>source</th>{head}<th>certificate</th></tr>"]
    for entry in runs:
        for source in sources:
            m = entry.metrics.get(source)
            if m is None:
                continue
            cells = "".join(f"<td>{_cell(m.get(key), fmt)}</td>" for key, _, fmt in COLUMNS)
            cells += f"<td>{HOLDS_TEXT[m.get('certificate_holds')]}</td>"
            rows.append(f'<tr class="{source}"><td>{html.escape(entry.mission)}/{html.escape(entry.run)}</td>'
                        f"<td>{source}</td>{cells}</tr>")
    return "<table>\n" + "\n".join(rows) + "\n</table>"


def certificate_table(metrics: dict) -> str:
    """The stability certificate of one run (``metrics["certificate"]``): per bound of Theorems 1-4
    the bound, what the run reached and whether it held; empty without a certificate."""
    entries = metrics.get("certificate") or {}
    if not entries:
        return ""
    rows = ["<tr><th>bound</th><th>theorem</th><th>what</th><th>bound</th><th>measured</th><th>unit</th>"
            "<th>holds</th></tr>"]
    for name, e in entries.items():
        rows.append(f"<tr><td>{html.escape(name)}</td><td>{html.escape(e['theorem'])}</td>"
                    f"<td>{html.escape(e['what'])}</td><td>{_cell(e['bound'], '{:.4g}')}</td>"
                    f"<td>{_cell(e['measured'], '{:.4g}')}</td><td>{html.escape(e['unit'])}</td>"
                    f"<td>{HOLDS_TEXT[e['holds']]}</td></tr>")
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


# --- tilt-gcs report FILE.tlog ----------------------------------------------------------------------

def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "report", help="metrics and figures of any .tlog (ours, MAVProxy's, QGroundControl's)",
        description="Read a .tlog, write metrics.json, the figures and report.html into --out. With --mission "
                    "(and --run for a mission of several runs) the metrics use that run's evaluation window on "
                    "mission time: t = 0 where its reference started, as `tilt-gcs fly` marked it in its log, "
                    "or --start on the vehicle's clock.")
    p.add_argument("tlog", help="the log (.tlog)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--mission", metavar="M.toml", help="judge the flight as this mission's run")
    p.add_argument("--run", metavar="NAME", help="which run of the mission (default: its only run)")
    p.add_argument("--start", type=float, metavar="S",
                   help="vehicle time (s since boot) of mission time 0 (default: the marker tilt-gcs fly "
                        "recorded, else 0)")
    p.add_argument("--sysid", type=int, default=1, metavar="N", help="system id of the vehicle (default: 1)")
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
        evaluation = run.evaluation if run else Evaluation()
        label = f"{Path(args.mission).stem}/{run.name}" if run else tlog.stem
        bounds = certificate.DisturbanceBounds(_non_negative("--force-rate-max", args.force_rate_max),
                                               _non_negative("--moment-rate-max", args.moment_rate_max))
        af = airframe_mod.load(mission.airframe_path) if mission else None
        result = analysis.analyse(tlog, out, evaluation=evaluation, title=label, start_s=start or 0.0,
                                  duration_s=run.duration_s if run else None, plots=not args.no_plots,
                                  info={"mission": args.mission, "run": run.name if run else None,
                                        "params": run.params if run else None},
                                  system_id=args.sysid, airframe=af, disturbance_bounds=bounds)
        if args.animate:
            from tiltsitl.analysis import animation  # matplotlib loads only when asked for the animation

            result.figures.append(animation.animate(result.flight, af or airframe_mod.load(), out / "vehicle.gif", label))
    except (FileError, ParamError, ValueError, OSError) as e:
        print(f"tilt-gcs report: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    entry = RunEntry(label.split("/")[0], run.name if run else "-", {"flown": result.metrics},
                     {"flown": result.figures})
    intro = (f"<p>{html.escape(str(tlog))}; mission time 0 = vehicle time {start or 0.0:.3f} s; "
             f"window {json.dumps(result.metrics.get('window_s'))} s</p>")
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
    print(f"results in {out}/ ({page.name})")
    return EXIT_OK
