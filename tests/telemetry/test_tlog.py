"""The .tlog writer, the vectorised headless encoder (against pymavlink's own packing) and reading back."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc_slow
from sitl_support import one_row_messages

from tiltsitl import core
from tiltsitl.analysis.flightlog import FlightData, read_tlog
from tiltsitl.base import airframe, math3d
from tiltsitl.base import geodesy
from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import modes
from tiltsitl.telemetry import messages as T
from tiltsitl.telemetry import tlog

LOG_HZ = 50.0
START_US = 1_700_000_000_000_000
MOTOR_MAX = 1300.0


@pytest.fixture(scope="module")
def rows() -> np.ndarray:
    """A real run (case c: attitude step under the paper's disturbances), with a stretch in velocity
    and rate mode (NaN position and attitude targets) patched in to exercise the type masks."""
    q = math3d.quat_from_euler(*np.radians([10.0, 15.0, 20.0]))
    fleet = core.Fleet.create(airframe.load(), {"SIM_DIST_TYPE": 1})
    log = fleet.advance(6.0, core.hold_setpoint((0.0, 0.0, -3.0), q), log_hz=LOG_HZ)[0].copy()
    log[100:120, OUT["sp_pos_ned_m"]] = np.nan
    log[110:130, OUT["sp_quat"]] = np.nan
    return log


def reference_bytes(rows: np.ndarray) -> bytes:
    """What a vehicle sending with pymavlink would log: the messages of telemetry's one-row builders,
    each row in STREAMED order, streams due every LOG_HZ / rate rows, one running sequence number."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    home = geodesy.Home()
    out = bytearray()
    for i, row in enumerate(rows):
        us = round(row[OUT.time_s] * 1e6)
        for name in T.STREAMED:
            if T.DEFAULT_RATE_HZ[name] == 0.0 or i % round(LOG_HZ / T.DEFAULT_RATE_HZ[name]):
                continue   # (rate 0: a stream the headless log leaves out)
            msgs = one_row_messages(name, row, home, MOTOR_MAX)
            for msg in msgs:
                out += (START_US + us).to_bytes(8, "big") + msg.pack(mav)
                mav.seq = (mav.seq + 1) % 256
    return bytes(out)


def test_headless_bytes_equal_pymavlink_packing(rows):
    data = tlog.encode_headless(rows, start_time_us=START_US, motor_max_rad_s=MOTOR_MAX)
    expected = reference_bytes(rows)
    assert len(data) == len(expected)
    if data != expected:
        first = next(i for i, (a, b) in enumerate(zip(data, expected)) if a != b)
        pytest.fail(f"first difference at byte {first}: {data[first - 8:first + 8].hex()} "
                    f"!= {expected[first - 8:first + 8].hex()}")


def test_payload_truncation_of_an_all_zero_row():
    zero = np.zeros((1, OUT.size))
    data = tlog.encode_headless(zero, rates_hz={name: 0.0 for name in T.STREAMED if name != "LOCAL_POSITION_NED"})
    packet = data[8:]
    assert packet[1] == 1  # MAVLink 2 keeps one payload byte of an all-zero payload
    assert packet == T.local_position_ned(zero[0], 0).pack(mavlink.MAVLink(None, 1, 1))


def test_mavutil_reads_every_message_back(rows, tmp_path):
    path = tmp_path / "flight.tlog"
    size = tlog.write_headless(path, rows, start_time_us=START_US, motor_max_rad_s=MOTOR_MAX)
    assert size == path.stat().st_size
    # each stream every LOG_HZ / rate rows from row 0; the DEBUG_VECTs are one message per vector
    expected = {name: math.ceil(len(rows) / round(LOG_HZ / T.DEFAULT_RATE_HZ[name])) * (10 if name == "DEBUG_VECT" else 1)
                for name in T.STREAMED if T.DEFAULT_RATE_HZ[name] > 0.0}
    conn = mavutil.mavlink_connection(str(path))
    counts, last_seq, bad = {}, None, 0
    while (m := conn.recv_msg()) is not None:
        if m.get_type() == "BAD_DATA":
            bad += 1
            continue
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
        if last_seq is not None:
            assert m.get_seq() == (last_seq + 1) % 256
        last_seq = m.get_seq()
        if m.get_type() == "LOCAL_POSITION_NED":  # record stamp = start + time since boot
            assert m._timestamp == pytest.approx(START_US / 1e6 + m.time_boot_ms / 1e3, abs=1e-6)
    conn.close()
    assert bad == 0
    assert counts == expected
    assert expected["DEBUG_VECT"] == 10 * len(rows) and expected["HEARTBEAT"] == math.ceil(len(rows) / LOG_HZ)


def test_read_tlog_equals_from_out_rows(rows, tmp_path):
    path = tmp_path / "flight.tlog"
    tlog.write_headless(path, rows, start_time_us=START_US, motor_max_rad_s=MOTOR_MAX)
    read, direct = read_tlog(path), FlightData.from_out_rows(rows)
    for name, value in direct.channels().items():
        got = getattr(read, name)
        assert got is not None, name
        if value.dtype == bool:
            np.testing.assert_array_equal(got, value, err_msg=name)
        else:
            np.testing.assert_allclose(got, value, rtol=2 ** -23, atol=1e-30, err_msg=name)  # float32 on the wire
    assert np.isnan(read.pos_sp_ned_m[100:120]).all() and np.isnan(read.quat_sp[110:130]).all()


def test_read_tlog_of_a_foreign_vehicle(tmp_path):
    """Only LOCAL_POSITION_NED and ATTITUDE (no quaternion, no DEBUG_VECT), plus a GCS on the link."""
    path = tmp_path / "foreign.tlog"
    vehicle, gcs = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 255, 190)
    yaw = math.radians(30)
    with tlog.TlogWriter(path) as w:
        for k in range(10):
            w.write(gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(gcs), k)
            w.write(vehicle.local_position_ned_encode(100 * k, 0.1 * k, 0, -1, 0, 0, 0).pack(vehicle), k)
            w.write(vehicle.attitude_encode(100 * k + 50, 0, 0, yaw, 0, 0, 0).pack(vehicle), k)
            w.write(gcs.local_position_ned_encode(100 * k, 99, 99, 99, 0, 0, 0).pack(gcs), k)  # not the vehicle's
    flight = read_tlog(path)
    np.testing.assert_allclose(flight.time_s, 0.1 * np.arange(10))
    np.testing.assert_allclose(flight.pos_ned_m[:, 0], 0.1 * np.arange(10), rtol=1e-6)
    assert np.isnan(flight.quat[0]).all()  # the first attitude comes 50 ms after the first position
    np.testing.assert_allclose(math3d.euler_from_quat(flight.quat[1:])[:, 2], yaw, rtol=1e-6)
    assert flight.eso_force_ned_n is None and flight.motor_rad_s is None and flight.saturated is None


def test_read_tlog_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_tlog(tmp_path / "missing.tlog")
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="is empty"):
        read_tlog(empty)
    beats = tmp_path / "beats.tlog"   # a log, but without the vehicle's position
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with tlog.TlogWriter(beats) as w:
        for k in range(3):
            w.write(vehicle.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(vehicle), k)
    with pytest.raises(ValueError, match="no LOCAL_POSITION_NED from system 1"):
        read_tlog(beats)


def test_crc_matches_pymavlink():
    rng = np.random.default_rng(3)
    data = rng.integers(0, 256, (300, 64), dtype=np.uint8)
    lengths = rng.integers(0, 65, 300)
    crc = tlog.crc_many(data, lengths)
    assert all(int(crc[i]) == x25crc_slow(bytes(data[i, :lengths[i]])).crc for i in range(300))


def test_due_rows():
    t = np.arange(0, 2.0, 0.001)
    assert np.array_equal(tlog.due_rows(t, 50.0), np.arange(0, 2000, 20))
    assert np.array_equal(tlog.due_rows(t, 1.0), [0, 1000])
    assert np.array_equal(tlog.due_rows(t, 5000.0), np.arange(2000))
    assert len(tlog.due_rows(t, 0.0)) == 0


def test_unknown_stream_rate_is_an_error(rows):
    with pytest.raises(ValueError, match="unknown telemetry streams"):
        tlog.headless_streams(rows, rates_hz={"BOGUS": 1.0})


def test_writer_round_trip_and_flush(tmp_path):
    path = tmp_path / "w.tlog"
    mav = mavlink.MAVLink(None, 1, 1)
    packet = T.heartbeat(True, modes.HOLD, mavlink.MAV_STATE_ACTIVE).pack(mav)
    with tlog.TlogWriter(path, flush_interval_s=0.0) as w:
        w.write(packet, START_US)
        assert path.stat().st_size == 8 + len(packet)  # flushed already
    conn = mavutil.mavlink_connection(str(path))
    m = conn.recv_match(type="HEARTBEAT")
    conn.close()
    assert m.custom_mode == modes.HOLD and m._timestamp == pytest.approx(START_US / 1e6)


def test_writer_errors_name_the_file(tmp_path):
    with pytest.raises(tlog.TlogError, match="cannot create tlog .*nodir"):
        tlog.TlogWriter(tmp_path / "nodir" / "x.tlog")
    w = tlog.TlogWriter(tmp_path / "closed.tlog")
    w.close()
    with pytest.raises(tlog.TlogError, match="closed"):
        w.write(b"x", 0)


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_full_disk_raises():
    with pytest.raises(tlog.TlogError, match="cannot write tlog /dev/full"):
        with tlog.TlogWriter("/dev/full") as w:
            w.write_records(b"\0" * 100_000)


def test_headless_encoding_is_fast():
    """20 s at 50 Hz (~14000 messages): per-message pymavlink packing takes ~0.25 s, this ~10 ms."""
    rng = np.random.default_rng(0)
    rows = rng.normal(size=(1000, OUT.size))
    rows[:, OUT.time_s] = np.arange(1000) / LOG_HZ
    tlog.encode_headless(rows, motor_max_rad_s=MOTOR_MAX)
    t0 = time.perf_counter()
    tlog.encode_headless(rows, motor_max_rad_s=MOTOR_MAX)
    assert time.perf_counter() - t0 < 0.1
