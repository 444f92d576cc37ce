"""Durable .tlogs: flushed twice a second (the SITL's --log and tilt-gcs's recording), whole after SIGINT
and SIGTERM, a parseable prefix missing at most the last second after kill -9, and a log that cannot
be written stops the logging, not the flight (said once on the console and in a STATUSTEXT)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port

from gcs.link import Link
from tiltsitl.mavlink import wire
from tiltsitl.telemetry import tlog
from tiltsitl.telemetry.tlog import TlogWriter

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
CASE_A = Path(__file__).resolve().parents[2] / "mission" / "case_a.toml"


def read_log(path):
    """(last time_boot_ms, messages) of a .tlog read with pymavlink, as MAVProxy and mavlogdump read it."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    last, n = None, 0
    while (msg := log.recv_match()) is not None:
        n += 1
        if hasattr(msg, "time_boot_ms"):
            last = msg.time_boot_ms
    log.close()
    return last, n


def whole_records(path) -> bool:
    """The file is a sequence of whole records: timestamp + MAVLink 2 packet, nothing cut short."""
    data = path.read_bytes()
    i = 0
    while i < len(data):
        header = i + tlog.TIMESTAMP_BYTES
        if header + 3 > len(data) or data[header] != mavlink.PROTOCOL_MARKER_V2:
            return False
        signed = data[header + 2] & mavlink.MAVLINK_IFLAG_SIGNED
        i = header + wire.V2_HEADER_BYTES + data[header + 1] + wire.CHECKSUM_BYTES + (13 if signed else 0)
    return i == len(data)


def latest_time_ms(gcs, seconds):
    """Pump the GCS for ``seconds``; the latest time_boot_ms it received."""
    last = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = gcs.pump(0.02)
        if msg is not None and hasattr(msg, "time_boot_ms"):
            last = msg.time_boot_ms
    return last


def _udp_bound(port: int) -> bool:
    """Some socket is bound to 127.0.0.1:port (UDP), by Linux's /proc/net/udp."""
    with open("/proc/net/udp") as table:
        return any(line.split()[1] == f"0100007F:{port:04X}" for line in list(table)[1:])


@pytest.fixture
def gcs():
    g = Gcs(free_udp_port())
    yield g
    g.close()


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_after_kill_9_the_log_is_a_parseable_prefix_missing_at_most_the_last_second(tmp_path, gcs):
    path = tmp_path / "flight.tlog"
    with Server("--endpoint", f"udpout:127.0.0.1:{gcs.port}", "--speed", "1", "--log", str(path),
                expect_exit=-signal.SIGKILL) as srv:
        gcs.connect()
        heard_ms = latest_time_ms(gcs, 2.5)
        assert srv.kill() == -signal.SIGKILL              # SIGKILL: no handler, no flush, no close
    logged_ms, n = read_log(path)
    assert n > 100
    assert logged_ms >= heard_ms - 1000, (logged_ms, heard_ms)   # speed 1: simulation ms = wall ms


@pytest.mark.slow(7)   # seconds on an idle machine: make test-slow
@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_leave_a_whole_log_and_a_clean_exit(tmp_path, gcs, how):
    path = tmp_path / "flight.tlog"
    with Server("--endpoint", f"udpout:127.0.0.1:{gcs.port}", "--speed", "4", "--log", str(path)) as srv:
        gcs.connect()
        heard_ms = latest_time_ms(gcs, 1.0)
        srv.proc.send_signal(how)
        assert srv.proc.wait(timeout=10) == 0
        assert srv.stop() == 0
    assert "stopped at t =" in srv.console()
    assert whole_records(path)
    logged_ms, _ = read_log(path)
    assert logged_ms >= heard_ms                           # everything up to the stop is in it


@pytest.mark.slow(6)   # seconds on an idle machine: make test-slow
@pytest.mark.parametrize("where", ["/dev/full", "missing/dir/flight.tlog"])
def test_a_log_that_cannot_be_written_stops_logging_not_the_flight(tmp_path, gcs, where):
    if where == "/dev/full" and not os.path.exists("/dev/full"):
        pytest.skip("needs /dev/full")
    path = where if where.startswith("/") else str(tmp_path / where)
    with Server("--endpoint", f"udpout:127.0.0.1:{gcs.port}", "--speed", "4", "--log", path,
                "--param", "MIS_TAKEOFF_ALT=1") as srv:
        gcs.connect()
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
        assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF).result == ACCEPTED
        gcs.wait("STATUSTEXT", lambda m: "Takeoff complete" in m.text, timeout_s=10)   # it flies on
        latest_time_ms(gcs, 0.5)
        assert srv.stop() == 0
    stopped = [t for t in gcs.texts if t.startswith("Logging stopped")]
    assert len(stopped) == 1, gcs.texts
    assert path in stopped[0] and ("No space left" in stopped[0] or "No such file" in stopped[0])
    assert srv.console().count("Logging stopped") == 1
    assert "log stopped" in srv.console().splitlines()[-1]


def test_the_writer_flushes_twice_a_second_while_records_come_in(tmp_path):
    path = tmp_path / "w.tlog"
    with TlogWriter(path) as w:
        w.write(b"\xfd" + bytes(11), 1)
        assert path.stat().st_size == 0                    # buffered
        time.sleep(tlog.FLUSH_INTERVAL_S + 0.05)
        w.write(b"\xfd" + bytes(11), 2)
        assert path.stat().st_size == 2 * 20
    assert tlog.FLUSH_INTERVAL_S <= 0.5


def test_the_ground_station_flushes_its_recording_while_nothing_arrives(tmp_path):
    class Silent:
        def recv(self, n):
            return b""

        def write(self, data):
            pass

        def select(self, timeout):
            pass

    path = tmp_path / "flight.tlog"
    with TlogWriter(path) as w:
        link = Link(Silent(), "silent", log=w)
        link.poll()                                         # sends (and logs) our heartbeat
        assert path.stat().st_size == 0
        time.sleep(tlog.FLUSH_INTERVAL_S + 0.05)
        link.poll()                                         # nothing to send, nothing received
        assert path.stat().st_size > 0


def test_tilt_gcs_takes_sigterm_as_ctrl_c(tmp_path):
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "fly", str(CASE_A), "--connect",
                             f"udpin:127.0.0.1:{port}", "--timeout", "30", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # waiting for a vehicle once its socket is bound (before that, under load, it may still be importing, where
    # a SIGTERM is a plain kill), seen from outside in the kernel's table: binding the port to test it would race
    deadline = time.monotonic() + 60
    while not _udp_bound(port):
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate(timeout=10)
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 130 and "interrupted" in err
