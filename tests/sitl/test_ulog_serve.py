"""``tiltsitl serve --ulog FILE.ulg`` (tiltsitl/sitl/ulog_recorder.py) over real UDP: the vehicle's ULog as
pyulog reads it after a takeoff (the topics at their rates, the arming in vehicle_status, the STATUSTEXTs as
logged strings with their severity, a parameter set over MAVLink as a change in its own type), and a
ULog that cannot be written stops the log, not the flight."""

from __future__ import annotations

import asyncio
import subprocess
import time
from struct import error as struct_error
import sys
from pathlib import Path

import numpy as np
import pytest
from mavsdk.asyncio.plugins.log_files import LogFilesAsync
from pymavlink.dialects.v20 import common as mavlink
from pyulog import ULog

from mavsdk_support import autopilot_on
from sitl_support import Gcs, Server, free_udp_port
from tiltsitl.mavlink import wire
from tiltsitl.mavlink import ports
from tiltsitl.mavlink.ports import free_port_offset
from tiltsitl.sitl.ulog_recorder import path_for
from tiltsitl.telemetry import ulog

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


@pytest.fixture
def gcs():
    g = Gcs(free_udp_port())
    yield g
    g.close()


def fly(gcs):
    gcs.connect()
    gcs.mav.send(wire.param_set(1, 1, "MPC_LAND_SPEED", 0.8))              # a float parameter
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_LAND_SPEED")
    gcs.mav.send(wire.param_set(1, 1, "NAV_DLL_ACT", 1))                   # an INT32 one
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "NAV_DLL_ACT")
    gcs.mav.send(wire.param_set(1, 1, "MPC_LAND_SPEED", 1000.0))            # refused: a long STATUSTEXT, in chunks
    gcs.wait("STATUSTEXT", lambda m: "MPC_LAND_SPEED" in m.text)
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF).result == ACCEPTED
    gcs.wait("STATUSTEXT", lambda m: "Takeoff complete" in m.text, timeout_s=15)


def test_the_vehicles_ulog_holds_its_flight_its_texts_and_its_parameter_changes(tmp_path, gcs):
    path = tmp_path / "flight.ulg"
    with Server("--endpoint", f"udpout:127.0.0.1:{gcs.port}", "--speed", "10", "--ulog", str(path),
                "--param", "MIS_TAKEOFF_ALT=1") as srv:
        fly(gcs)
        assert srv.stop() == 0
    assert ulog.scan(path).problems == []
    log = ULog(str(path))
    assert not log.file_corruption
    names = {d.name for d in log.data_list}
    assert {"vehicle_local_position", "vehicle_attitude_setpoint", "actuator_motors", "vehicle_status",
            "battery_status", "tiltsitl_eso_estimate"} <= names                   # the battery exists in serve
    assert "sensor_combined" not in names                                          # the sensor model is off
    local = log.get_dataset("vehicle_local_position_groundtruth").data
    dt_us = np.diff(local["timestamp"])
    assert dt_us.min() > 0 and np.median(dt_us) == pytest.approx(1e6 / ulog.LOG_RATE_HZ, abs=1)
    assert local["z"].min() < -0.8                                                 # it climbed to about 1 m
    texts = {m.message: m.log_level_str() for m in log.logged_messages}
    armed_us = next(m.timestamp for m in log.logged_messages if m.message.startswith("Armed"))
    status = log.get_dataset("vehicle_status").data   # disarmed before the arming's text, armed after it
    before, after = status["timestamp"] < armed_us, status["timestamp"] > armed_us + 1e6 / ulog.LOG_RATE_HZ
    assert after.sum() > 2 and set(status["arming_state"][after]) == {ulog.ARMING_STATE_ARMED}
    assert set(status["arming_state"][before]) <= {ulog.ARMING_STATE_DISARMED}
    takeoff = [t for t in texts if "Takeoff complete" in t]
    assert takeoff and texts[takeoff[0]] in ("INFO", "NOTICE")
    refused = [t for t in gcs.texts if "MPC_LAND_SPEED" in t]
    assert len(refused[0]) > 50 and texts[refused[0]] == "WARNING"                # the chunks joined again
    changed = {name: value for _, name, value in log.changed_parameters}
    assert changed["MPC_LAND_SPEED"] == pytest.approx(0.8) and isinstance(changed["MPC_LAND_SPEED"], float)
    assert changed["NAV_DLL_ACT"] == 1 and isinstance(changed["NAV_DLL_ACT"], int)
    assert log.initial_parameters["MIS_TAKEOFF_ALT"] == pytest.approx(1.0)
    assert log.get_dataset("battery_status").data["voltage_v"].min() > 0
    tool = Path(sys.executable).parent / "ulog_messages"   # pyulog's command line lists the logged strings
    listed = subprocess.run([tool, str(path)], capture_output=True, text=True, timeout=60, check=True).stdout
    assert "Takeoff complete" in listed and "WARNING" in listed


def test_a_ulog_that_cannot_be_written_stops_the_log_not_the_flight(gcs):
    with Server("--endpoint", f"udpout:127.0.0.1:{gcs.port}", "--speed", "10", "--ulog", "/dev/full") as srv:
        gcs.connect()
        told = gcs.wait("STATUSTEXT", lambda m: m.text.startswith("ULog stopped"), timeout_s=10)
        assert "No space left" in told.text
        first = gcs.wait("SYSTEM_TIME").time_boot_ms
        gcs.wait("SYSTEM_TIME", lambda m: m.time_boot_ms > first + 1000, timeout_s=10)   # it flies on
        assert srv.stop() == 0
    assert srv.console().count("flying on without the ULog") == 1 and "cannot write ULog /dev/full" in srv.console()


def test_a_swarm_writes_one_file_per_vehicle_named_by_its_system_id(tmp_path):
    assert path_for(tmp_path / "f.ulg", 3, 1) == tmp_path / "f.ulg"
    assert path_for(tmp_path / "f.ulg", 3, 4) == tmp_path / "f-3.ulg"
    off = free_port_offset(2)
    watch = Gcs(ports.GCS_PORT + off)   # the swarm's ground-station port: judge by the vehicles' clock
    try:
        with Server("--count", "2", "--port-offset", str(off), "--speed", "10", "--spawn", "grid:5",
                    "--ulog", str(tmp_path / "swarm.ulg")) as srv:
            watch.wait("SYSTEM_TIME", lambda m: m.time_boot_ms > 1500, timeout_s=20)
            assert srv.stop() == 0
    finally:
        watch.close()
    logs = {k: ULog(str(tmp_path / f"swarm-{k}.ulg")) for k in (1, 2)}
    for k, log in logs.items():
        assert set(log.get_dataset("vehicle_status").data["system_id"]) == {k}
        assert log.initial_parameters["MAV_SYS_ID"] == k
        assert len(log.get_dataset("vehicle_local_position").data["timestamp"]) > 10
    # each in its own local frame, about its own home: the homes differ by the spawn spacing
    lat = [log.get_dataset("vehicle_local_position").data["ref_lat"][0] for log in logs.values()]
    lon = [log.get_dataset("vehicle_local_position").data["ref_lon"][0] for log in logs.values()]
    assert (lat[0], lon[0]) != (lat[1], lon[1])


def has_rows(path) -> bool:
    """The ULog on disk holds rows of vehicle_local_position already (as far as it is flushed)."""
    try:
        return "vehicle_local_position" in {d.name for d in ULog(str(path)).data_list}
    except (OSError, ValueError, IndexError, struct_error):
        return False


@pytest.mark.slow(3)   # seconds on an idle machine: make test-slow
def test_the_ulog_being_written_downloads_over_mavsdk_as_the_file_on_disk_and_pyulog_reads_it(tmp_path):
    """The issue's round trip: the vehicle writes its ULog (``--ulog``) and serves it while it flies (the
    log protocol, protocol/logs.py); MAVSDK's LogFiles lists it and downloads it; the download is the file on
    disk as far as it was listed (byte for byte) and, cut at a flush, whole messages that pyulog reads."""
    path, port = tmp_path / "flight.ulg", free_udp_port()

    async def download():
        async with autopilot_on(port) as system:
            plugin = LogFilesAsync(system)
            (entry,) = await plugin.get_entries()
            async for _result, _progress in plugin.download_log_file(entry, str(tmp_path / "got.ulg")):
                pass
            return entry

    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "4", "--ulog", str(path)) as srv:
        deadline = time.monotonic() + 60.0   # the file flushed with rows in it (flushes every 0.5 s wall)
        while not has_rows(path) and time.monotonic() < deadline:
            time.sleep(0.2)
        entry = asyncio.run(download())
        got = (tmp_path / "got.ulg").read_bytes()
        assert srv.stop() == 0
    assert entry.id == 0 and entry.size_bytes == len(got) > 0
    assert got == path.read_bytes()[:len(got)]                  # the file on disk, as far as it was listed
    assert ulog.scan(tmp_path / "got.ulg").problems == []         # cut at a flush: whole messages only
    assert "vehicle_local_position" in {d.name for d in ULog(str(tmp_path / "got.ulg")).data_list}
