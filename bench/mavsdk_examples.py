"""MAVSDK's own example scripts, run unchanged but for their connection line, against ``tiltsitl serve``:
an outside check of "behaves like PX4 SITL to any MAVLink client" (issue 19, item 9). Not part of
``make test``: the whole run flies every example for its natural time (tens of minutes).

    python -m bench.mavsdk_examples --examples DIR [--only NAME ...] [--list] [--python PY] [--out BASE]
    python -m bench.mavsdk_examples --checkout GITDIR [--ref REF] [--subdir PATH] ...

The examples are not part of this project: point ``--examples`` at a directory of them (a checkout of
github mavlink/MAVSDK-Python ``examples/``, or mavlink/MAVSDK ``py/mavsdk/examples/``), or name a git
directory (``--checkout``, e.g. a bare clone) with the ``--ref`` and ``--subdir`` to extract them from.
Which scripts apply to this vehicle, with what arguments, for how long and judged by what:
``bench/mavsdk_example_specs.py``.

Each applicable example runs in a scratch copy of its directory, with a fresh ``tiltsitl serve`` on free
loopback ports, stopped after its natural run time times ``TIMEOUT_MARGIN``. The rewrite is mechanical
and the only change made to a script (``rewrite``):
- every string literal that is a whole MAVSDK connection URL (``udpin://0.0.0.0:14540``, ``udp://:14540``,
  ``serial:///dev/ttyACM0:57600``, ...) becomes ``udpin://127.0.0.1:PORT``, the port the server sends to;
  ``connect()`` without an address (MAVSDK-Python's default ``udp://:14540``) is given that URL;
- MAVSDK-Python (gRPC) scripts: their ``System(...)`` gets a free port for its ``mavsdk_server`` instead of
  50051 (so that runs never meet a server left over), and one that names an external ``mavsdk_server``
  (``mavsdk_server_address=...``) starts its own, as every other example does;
- MAVSDK-Python (gRPC) scripts run by an interpreter whose ``mavsdk`` is the native 4.x binding: their
  imports of ``mavsdk`` become ``mavsdk_grpc``, the one change MAVSDK's migration guide asks for
  (docs/en/python/migration.md in github mavlink/MAVSDK: ``pip install mavsdk-grpc``, "Nothing else in
  your code needs to change").

A run passes when the script exits 0 (or, for one that runs for ever, is still running at its end with no
traceback), printed what its spec expects, and the vehicle did what it flew for (climbed, was in the
modes, landed), seen by a pymavlink listener on a second endpoint of the server. The table (example,
applicable, result, time, first error line) is printed and written to BASE.json and BASE.md.
Exit code: 0 every applicable example passed, 1 some failed, 2 bad usage (no examples found, unknown
``--only`` name, a checkout that cannot be read).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from bench.mavsdk_example_specs import GRPC, NATIVE, RUN_DIR, URL, Spec, specs_for
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.launch import HOST, Sitl, SitlError, free_udp_port

TIMEOUT_MARGIN = 2.0      # a run may take this many times its natural time (a loaded 2-core machine)
CONNECT_S = 15.0          # plus this, for MAVSDK to start (mavsdk_server's start) and discover the vehicle
LAND_GRACE_S = 45.0       # after the script ends, the vehicle has this long to be disarmed (if it should be)
STOP_GRACE_S = 5.0        # SIGINT to the script's process group, then SIGKILL after this
HUNG_AFTER_TRACEBACK_S = 5.0   # a script that printed its traceback and is still there this long after is
                               # stuck on its way out (the gRPC wrapper's threads): stopped, not waited for
HUNG = -1                 # the exit code given to such a script
POLL_S = 0.2
TRACEBACK = "Traceback (most recent call last):"
PASS, FAIL, NOT_APPLICABLE = "pass", "FAIL", "n/a"

# --- the rewrite (pure) ---------------------------------------------------------------------------------

_URL_LITERAL = re.compile(r"""(?P<q>["'])(?:udpin|udpout|udp|tcpin|tcpout|tcp|serial)://[^"'\s]*(?P=q)""")
_BARE_CONNECT = re.compile(r"\.connect\(\s*\)")
_SYSTEM_CALL = re.compile(r"\bSystem\((?P<args>[^()]*)\)")
_SERVER_ADDRESS = re.compile(r"\s*mavsdk_server_address\s*=\s*[^,)]*,?")
_PORT_ARG = re.compile(r"\bport\s*=\s*\d+")
_IMPORT = re.compile(r"^(?P<indent>[ \t]*)(?P<kw>from|import)[ \t]+mavsdk(?P<rest>\.[\w.]+|\b)(?![\w])",
                     re.MULTILINE)


def flavour(source: str) -> str:
    """GRPC for a MAVSDK-Python (gRPC wrapper, mavsdk < 4) script, NATIVE for the native binding."""
    if re.search(r"\bMavsdk\(|mavsdk\.asyncio|aiomavsdk|from mavsdk import .*\bMavsdk\b", source):
        return NATIVE
    return GRPC


def _system_with_port(match: re.Match, grpc_port: int) -> str:
    args = _SERVER_ADDRESS.sub("", match.group("args")).strip().strip(",").strip()
    if _PORT_ARG.search(args):
        args = _PORT_ARG.sub(f"port={grpc_port}", args)
    else:
        args = f"{args}, port={grpc_port}" if args else f"port={grpc_port}"
    return f"System({args})"


def _grpc_import(match: re.Match) -> str:
    indent, kw, rest = match.group("indent"), match.group("kw"), match.group("rest")
    if kw == "import" and not rest:
        return f"{indent}import mavsdk_grpc as mavsdk"
    return f"{indent}{kw} mavsdk_grpc{rest}"


def rewrite(source: str, url: str, grpc_port: int | None = None, grpc_import: bool = False) -> tuple[str, list[str]]:
    """``source`` with its connection line(s) pointed at ``url`` (see the module's docstring), and the list
    of what was changed (one entry per kind of change, with its count)."""
    changes: list[str] = []
    out, n = _URL_LITERAL.subn(lambda m: f"{m.group('q')}{url}{m.group('q')}", source)
    if n:
        changes.append(f"{n} connection URL(s) -> {url}")
    out, n = _BARE_CONNECT.subn(f'.connect(system_address="{url}")', out)
    if n:
        changes.append(f"{n} connect() -> connect({url})")
    if flavour(source) == GRPC and grpc_port is not None:
        out, n = _SYSTEM_CALL.subn(lambda m: _system_with_port(m, grpc_port), out)
        if n:
            changes.append(f"{n} System(...) -> mavsdk_server on port {grpc_port}")
    if flavour(source) == GRPC and grpc_import:
        out, n = _IMPORT.subn(_grpc_import, out)
        if n:
            changes.append(f"{n} import(s) mavsdk -> mavsdk_grpc")
    return out, changes


def arguments(spec: Spec, url: str, run_dir: Path, args: tuple[str, ...] | None = None) -> list[str]:
    """The script's arguments (or ``args``, the server's) with the placeholders filled in."""
    return [a.replace(URL, url).replace(RUN_DIR, str(run_dir)) for a in (spec.args if args is None else args)]


# --- judging (pure) ------------------------------------------------------------------------------------

_ERROR_WORDS = re.compile(r"(?i)\b(error|failed|failure|denied|unsupported|rejected|timeout|timed out|refused)\b")


_ANSI_COLOUR = re.compile(r"\x1b\[[0-9;]*m")   # MAVSDK colours its log lines
_REPR = re.compile(r"<[\w.]+ object at 0x[0-9a-f]+>")   # a Python object in an error line says nothing


def first_error(stdout: str, stderr: str) -> str:
    """The line that says what went wrong first: a traceback's exception line, else the first line of
    either stream with an error word in it; '' if none. Object reprs in it are shortened to <...>."""
    return _REPR.sub("<...>", _first_error(stdout, stderr))


def _first_error(stdout: str, stderr: str) -> str:
    stdout, stderr = _ANSI_COLOUR.sub("", stdout), _ANSI_COLOUR.sub("", stderr)
    lines = stderr.splitlines()
    if TRACEBACK in lines:
        start = lines.index(TRACEBACK)
        for line in lines[start + 1:]:
            if line and not line.startswith((" ", "\t", "Traceback")):
                return line.strip()
    for line in stdout.splitlines() + lines:
        if _ERROR_WORDS.search(line):
            return line.strip()
    return ""


@dataclass
class VehicleState:
    """What the listener saw of the vehicle while (and just after) the example ran."""

    max_climb_m: float = 0.0          # highest GLOBAL_POSITION_INT.relative_alt
    armed_ever: bool = False
    armed: bool = False               # at the last HEARTBEAT
    modes: list[str] = field(default_factory=list)   # in the order first seen
    time_boot_ms: int = 0             # the vehicle's clock at the last message
    heartbeats: int = 0
    warnings: list[str] = field(default_factory=list)   # STATUSTEXTs of severity WARNING or worse, the first few


def judge(spec: Spec, exit_code: int | None, timed_out: bool, stdout: str, stderr: str,
          state: VehicleState, landed: bool) -> tuple[str, str]:
    """(PASS or FAIL, why): the exit code (``None``: still running when stopped), the expected output,
    the vehicle's climb, modes and landing."""
    error = first_error(stdout, stderr)
    if spec.runs_forever:
        if exit_code is not None:
            return FAIL, error or f"exited with {exit_code} before its {spec.flight_s:g} s"
    elif timed_out:
        return FAIL, f"still running after {spec.flight_s * TIMEOUT_MARGIN + CONNECT_S:g} s" + (
            f"; {error}" if error else "")
    elif exit_code != 0:
        return FAIL, error or f"exit code {exit_code}"
    if TRACEBACK in stderr:
        return FAIL, error
    missing = [p for p in spec.expect if not re.search(p, stdout)]
    if missing:
        return FAIL, f"output lacks /{missing[0]}/" + (f"; {error}" if error else "")
    if spec.climb_m is not None and state.max_climb_m < spec.climb_m:
        return FAIL, f"climbed {state.max_climb_m:.1f} m, expected {spec.climb_m:g} m" + (
            f"; {error}" if error else "")
    absent = [m for m in spec.modes if m not in state.modes]
    if absent:
        return FAIL, f"never in {absent[0]} (modes seen: {', '.join(state.modes)})" + (f"; {error}" if error else "")
    if spec.lands and not landed:
        return FAIL, f"still armed {LAND_GRACE_S:g} s after the example ended" + (f"; {error}" if error else "")
    return PASS, ""


def copies_differ(spec: Spec, run_dir: Path) -> str:
    """Why the files the example wrote are not the copies ``spec.copies`` asks for ("" when they are)."""
    for pattern, name in spec.copies.items():
        written = sorted(run_dir.glob(pattern))
        if not written:
            return f"wrote no {pattern}"
        for path in written:
            if path.read_bytes() != (run_dir / name).read_bytes():
                return f"{path.name} differs from {name}"
    return ""


# --- the table (pure) ----------------------------------------------------------------------------------

@dataclass
class Row:
    example: str
    applicable: bool
    result: str
    time_s: float | None = None
    error: str = ""                  # the first error line, or why the example does not apply
    changes: list[str] = field(default_factory=list)
    vehicle: dict | None = None
    stdout_tail: str = ""


def table(rows: list[Row]) -> str:
    """Fixed-width text: example, applicable?, result, time, first error line (or why not applicable)."""
    head = ("example", "applicable", "result", "time_s", "first error line / why not applicable")
    body = [(r.example, "yes" if r.applicable else "no", r.result, "" if r.time_s is None else f"{r.time_s:.1f}",
             r.error) for r in rows]
    widths = [max(len(c) for c in col) for col in zip(head, *body)][:4]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths) + "  {}"
    lines = [fmt.format(*head), fmt.format(*("-" * w for w in widths), "-" * 10)]
    lines += [fmt.format(*r) for r in body]
    return "\n".join(lines + [summary(rows)])


def summary(rows: list[Row]) -> str:
    applicable = [r for r in rows if r.applicable]
    passed = sum(r.result == PASS for r in applicable)
    return f"{passed} of {len(applicable)} applicable examples passed ({len(rows) - len(applicable)} not applicable)"


def markdown(rows: list[Row], title: str) -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|").replace("\n", " ")

    lines = [f"# {title}", "", "| example | applicable | result | time (s) | first error line / why not applicable |",
             "| --- | --- | --- | --- | --- |"]
    lines += [f"| {cell(r.example)} | {'yes' if r.applicable else 'no'} | {r.result} | "
              f"{'' if r.time_s is None else f'{r.time_s:.1f}'} | {cell(r.error)} |" for r in rows]
    return "\n".join(lines + ["", summary(rows), ""])


def write(rows: list[Row], base: Path, title: str) -> tuple[Path, Path]:
    base.parent.mkdir(parents=True, exist_ok=True)
    js, md = base.with_suffix(".json"), base.with_suffix(".md")
    js.write_text(json.dumps({"title": title, "summary": summary(rows), "rows": [asdict(r) for r in rows]},
                             indent=2) + "\n")
    md.write_text(markdown(rows, title))
    return js, md


# --- finding the examples --------------------------------------------------------------------------------

def find_scripts(examples: Path) -> dict[str, Path]:
    """Every example script under ``examples`` by its path without ``.py`` (``mission``, ``asyncio/mission``)."""
    return {p.relative_to(examples).with_suffix("").as_posix(): p
            for p in sorted(examples.rglob("*.py")) if "__pycache__" not in p.parts}


def extract(checkout: Path, ref: str, subdir: str, into: Path) -> Path:
    """``subdir`` of ``ref`` in the git directory ``checkout`` (bare or not), written under ``into``."""
    archive = subprocess.run(["git", f"--git-dir={_git_dir(checkout)}", "archive", "--format=tar", ref, subdir],
                             capture_output=True, check=False)
    if archive.returncode != 0:
        raise ValueError(archive.stderr.decode(errors="replace").strip() or f"git archive {ref} {subdir} failed")
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into / subdir


def _git_dir(checkout: Path) -> Path:
    return checkout / ".git" if (checkout / ".git").exists() else checkout


# --- running one example -----------------------------------------------------------------------------------

def free_tcp_port(host: str = HOST) -> int:
    """A TCP port nobody on ``host`` uses right now (for a gRPC example's mavsdk_server)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


WARNING = 4          # MAV_SEVERITY_WARNING
MAX_WARNINGS = 20
SHOWN_WARNINGS = 3   # in the table's error column
SUB_POSCTL_ORBIT = 1   # PX4 src/modules/commander/px4_custom_mode.h: PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT


def mode_name(custom_mode: int) -> str:
    """A PX4 custom_mode named as a client names it (pymavlink's interpret_px4_mode, as MAVProxy shows it),
    with PX4's orbit told apart from POSCTL."""
    from pymavlink import mavutil  # loaded when a run flies, not for --help or --list

    name = mavutil.interpret_px4_mode(0, custom_mode)
    return f"{name}.ORBIT" if name == "POSCTL" and custom_mode >> 24 == SUB_POSCTL_ORBIT else name


class Listener:
    """The vehicle's state from a second endpoint of the server (a pymavlink listener on a thread)."""

    def __init__(self, port: int):
        from pymavlink import mavutil  # the runner's own dependencies, loaded when it flies

        from bench.harness import joined_statustexts  # it loads the core: only when a run flies, not for --list

        self._joined = joined_statustexts

        self.link = mavutil.mavlink_connection(f"udpin:{HOST}:{port}", source_system=254)
        self.state = VehicleState()
        self._texts: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        s = self.state
        while not self._stop.is_set():
            m = self.link.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_srcComponent() != 1:
                continue
            if hasattr(m, "time_boot_ms"):
                s.time_boot_ms = m.time_boot_ms
            kind = m.get_type()
            if kind == "HEARTBEAT":
                s.heartbeats += 1
                s.armed = bool(m.base_mode & 128)   # MAV_MODE_FLAG_SAFETY_ARMED
                s.armed_ever |= s.armed
                name = mode_name(m.custom_mode)
                if name not in s.modes:
                    s.modes.append(name)
            elif kind == "GLOBAL_POSITION_INT":
                s.max_climb_m = max(s.max_climb_m, m.relative_alt / 1000.0)
            elif kind == "STATUSTEXT" and m.severity <= WARNING and len(self._texts) < MAX_WARNINGS * 4:
                self._texts.append(m)
                s.warnings = self._joined(self._texts)[:MAX_WARNINGS]   # a long text comes in chunks

    def wait_disarmed(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self.state.armed:
                return True
            time.sleep(0.1)
        return not self.state.armed

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.link.close()


def _stop_group(proc: subprocess.Popen) -> None:
    """End the example and what it started (mavsdk_server) by its process group: SIGINT as Ctrl-C would
    (MAVSDK-Python then stops its server at exit), SIGKILL if it is still there after STOP_GRACE_S."""
    for sig in (signal.SIGINT, signal.SIGKILL):
        if not _signal_group(proc.pid, sig):
            return
        try:
            proc.wait(timeout=STOP_GRACE_S)
            break
        except subprocess.TimeoutExpired:
            continue
    _signal_group(proc.pid, signal.SIGKILL)   # whatever it left behind in its group


def _signal_group(pgid: int, sig: int) -> bool:
    try:
        os.killpg(pgid, sig)
        return True
    except ProcessLookupError:   # the group is gone already
        return False


def run_one(spec: Spec, script: Path, examples: Path, python: str, grpc_import: bool, speed: float,
            keep: Path | None) -> Row:
    """Fly ``spec`` once: a scratch copy of the examples, the rewritten script, a fresh server, a listener."""
    vehicle_port, listen_port, grpc_port = free_udp_port(), free_udp_port(), free_tcp_port()
    url = f"udpin://{HOST}:{vehicle_port}"
    scratch = Path(tempfile.mkdtemp(prefix="mavsdk-example-"))
    try:
        copy = scratch / "examples"
        shutil.copytree(examples, copy, ignore=shutil.ignore_patterns("__pycache__", ".git"))
        target = copy / script.relative_to(examples)
        source, changes = rewrite(script.read_text(), url, grpc_port, grpc_import)
        target.write_text(source)
        for name, text in spec.files.items():
            (target.parent / name).parent.mkdir(parents=True, exist_ok=True)
            (target.parent / name).write_text(text)
        listener = Listener(listen_port)
        t0 = time.monotonic()
        try:
            with Sitl("--endpoint", f"udpout:{HOST}:{vehicle_port}", "--endpoint", f"udpout:{HOST}:{listen_port}",
                      "--speed", f"{speed:g}", *arguments(spec, url, target.parent, spec.server_args),
                      console_path=scratch / "server.log") as srv:
                row = _fly(spec, target, python, url, changes, listener, t0, srv)
        except SitlError as e:
            row = Row(spec.row, True, FAIL, time.monotonic() - t0, f"server: {str(e).splitlines()[0]}", changes)
        finally:
            listener.close()
        return row
    finally:
        if keep is not None:
            dest = keep / spec.row.replace("/", "_")
            shutil.rmtree(dest, ignore_errors=True)
            shutil.copytree(scratch, dest)
        shutil.rmtree(scratch, ignore_errors=True)


def _wait(proc: subprocess.Popen, limit_s: float, err: Path) -> tuple[int | None, bool]:
    """(exit code, timed out) of the example: None and True when still running after ``limit_s``; HUNG when
    it printed a traceback and did not exit within HUNG_AFTER_TRACEBACK_S of it."""
    deadline, traceback_at = time.monotonic() + limit_s, None
    while (code := proc.poll()) is None:
        now = time.monotonic()
        if now >= deadline:
            return None, True
        if traceback_at is None and TRACEBACK in err.read_text(errors="replace"):
            traceback_at = now
        if traceback_at is not None and now - traceback_at > HUNG_AFTER_TRACEBACK_S:
            return HUNG, False
        time.sleep(POLL_S)
    return code, False


def server_events(console: list[str]) -> list[str]:
    """The server's timestamped console lines ("[  2.024] mission item 2: ... refused"): what it refused
    in answer to the example, which a STATUSTEXT told only the example, not the listener."""
    return [line.strip() for line in console if line.lstrip().startswith("[")][:MAX_WARNINGS]


def _fly(spec: Spec, target: Path, python: str, url: str, changes: list[str], listener: Listener, t0: float,
         srv: Sitl) -> Row:
    run_dir = target.parent
    limit_s = spec.flight_s if spec.runs_forever else spec.flight_s * TIMEOUT_MARGIN + CONNECT_S
    out, err = run_dir / "stdout.txt", run_dir / "stderr.txt"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("PYTHONPATH", None)   # the example sees only its own interpreter's packages, as a user's would
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen([python, target.name, *arguments(spec, url, run_dir)], cwd=run_dir,
                                stdin=subprocess.DEVNULL, stdout=fo, stderr=fe, env=env, start_new_session=True)
        try:
            exit_code, timed_out = _wait(proc, limit_s, err)
            # what it printed by itself: stopping it below prints a KeyboardInterrupt traceback
            stdout, stderr = out.read_text(errors="replace"), err.read_text(errors="replace")
        finally:   # also when the runner itself is interrupted
            _stop_group(proc)
    elapsed = time.monotonic() - t0
    landed = listener.wait_disarmed(LAND_GRACE_S) if spec.lands else False
    result, why = judge(spec, exit_code, timed_out, stdout, stderr, listener.state, landed)
    if result == PASS and copies_differ(spec, run_dir):
        result, why = FAIL, copies_differ(spec, run_dir)
    said = listener.state.warnings or server_events(srv.lines)
    if result == FAIL and said:   # what the vehicle refused, in its own words
        why += f" [vehicle: {' | '.join(dict.fromkeys(said[:SHOWN_WARNINGS]))}]"
    vehicle = asdict(listener.state) | {"server": server_events(srv.lines)}
    return Row(spec.row, True, result, elapsed, why, changes, vehicle,
               "\n".join(stdout.splitlines()[-15:]))


# --- the command line ----------------------------------------------------------------------------------------

def _has_grpc_wrapper(python: str) -> tuple[bool, bool]:
    """(its ``mavsdk`` is the gRPC wrapper, it has ``mavsdk_grpc``) for the interpreter ``python``."""
    probe = ("import importlib.util as u, importlib.metadata as m\n"
             "try: v = int(m.version('mavsdk').split('.')[0])\nexcept Exception: v = 0\n"
             "print(0 < v < 4, u.find_spec('mavsdk_grpc') is not None)")
    r = subprocess.run([python, "-c", probe], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": ""})
    if r.returncode != 0:
        raise ValueError(f"{python} does not run: {r.stderr.strip()}")
    old, new = r.stdout.split()
    return old == "True", new == "True"


def plan(scripts: dict[str, Path], only: list[str]) -> list[tuple[Spec, Path | None, str]]:
    """(spec, script path or None if missing, flavour) for every run, in the order of the scripts."""
    runs = []
    for name, path in scripts.items():
        fl = flavour(path.read_text(errors="replace"))
        runs += [(s, path, fl) for s in specs_for(name, fl)]
    if only:
        unknown = [o for o in only if not any(o in (s.row, s.script) for s, _, _ in runs)]
        if unknown:
            raise ValueError(f"no example named {', '.join(unknown)}; --list shows them")
        runs = [r for r in runs if any(o in (r[0].row, r[0].script) for o in only)]
    return runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.mavsdk_examples", description=__doc__.splitlines()[0],
                                 epilog="Exit code: 0 all applicable examples passed, 1 some failed, 2 bad usage.")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--examples", type=Path, metavar="DIR", help="a directory of example scripts")
    src.add_argument("--checkout", type=Path, metavar="GITDIR", help="a git directory to extract them from")
    ap.add_argument("--ref", default="HEAD", help="with --checkout: tag, branch or commit (default: %(default)s)")
    ap.add_argument("--subdir", default="examples", help="with --checkout: the examples' path (default: %(default)s)")
    ap.add_argument("--only", action="append", default=[], metavar="NAME", help="run only this example (repeatable)")
    ap.add_argument("--list", action="store_true", help="list the examples, applicable or not and why; run none")
    ap.add_argument("--python", default=sys.executable,
                    help="the interpreter that runs the examples (default: this one); for MAVSDK-Python's gRPC "
                         "examples one with mavsdk<4 or mavsdk-grpc")
    ap.add_argument("--speed", type=float, default=1.0,
                    help="the server's --speed (default 1: the examples sleep in wall time)")
    ap.add_argument("--out", type=Path, default=Path("out/mavsdk_examples"),
                    help="write the table to OUT.json and OUT.md (default: %(default)s)")
    ap.add_argument("--keep", type=Path, metavar="DIR", help="keep each run's directory (script, output, server log)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mavsdk-examples-") as tmp:
        try:
            examples = (extract(args.checkout, args.ref, args.subdir, Path(tmp)) if args.checkout
                        else args.examples)
            if not examples.is_dir():
                raise ValueError(f"{examples} is not a directory")
            scripts = find_scripts(examples)
            if not scripts:
                raise ValueError(f"no *.py example scripts under {examples}")
            runs = plan(scripts, args.only)
            grpc_is_mavsdk, has_grpc = (False, False) if args.list else _has_grpc_wrapper(args.python)
        except ValueError as e:
            print(f"mavsdk_examples: {e}", file=sys.stderr)
            return EXIT_USAGE
        if args.list:
            for spec, _, fl in runs:
                print(f"{spec.row:40s} {fl:6s} " + ("applicable" if spec.applicable else f"n/a: {spec.why_not}"))
            return EXIT_OK
        rows = []
        for spec, path, fl in runs:
            if not spec.applicable:
                rows.append(Row(spec.row, False, NOT_APPLICABLE, None, spec.why_not))
            elif fl == GRPC and not (grpc_is_mavsdk or has_grpc):
                rows.append(Row(spec.row, True, FAIL, None,
                                f"{args.python} has neither mavsdk<4 nor mavsdk-grpc for this gRPC example"))
            else:
                print(f"mavsdk_examples: {spec.row} ...", file=sys.stderr, flush=True)
                rows.append(run_one(spec, path, examples, args.python, fl == GRPC and not grpc_is_mavsdk,
                                    args.speed, args.keep))
                print(f"mavsdk_examples: {spec.row}: {rows[-1].result} {rows[-1].error}", file=sys.stderr,
                      flush=True)
    title = f"MAVSDK examples from {args.checkout or args.examples}" + (f" at {args.ref}" if args.checkout else "")
    print(table(rows))
    js, md = write(rows, args.out, title)
    print(f"wrote {js} and {md}")
    return EXIT_OK if all(r.result == PASS for r in rows if r.applicable) else EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
