"""tilt-gcs against the real ``tiltsitl serve`` over UDP on 127.0.0.1 (free ports per test): case c flown
in lockstep, equal to its headless twin, and its metrics, a pymavlink-recorded log judged the same, and
the failures: no vehicle, no lockstep on the server, a refused parameter, the link lost mid-flight, Ctrl-C."""

import io
import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sitl_support import SIGINT_IGNORED, Server, free_udp_port

from gcs.link import LINK_LOST_S
from tiltsitl import runner
from tiltsitl.analysis import flightlog, metrics
from tiltsitl.analysis import results as analysis
from tiltsitl.reference import mission as mission_mod

pytestmark = pytest.mark.slow(45)  # about 45 s on an idle machine: started early in a parallel run

SPEED = "10"
SITL_OPTIONS = ("--speed", SPEED, "--param", "COM_OF_LOSS_T=5")  # 0.5 s of wall clock before a failsafe
ROOT = Path(__file__).resolve().parents[2]
CASE_C, CASE_A = str(ROOT / "mission" / "case_c.toml"), str(ROOT / "mission" / "case_a.toml")
SETTLED_S = 5.0
LOCKSTEP_FLIGHT_S = 900.0   # wall bound of a lockstep flight: it runs at the machine's pace (minutes when it is loaded)

# A passive pymavlink logger writing mavutil's .tlog records (what ``setup_logfile`` makes mavfile.recv_msg
# write; mavutil's UDP class overrides recv_msg without that step, so the two lines are spelt out here).
LOGGER = """
import signal, socket, struct, sys, time
from pymavlink import mavutil
c = mavutil.mavlink_connection(sys.argv[1])
c.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
log = open(sys.argv[2], "wb")
def stop(*_):
    log.close()
    sys.exit(0)
signal.signal(signal.SIGTERM, stop)
print("ready", flush=True)
while True:
    m = c.recv_msg()
    if m is None:
        c.select(0.05)
    elif m.get_type() != "BAD_DATA":
        log.write(struct.pack(">Q", int(time.time() * 1.0e6) & ~3) + m.get_msgbuf())
"""


def gcs(*args: str, python=(sys.executable,), **kw) -> subprocess.Popen:
    return subprocess.Popen([*python, "-m", "gcs.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def finish(proc: subprocess.Popen, timeout_s: float = 120.0) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout_s)
    return proc.returncode, out, err


def flown_run(run_dir: Path):
    """(mission-time flight, metrics.json) of one flown run folder."""
    m = json.loads((run_dir / "metrics.json").read_text())
    info = m["run_info"]
    flight = analysis.mission_flight(flightlog.read_tlog(run_dir / "flight.tlog"), info["mission_start_s"],
                                     info["duration_s"])
    return flight, m


def max_errors_after(flight, t_s: float) -> tuple[float, float]:
    after = flight.time_s >= t_s
    return (float(np.nanmax(metrics.position_error_m(flight)[after])),
            math.degrees(float(np.nanmax(metrics.attitude_error(flight)[after]))))


def numbers(m: dict) -> dict:
    return {k: v for k, v in m.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def rows_by_time_ms(flight, start_s: float = 0.0) -> dict[int, np.ndarray]:
    """LOCAL_POSITION_NED positions of a flight by their mission time (ms after ``start_s``)."""
    ms = np.round((flight.time_s - start_s) * 1e3).astype(int)
    return dict(zip(ms.tolist(), flight.pos_ned_m))


def test_case_c_flown_in_lockstep_equals_its_headless_twin_and_a_pymavlink_log_gives_the_same_metrics(tmp_path):
    gcs_port, log_port = free_udp_port(), free_udp_port()
    foreign = tmp_path / "pymavlink.tlog"
    logger = subprocess.Popen([sys.executable, "-c", LOGGER, f"udpin:127.0.0.1:{log_port}", str(foreign)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert logger.stdout.readline().strip() == "ready"
        with Server("--lockstep", "--endpoint", f"udpout:127.0.0.1:{gcs_port}",
                    "--endpoint", f"udpout:127.0.0.1:{log_port}", *SITL_OPTIONS) as srv:
            rc, out, err = finish(gcs("fly", CASE_C, "--lockstep", "--connect", f"udpin:127.0.0.1:{gcs_port}",
                                      "--out", str(tmp_path / "flown"), "--no-plots"), LOCKSTEP_FLIGHT_S)
            assert rc == 0, err + srv.console()
    finally:
        logger.terminate()
        logger.wait(10)
    assert "case_c/eso" in out and "case_c/pid" in out

    # every LOCAL_POSITION_NED row of the headless twins (tiltsitl simulate) is flown, at its mission time, equal
    mission = mission_mod.load(CASE_C)
    runner.execute(mission, tmp_path / "headless", plots=False, progress=io.StringIO())
    for run in ("eso", "pid"):
        flight, m = flown_run(tmp_path / "flown" / run)
        whole = flightlog.read_tlog(tmp_path / "flown" / run / "flight.tlog")
        flown = rows_by_time_ms(whole, m["run_info"]["mission_start_s"])
        twin = rows_by_time_ms(flightlog.read_tlog(tmp_path / "headless" / run / "flight.tlog"))
        assert len(twin) == 1000 and set(twin) <= set(flown), sorted(set(twin) - set(flown))[:5]
        worst = max(float(np.abs(flown[t] - p).max()) for t, p in twin.items())
        assert worst <= 1e-12, (run, worst)
        assert flight.time_s[0] == 0.0   # the reset's sample is mission time 0, as a headless log's first row
    eso, eso_metrics = flown_run(tmp_path / "flown" / "eso")
    pid, _ = flown_run(tmp_path / "flown" / "pid")
    eso_pos, eso_att = max_errors_after(eso, SETTLED_S)
    pid_pos, pid_att = max_errors_after(pid, SETTLED_S)
    assert eso_pos < 0.01 and eso_att < 1.0, (eso_pos, eso_att)
    assert pid_pos > 5 * eso_pos and pid_att > 5 * eso_att, (pid_pos, pid_att, eso_pos, eso_att)

    # the same run judged from the log a plain pymavlink logger recorded on another endpoint
    start = eso_metrics["run_info"]["mission_start_s"]
    rc, _, err = finish(gcs("report", str(foreign), "--out", str(tmp_path / "foreign"), "--mission", CASE_C,
                            "--run", "eso", "--start", f"{start!r}", "--no-plots"))
    assert rc == 0, err
    theirs = json.loads((tmp_path / "foreign" / "metrics.json").read_text())
    assert numbers(theirs) == pytest.approx(numbers(eso_metrics), rel=1e-9, abs=1e-12)
    # and our own log without --start: the start is the marker tilt-gcs fly recorded in it
    rc, _, err = finish(gcs("report", str(tmp_path / "flown" / "eso" / "flight.tlog"), "--out", str(tmp_path / "own"),
                            "--mission", CASE_C, "--run", "eso", "--no-plots"))
    assert rc == 0, err
    ours = json.loads((tmp_path / "own" / "metrics.json").read_text())
    assert numbers(ours) == pytest.approx(numbers(eso_metrics), rel=1e-12)


def test_fly_lockstep_against_a_server_without_it_says_how_to_get_it_and_exits_1(tmp_path):
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", *SITL_OPTIONS):
        rc, _, err = finish(gcs("fly", CASE_C, "--run", "eso", "--lockstep", "--connect", f"udpin:127.0.0.1:{port}",
                                "--out", str(tmp_path), "--no-plots"))
    assert rc == 1, err
    assert "MAV_RESULT_UNSUPPORTED" in err and "start tiltsitl serve with --lockstep" in err, err


def test_without_a_vehicle_fly_times_out_with_a_clear_message(tmp_path):
    port = free_udp_port()
    rc, _, err = finish(gcs("fly", CASE_C, "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1",
                            "--out", str(tmp_path)))
    assert rc == 1
    assert f"no vehicle heartbeat on udpin:127.0.0.1:{port} within 1 s" in err   # finish(): within its deadline


def test_a_refused_parameter_is_named_with_the_vehicles_reason_and_exits_2(tmp_path):
    bad = tmp_path / "slow.toml"   # in range for the registry, but the observer is unstable at 50 Hz
    bad.write_text('name = "slow"\nduration_s = 2.0\n[params]\nCTL_RATE_HZ = 50\n'
                   '[trajectory]\nkind = "step"\nposition_ned_m = [0.0, 0.0, -1.0]\n')
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", *SITL_OPTIONS):
        rc, _, err = finish(gcs("fly", str(bad), "--connect", f"udpin:127.0.0.1:{port}", "--out", str(tmp_path / "o")))
    assert rc == 2, err
    assert "parameter CTL_RATE_HZ = 50 refused" in err and "param set refused" in err, err


def _fly_until_airborne(port: int, out: Path, python=(sys.executable,)) -> subprocess.Popen:
    """tilt-gcs flying case a's first run; returns once its progress line shows mission time past 1 s."""
    proc = gcs("fly", CASE_A, "--run", "paper", "--connect", f"udpin:127.0.0.1:{port}", "--out", str(out),
               "--no-plots", python=python)
    seen = []
    reader = threading.Thread(target=lambda: seen.extend(iter(lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        text = "".join(seen)
        if "paper: t =   1." in text or "paper: t =   2." in text:
            proc.stderr_seen = seen
            return proc
        assert proc.poll() is None, text
        time.sleep(0.02)
    raise AssertionError("".join(seen))


def _stderr(proc) -> str:
    time.sleep(0.2)
    return "".join(proc.stderr_seen)


def test_a_link_lost_mid_flight_aborts_keeps_a_readable_log_and_exits_1(tmp_path):
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", *SITL_OPTIONS, expect_exit=-signal.SIGKILL) as srv:
        proc = _fly_until_airborne(port, tmp_path)
        srv.kill()
        t_kill = time.monotonic()
        proc.wait(20)
        waited = time.monotonic() - t_kill
    assert proc.returncode == 1, _stderr(proc)
    assert "link lost: no heartbeat" in _stderr(proc)
    assert waited > LINK_LOST_S - 0.5, waited   # not before the last heartbeat is LINK_LOST_S old (wait(20): not never)
    flight = flightlog.read_tlog(tmp_path / "paper" / "flight.tlog")
    assert len(flight) > 50 and flight.pos_ned_m[-1, 2] < -0.5   # it was flying when the link went


def test_ctrl_c_lands_closes_the_log_and_exits_130(tmp_path):
    # started as a script's background job starts it, with SIGINT ignored (that once made it fly on to the end
    # and exit 0): tilt-gcs installs its handler whatever it inherits, so this covers the usual start too
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", *SITL_OPTIONS) as srv:
        proc = _fly_until_airborne(port, tmp_path, python=SIGINT_IGNORED)
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
        assert proc.returncode == 130, _stderr(proc)
        console = srv.console()   # down (the vehicle's touchdown), then disarmed by tilt-gcs once ON_GROUND
        assert "Landing complete" in console and console.index("Landing complete") < console.index("] Disarmed")
    assert "interrupted" in _stderr(proc)
    flight = flightlog.read_tlog(tmp_path / "paper" / "flight.tlog")
    assert flight.pos_ned_m[:, 2].min() < -0.5 and flight.pos_ned_m[-1, 2] == pytest.approx(0.0, abs=0.01)


def _udp_bound(port: int) -> bool:
    """Some socket of this machine is bound to 127.0.0.1:``port`` (/proc/net/udp: local address in hex)."""
    return any(line.split()[1] == f"0100007F:{port:04X}" for line in Path("/proc/net/udp").read_text().splitlines()[1:])


@pytest.mark.parametrize("python", [(sys.executable,), SIGINT_IGNORED], ids=["sigint-default", "sigint-ignored"])
def test_ctrl_c_while_waiting_for_the_vehicle_exits_130_however_sigint_was_inherited(tmp_path, python):
    # SIGINT once tilt-gcs listens for the vehicle; with SIGINT inherited ignored it once waited its --timeout
    port = free_udp_port()
    proc = gcs("fly", CASE_C, "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "5", "--out", str(tmp_path),
               python=python)
    deadline = time.monotonic() + 30.0
    while not _udp_bound(port):
        assert proc.poll() is None and time.monotonic() < deadline, finish(proc)
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    rc, _, err = finish(proc, 20.0)
    assert rc == 130 and "interrupted" in err, (rc, err)
