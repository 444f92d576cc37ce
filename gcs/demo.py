"""The demo: every paper mission headless and flown over MAVLink, one HTML report.

``python -m gcs.demo [--speed 10] [--out out]``: simulates the missions headless (the runner of
``tiltsitl simulate``), starts ``tiltsitl serve --lockstep`` in the background at ``--speed``, flies the same
missions with ``tilt-gcs fly --lockstep``'s Flight (each run holds the SITL's clock: it equals its headless
twin at any load; ``--no-lockstep`` flies on the wall clock), writes ``OUT/report.html`` (every figure, one table:
ESO-PD against PID, flown against headless) and stops the SITL, also when a step fails or on Ctrl-C.
``--headless-only`` stops after the first stage (no SITL, no flights). The missions are the shipped
ones, by name, so the demo runs from any folder once the package is installed.
Exit code 0 when every mission flew, 1 otherwise; 2 for a mission that cannot be read.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from gcs import compare, report
from gcs.fly import Flight, FlyOptions
from gcs.link import Link, LinkError
from tiltsitl import runner
from tiltsitl.analysis import animation
from tiltsitl.analysis import results as analysis
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.base.tomlfile import FileError
from tiltsitl.launch import HOST, Sitl, SitlError, free_udp_port
from tiltsitl.reference import mission as mission_mod

# the example controllers compared with the built-in ones (docs/controllers.md), where the source tree has them
EXAMPLE_CONTROLLERS = [str(p) for p in (Path(__file__).resolve().parent.parent / "examples" / "controllers" / n
                                        for n in ("se3.py", "lqr.py")) if p.is_file()]
PAPER_MISSIONS = ("gain_k", "gain_kp", "gain_kd", "case_a", "case_b", "case_c", "case_d")   # shipped, by name
DEFAULT_SPEED = 10.0
OFFBOARD_LOSS_WALL_S = 0.5   # the SITL's setpoint-loss failsafe (COM_OF_LOSS_T), in wall seconds at any speed

# Metrics compared in the agreement table: (key, title, format)
AGREEMENT = (("position_rms_m", "|d pos rms| (m)", "{:.1e}"), ("position_max_m", "|d pos max| (m)", "{:.1e}"),
             ("attitude_rms_deg", "|d att rms| (deg)", "{:.1e}"), ("attitude_max_deg", "|d att max| (deg)", "{:.1e}"),
             ("settling_time_s", "|d settling| (s)", "{:.3f}"))


def sitl(speed: float, port: int, console_path: Path, lockstep: bool = True) -> Sitl:
    """``tiltsitl serve`` sending to udpin:HOST:port, its console to ``console_path`` (the project's
    launcher: ready before the flights start, stopped by SIGTERM, its exit code checked), with its lockstep
    clock (each flight holds it: its runs equal their headless twins at any load). Its setpoint-loss
    failsafe is scaled with the speed (1 s of simulation is 0.1 s of wall clock at x10: a busy machine
    would trip it, between the runs and without lockstep)."""
    loss_s = max(1.0, OFFBOARD_LOSS_WALL_S * speed)
    return Sitl("--speed", f"{speed:g}", "--endpoint", f"udpout:{HOST}:{port}", "--param", f"COM_OF_LOSS_T={loss_s:g}",
                *(("--lockstep",) if lockstep else ()), console_path=console_path)


def headless(missions: list, out: Path) -> dict[str, report.MissionEntry]:
    """Every mission headless, each run with its stability certificate (in its metrics); the first run of
    each mission also as an animation of the vehicle (one GIF per mission keeps the demo's time: each
    takes a few seconds)."""
    entries = {}
    for m in missions:
        mdir = out / "headless" / m.name
        results = runner.execute(m, mdir)
        entry = report.MissionEntry(m.name, m.description, [report.RunEntry(m.name, r.name) for r in results])
        for e, r in zip(entry.runs, results):
            e.metrics["headless"], e.figures["headless"] = r.metrics, r.figures
        entry.overlays["headless"] = sorted(mdir.glob("overlay_*.png"))
        first = results[0]
        entry.overlays["headless"].append(animation.animate(first.flight, m.airframe,
                                                            mdir / "vehicle.gif", f"{m.name} / {first.name}"))
        entries[m.name] = entry
    return entries


def flown(missions: list, entries: dict[str, report.MissionEntry], out: Path, url: str,
          options: FlyOptions) -> bool:
    ok = True
    with Link.open(url) as link:
        for m in missions:
            mdir = out / "flown" / m.name
            entry = entries[m.name]
            try:
                results = Flight(link, m, mdir, options).fly()
            except LinkError as e:
                entry.errors["flown"] = str(e)
                print(f"\n{m.name}: flight failed: {e}", file=sys.stderr)
                ok = False
                continue
            by_name = {e.run: e for e in entry.runs}
            for r in results:
                e = by_name[r.name]
                e.metrics["flown"], e.figures["flown"] = r.metrics, r.analysis.figures
                e.info["flown"] = {"start": r.start, "latency_s": r.latency_s, "lead_s": r.lead_s, "wall_s": r.wall_s}
            entry.overlays["flown"] = sorted(mdir.glob("overlay_*.png"))
    return ok


def agreement_rows(entries: list[report.MissionEntry]) -> list[list[str]]:
    """Per run flown and headless: |flown - headless| of each AGREEMENT metric, how the run started,
    the measured latency (ms). The first row holds the titles."""
    rows = [["run", *(t for _, t, _ in AGREEMENT), "start", "latency (ms)"]]
    for m in entries:
        for r in m.runs:
            h, f = r.metrics.get("headless"), r.metrics.get("flown")
            if not (h and f):
                continue
            cells = ["-" if h.get(key) is None or f.get(key) is None else fmt.format(abs(f[key] - h[key]))
                     for key, _, fmt in AGREEMENT]
            info = r.info.get("flown", {})
            lat = info.get("latency_s")
            rows.append([f"{m.name}/{r.run}", *cells, info.get("start", ""), "-" if lat is None else f"{lat * 1e3:.0f}"])
    return rows


def agreement_html(rows: list[list[str]]) -> str:
    head, *body = rows
    lines = ["<tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr>"]
    lines += ["<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in body]
    return "<table>\n" + "\n".join(lines) + "\n</table>"


def agreement_text(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--speed", type=float, default=DEFAULT_SPEED, help="SITL speed factor (default: %(default)g)")
    p.add_argument("--out", default="out", help="output folder (default: %(default)s)")
    p.add_argument("--port", type=int, help="UDP port the SITL sends to (default: a free one)")
    p.add_argument("--mission", action="append", metavar="NAME|FILE",
                   help=f"a shipped mission's name or a mission file, repeatable (default: {' '.join(PAPER_MISSIONS)})")
    p.add_argument("--headless-only", action="store_true",
                   help="only the first stage: the headless runs and their report, no SITL and no flights")
    p.add_argument("--controller", action="append", metavar="SPEC",
                   help="a user controller to compare with ESO-PD and PID on the paper's cases, repeatable "
                        "(default: the examples' SE(3) and LQR laws)")
    p.add_argument("--no-lockstep", action="store_true",
                   help="fly on the wall clock (x --speed) instead of holding the SITL's lockstep clock: the flown "
                        "runs then depend on the machine's load")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        missions = [mission_mod.load(mission_mod.resolve(name)) for name in (args.mission or PAPER_MISSIONS)]
    except (FileError, ValueError) as e:
        print(f"gcs.demo: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    wall0 = time.monotonic()
    print("== headless", file=sys.stderr)
    entries = headless(missions, out)
    wall_headless = time.monotonic() - wall0
    ok = True
    if not args.headless_only:
        port = args.port or free_udp_port()
        lockstep = not args.no_lockstep
        print(f"== flown: tiltsitl serve --speed {args.speed:g}{' --lockstep' if lockstep else ''} -> udpin:{HOST}:{port}",
              file=sys.stderr)
        server = sitl(args.speed, port, out / "sitl.log", lockstep)
        try:
            server.start()
        except SitlError as e:
            print(f"gcs.demo: error: {e}", file=sys.stderr)
            return EXIT_FAILURE
        try:
            ok = flown(missions, entries, out, f"udpin:{HOST}:{port}", FlyOptions(lockstep=lockstep))
        finally:
            server.stop()
        try:
            server.check()
        except SitlError as e:  # the flights may have gone well, but a SITL that crashed on its way out is a failure
            print(f"gcs.demo: error: {e}", file=sys.stderr)
            ok = False
    wall_total = time.monotonic() - wall0
    agreement = agreement_rows(list(entries.values()))
    how = "" if args.no_lockstep else " --lockstep"
    flown_text = ("" if args.headless_only else
                  f" Flown: <code>tilt-gcs fly{how}</code> against <code>tiltsitl serve --speed {args.speed:g}{how}</code>"
                  f" over UDP ({wall_total - wall_headless:.0f} s).")
    try:
        tables = compare.compare([c for c in compare.SCENARIOS if c in (args.mission or PAPER_MISSIONS)],
                                 args.controller or EXAMPLE_CONTROLLERS)
    except ValueError as e:   # a controller that cannot fly: the report goes without the comparison
        print(f"gcs.demo: error: {e}", file=sys.stderr)
        tables, ok = {}, False
    intro = (f"<p>Headless: <code>tiltsitl simulate</code> ({wall_headless:.0f} s).{flown_text} "
             f"Case c compares ESO-PD (eso) with the PID baseline (pid).</p>"
             + ("" if args.headless_only else f"<h2>Agreement: flown against headless</h2>\n{agreement_html(agreement)}")
             + (f"<h2>Controllers (docs/controllers.md), headless</h2>\n{compare.html(tables)}" if tables else ""))
    page = report.write_page(out / "report.html", "tiltsitl demo: the paper's missions, headless and flown", intro,
                             list(entries.values()))
    rows = [(f"{m.name}/{r.run} {src}", r.metrics[src]) for m in entries.values() for r in m.runs
            for src in report.SOURCES if src in r.metrics]
    print(analysis.summary_table(rows))
    if not args.headless_only:
        print("\nflown against headless:\n" + agreement_text(agreement))
    if tables:
        print("\ncontrollers, headless:\n" + compare.markdown(tables))
    print(f"report: {page} ({wall_total:.0f} s)")
    return EXIT_OK if ok else EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
