"""The ULog writer (tiltsitl/telemetry/ulog.py) against the real reader, pyulog: the format's bytes as
the dev guide lays them out, every topic read back equal to the .tlog (or to the OUT rows, where the .tlog
has no such message) within float32, pyulog's command-line tools, Flight Review's lookups, and the bad
cases: a file cut short, a damaged one, a full disk."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from pyulog import ULog
from pyulog.px4 import PX4ULog

from tests.ulog_support import headless_pair
from tiltsitl.analysis import flightlog
from tiltsitl.base.layout import OUT
from tiltsitl.base.math3d import euler_from_quat, rotation_matrix
from tiltsitl.base.params import BY_NAME
from tiltsitl.telemetry import tlog, ulog
from tiltsitl.telemetry.messages import DEBUG_VECTS

F32 = dict(rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    return headless_pair(tmp_path_factory.mktemp("ulog"), {"SIM_SENS_PRESET": 1})


@pytest.fixture(scope="module")
def log(pair):
    return ULog(str(pair[3]))


def data(log, name, multi_id=0):
    return next(d.data for d in log.data_list if d.name == name and d.multi_id == multi_id)


def vec(d, field, n):
    return np.stack([d[f"{field}[{i}]"] for i in range(n)], axis=1)


def test_header_and_first_message_are_the_dev_guides_bytes(pair):
    raw = pair[3].read_bytes()
    assert raw[:8] == bytes([0x55, 0x4C, 0x6F, 0x67, 0x01, 0x12, 0x35, 0x01])   # "ULog", magic, version 1
    assert raw[16:19] == bytes([40, 0, ord("B")])                                 # flag bits first, 40 bytes
    assert raw[19:35] == bytes(16)                                               # no compat/incompat flag


def test_every_topic_reads_back_equal_to_the_tlog_within_float32(pair, log):
    rows, af, tlog_path, _ = pair
    msgs = {}
    for m in tlog.read_messages(tlog_path):
        key = m.get_type() + (f":{m.name}" if m.get_type() == "DEBUG_VECT" else "")
        msgs.setdefault(key, []).append(m)
    local = data(log, "vehicle_local_position_groundtruth")
    lp = msgs["LOCAL_POSITION_NED"]
    assert len(local["timestamp"]) == len(lp)
    np.testing.assert_array_equal(local["timestamp"] // 1000, [m.time_boot_ms for m in lp])
    for f in ("x", "y", "z", "vx", "vy", "vz"):
        np.testing.assert_allclose(local[f], [getattr(m, f) for m in lp], **F32)
    q = vec(data(log, "vehicle_attitude_groundtruth"), "q", 4)
    np.testing.assert_allclose(q, [[m.q1, m.q2, m.q3, m.q4] for m in msgs["ATTITUDE_QUATERNION"]], **F32)
    w = vec(data(log, "vehicle_angular_velocity_groundtruth"), "xyz", 3)
    np.testing.assert_allclose(w, [[m.rollspeed, m.pitchspeed, m.yawspeed] for m in msgs["ATTITUDE_QUATERNION"]], **F32)
    act = np.array([m.actuator[:8] for m in msgs["ACTUATOR_OUTPUT_STATUS"]])
    np.testing.assert_allclose(vec(data(log, "actuator_outputs", 0), "output", 4), act[:, :4], **F32)
    np.testing.assert_allclose(vec(data(log, "actuator_outputs", 1), "output", 4), act[:, 4:], **F32)
    for name, column in DEBUG_VECTS.items():   # every named vector of the .tlog, in our own topics
        topic, field = ulog.COLUMN_TOPIC[column]
        np.testing.assert_allclose(vec(data(log, topic), field, 3), [[m.x, m.y, m.z] for m in msgs[f"DEBUG_VECT:{name}"]],
                                   **F32, err_msg=name)
    target = msgs["POSITION_TARGET_LOCAL_NED"]
    sp = data(log, "vehicle_local_position_setpoint")
    np.testing.assert_allclose(np.stack([sp["x"], sp["y"], sp["z"]], 1), [[m.x, m.y, m.z] for m in target], **F32)


def test_the_topics_without_a_tlog_twin_hold_the_rows_in_px4s_units(pair, log):
    rows, af, _, _ = pair
    n_max, lo, hi = af.motor_max_rad_s, af.tilt_min_rad, af.tilt_max_rad
    motors = vec(data(log, "actuator_motors"), "control", 12)
    np.testing.assert_allclose(motors[:, :4], (rows[:, OUT["motor_rad_s"]] / n_max) ** 2, **F32)   # thrust ~ n^2
    assert np.isnan(motors[:, 4:]).all()                                                           # no motor there
    servos = vec(data(log, "actuator_servos"), "control", 8)
    tilt = rows[:, OUT["tilt_rad"]]
    np.testing.assert_allclose(lo + (servos[:, :4] + 1) / 2 * (hi - lo), tilt, rtol=1e-5, atol=1e-6)   # -1..1 over the range
    est = data(log, "vehicle_local_position")
    np.testing.assert_allclose(est["x"], rows[:, OUT.est_pos_ned_m], **F32)   # the estimate the controllers saw
    gyro = vec(data(log, "sensor_combined"), "gyro_rad", 3)
    np.testing.assert_allclose(gyro, rows[:, OUT["est_omega_frd_rad_s"]], **F32)
    acc = vec(data(log, "sensor_combined"), "accelerometer_m_s2", 3)
    a = rows[:, OUT["acc_ned_m_s2"]].copy()
    a[(rows[:, OUT.on_ground] > 0.5) & (a[:, 2] >= 0)] = 0.0   # the ground holds a body pushed into it
    specific = [rotation_matrix(q).T @ (ai - [0, 0, af.gravity_m_s2]) for q, ai in zip(rows[:, OUT["quat"]], a)]
    np.testing.assert_allclose(acc, specific, rtol=1e-5, atol=1e-5)
    rates = data(log, "vehicle_rates_setpoint")
    np.testing.assert_allclose(rates["roll"], rows[:, OUT.sp_omega_frd_rad_s], **F32)
    status = data(log, "vehicle_status")
    assert set(status["arming_state"]) == {2} and set(status["nav_state"]) == {14}   # armed, OFFBOARD
    assert np.diff(status["timestamp"]).min() >= 1e6 / ulog.STATE_RATE_HZ - 1


def test_parameters_are_int32_where_the_registry_says_integer(log):
    params = log.initial_parameters
    assert params["SIM_SENS_PRESET"] == 1 and isinstance(params["SIM_SENS_PRESET"], int)
    assert BY_NAME["MAV_SYS_ID"].integer and isinstance(params["MAV_SYS_ID"], int)
    assert not BY_NAME["POS_K_X"].integer and isinstance(params["POS_K_X"], float)
    assert log.msg_info_dict["sys_name"] == "tiltsitl" and log.msg_info_dict["ver_hw"] == "SITL"
    assert not log.file_corruption


def test_pyulogs_command_line_tools_read_it(pair):
    bindir = __import__("pathlib").Path(sys.executable).parent
    path = str(pair[3])
    info = subprocess.run([bindir / "ulog_info", path], capture_output=True, text=True, timeout=60, check=True).stdout
    for topic in ("vehicle_local_position", "actuator_outputs", "tiltsitl_eso_estimate", "sensor_combined"):
        assert topic in info
    assert "sys_name: tiltsitl" in info
    params = subprocess.run([bindir / "ulog_params", path], capture_output=True, text=True, timeout=60, check=True).stdout
    assert "SIM_SENS_PRESET,1" in params.replace(" ", "")
    subprocess.run([bindir / "ulog_messages", path], capture_output=True, text=True, timeout=60, check=True)


# Flight Review (github.com/PX4/flight_review) is a web app, not a package on the registries: its loader
# (app/plot_app/helper.py load_ulog_file: pyulog's ULog with this topic filter, then PX4ULog.add_roll_pitch_yaw)
# and the lookups of its plots (configured_plots.py) are reproduced here.
FLIGHT_REVIEW_TOPICS = ["battery_status", "sensor_combined", "vehicle_local_position", "vehicle_local_position_setpoint",
                        "actuator_outputs", "vehicle_angular_velocity", "vehicle_attitude", "vehicle_attitude_setpoint",
                        "vehicle_rates_setpoint", "vehicle_attitude_groundtruth", "vehicle_local_position_groundtruth",
                        "vehicle_status", "actuator_motors", "actuator_servos"]
FLIGHT_REVIEW_FIELDS = {
    "vehicle_local_position": ["x", "y", "z", "vx", "vy", "vz"],
    "vehicle_local_position_setpoint": ["x", "y", "z", "vx", "vy", "vz"],
    "vehicle_local_position_groundtruth": ["x", "y", "z", "vx", "vy", "vz"],
    "vehicle_attitude": ["roll", "pitch", "yaw"], "vehicle_attitude_groundtruth": ["roll", "pitch", "yaw"],
    "vehicle_attitude_setpoint": ["roll_d", "pitch_d", "yaw_d", "yaw_sp_move_rate"],
    "vehicle_angular_velocity": ["xyz[0]", "xyz[1]", "xyz[2]"],
    "vehicle_rates_setpoint": ["roll", "pitch", "yaw"],
    "actuator_motors": ["control[0]", "control[3]"], "actuator_servos": ["control[0]", "control[3]"],
    "vehicle_status": ["nav_state", "is_vtol"],
    "sensor_combined": ["accelerometer_m_s2[0]", "gyro_rad[2]"],
}


def test_flight_reviews_loader_finds_what_its_plots_look_up(pair):
    u = ULog(str(pair[3]), FLIGHT_REVIEW_TOPICS, disable_str_exceptions=True)
    PX4ULog(u).add_roll_pitch_yaw()
    for topic, names in FLIGHT_REVIEW_FIELDS.items():
        d = u.get_dataset(topic).data
        for name in names:
            assert name in d and np.isfinite(d[name]).all(), (topic, name)
    att = u.get_dataset("vehicle_attitude_groundtruth").data
    rows = pair[0]
    np.testing.assert_allclose(att["yaw"], euler_from_quat(rows[:, OUT["quat"]])[:, 2], atol=1e-5)
    assert u.get_dataset("actuator_outputs", 1).data["noutputs"][0] == 4   # Flight Review's AUX group
    assert u.get_dataset("vehicle_status").list_value_changes("nav_state")  # its flight-mode background
    assert u.last_timestamp >= u.get_dataset("vehicle_local_position").data["timestamp"][-1]
    for key in ("sys_name", "ver_hw", "ver_sw", "sys_os_name"):
        assert key in u.msg_info_dict


def test_a_file_cut_short_reads_up_to_its_last_whole_message_and_says_so(pair, tmp_path):
    raw = pair[3].read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(raw[:len(raw) // 2 + 7])
    problems = flightlog.log_problems(cut)
    assert len(problems) == 1 and "cut short" in problems[0]
    flight = flightlog.read_ulog(cut)
    whole = flightlog.read_ulog(pair[3])
    assert 0.3 * len(whole) < len(flight) < 0.7 * len(whole)
    np.testing.assert_array_equal(flight.pos_ned_m, whole.pos_ned_m[:len(flight)])


def test_a_damaged_file_reads_around_the_damage_and_says_so(pair, tmp_path):
    raw = bytearray(pair[3].read_bytes())
    s = ulog.scan(pair[3])
    assert s.problems == [] and s.complete_bytes == len(raw)
    mid = len(raw) // 2
    raw[mid:mid + 64] = bytes(64)     # zeros: a message of size 0 and type 0
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(bytes(raw))
    problems = flightlog.log_problems(bad)
    assert problems and "damaged" in problems[0]
    assert len(flightlog.read_ulog(bad)) > 0.3 * len(flightlog.read_ulog(pair[3]))
    with pytest.raises(ValueError, match="not a ULog"):
        ulog.scan(__import__("pathlib").Path(__file__))


def test_a_full_disk_is_a_clear_error():
    with pytest.raises(ulog.UlogError, match="No space left"):
        with ulog.UlogWriter("/dev/full") as w:
            w.write(ulog.header(0) + ulog.flag_bits())
    with pytest.raises(ulog.UlogError, match="cannot create ULog"):
        ulog.UlogWriter("/nonexistent/dir/x.ulg")


def test_a_file_size_limit_leaves_the_file_readable_up_to_the_last_whole_flush(pair, tmp_path):
    """RLIMIT_FSIZE (a disk that fills): the flush that crosses it is cut back, the file before it reads."""
    path = tmp_path / "limited.ulg"
    script = textwrap.dedent(f"""
        import resource, sys
        from pyulog import ULog
        from tiltsitl.telemetry import ulog
        src = open({str(pair[3])!r}, "rb").read()
        resource.setrlimit(resource.RLIMIT_FSIZE, (len(src) // 2, len(src) // 2))
        s = ulog.scan({str(pair[3])!r})
        w = ulog.UlogWriter({str(path)!r})
        pos, step = 16, 0
        import struct
        ends = []
        p = 16
        while p < len(src):
            p += 3 + struct.unpack_from("<H", src, p)[0]
            ends.append(p)
        chunks = [0] + ends[::200] + [len(src)]
        try:
            for a, b in zip(chunks, chunks[1:]):
                w.write(src[a:b]); w.flush()
        except ulog.UlogError as e:
            print("ERROR", e)
        print("WRITTEN", w.written)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert "ERROR" in out.stdout and "File too large" in out.stdout, out.stdout + out.stderr
    written = int(out.stdout.split("WRITTEN")[1])
    assert path.stat().st_size == written > 0
    assert ulog.scan(path).problems == []          # whole messages only
    assert len(ULog(str(path)).data_list) > 0
