"""The ground station's pure parts: framing, setpoint messages, parameters, mission time, markers,
replay scheduling, the report table."""

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs import fly, link, replay, report
from tiltsitl.analysis import results as analysis
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base import params as registry
from tiltsitl.base.layout import SETPOINT
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.mavlink import wire
from tiltsitl.reference import mission

CASE_C = Path(__file__).resolve().parents[2] / "mission" / "case_c.toml"


def _packets(*msgs, system_id=1, component_id=1) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    return [m.pack(mav) for m in msgs]


def test_split_frames_cuts_mavlink2_packets_and_keeps_a_partial_one():
    a, b = _packets(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3),
                    mavlink.MAVLink_local_position_ned_message(1234, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0))
    frames, rest = link.split_frames(b"\x00junk" + a + b[:7])
    assert [f.data for f in frames] == [a]
    assert frames[0].msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT and frames[0].system_id == 1
    assert rest == b[:7]
    frames, rest = link.split_frames(rest + b[7:])
    assert [f.data for f in frames] == [b] and frames[0].msgid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert rest == b""


def test_setpoint_messages_carry_position_velocity_acceleration_attitude_and_rates():
    row = np.zeros(SETPOINT.size)
    row[SETPOINT["pos_ned_m"]] = (1.0, 2.0, -3.0)
    row[SETPOINT["vel_ned_m_s"]] = (0.1, 0.2, 0.3)
    row[SETPOINT["acc_ned_m_s2"]] = (0.01, 0.02, 0.03)
    q = quat_from_euler(0.1, 0.2, 0.3)
    row[SETPOINT["quat"]] = q
    row[SETPOINT["omega_frd_rad_s"]] = (0.4, 0.5, 0.6)
    pos, att = fly.setpoint_messages(row, 4321, 1)
    mask = pos.type_mask
    assert mask == mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    assert (pos.x, pos.y, pos.z, pos.vx, pos.afz) == (1.0, 2.0, -3.0, 0.1, 0.03)
    assert pos.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and pos.time_boot_ms == 4321
    assert att.type_mask == mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    assert np.allclose(att.q, q) and (att.body_roll_rate, att.body_yaw_rate) == (0.4, 0.6)


def test_run_params_are_the_defaults_of_the_core_with_the_runs_values_over_them():
    eso, pid = mission.load(CASE_C).runs
    wanted = fly.run_params(pid)
    assert wanted["CTL_TYPE"] == 1 and wanted["SIM_DIST_TYPE"] == 1 and wanted["POS_K_Z"] == 2.0
    assert "COM_OF_LOSS_T" not in wanted and "MAV_SYS_ID" not in wanted
    assert wanted["SIM_BAT_ENABLE"] == 0.0   # the battery off for the paper's runs (on by default, as in PX4 SITL)
    assert {p.name for p in registry.PARAMS if p.in_row} <= set(wanted)
    current = {**wanted, "CTL_TYPE": 0.0, "POS_K_Z": float(np.float32(2.0))}
    assert fly.params_to_set(wanted, current) == {"CTL_TYPE": 1.0}
    assert fly.params_to_set(fly.run_params(eso), fly.run_params(eso)) == {}


def test_mission_flight_puts_the_flight_on_mission_time_and_cuts_every_channel():
    t = np.arange(0, 10.0, 0.5) + 100.0
    n = len(t)
    f = FlightData(time_s=t, pos_ned_m=np.zeros((n, 3)), quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                   motor_rad_s=np.arange(n * 4, dtype=float).reshape(n, 4))
    cut = analysis.mission_flight(f, start_s=102.0, duration_s=3.0)
    assert np.allclose(cut.time_s, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    assert cut.motor_rad_s.shape == (7, 4) and cut.motor_rad_s[0, 0] == 16.0
    assert cut.vel_ned_m_s is None
    with pytest.raises(ValueError, match="no sample"):
        analysis.mission_flight(f, start_s=200.0, duration_s=1.0)


def test_the_mission_start_marker_reads_back_and_names_its_run():
    msg = wire.marker("eso", 123456)
    text = str(msg.text)
    assert len(text) <= wire.STATUSTEXT_CHARS
    assert wire.read_marker(text) == (123456, "eso", False)
    long_name = "r" * 60
    t0, name, cut = wire.read_marker(str(wire.marker(long_name, 5).text))
    assert t0 == 5 and cut and long_name.startswith(name)
    assert wire.read_marker("Armed in HOLD") is None


def test_tracking_errors_against_the_echoed_targets():
    lp = mavlink.MAVLink_local_position_ned_message(0, 0.0, 0.0, -2.99, 0, 0, 0)
    q = quat_from_euler(0.0, 0.0, math.radians(1.0))
    att = mavlink.MAVLink_attitude_quaternion_message(0, *q, 0, 0, 0, [0, 0, 0, 0])
    pt = mavlink.MAVLink_position_target_local_ned_message(0, 1, 0, 0.0, 0.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0)
    at = mavlink.MAVLink_attitude_target_message(0, 0, [1.0, 0, 0, 0], 0, 0, 0, 0)
    e_pos, e_att = fly.tracking_errors(lp, att, pt, at)
    assert e_pos == pytest.approx(0.01, abs=1e-6) and e_att == pytest.approx(1.0, abs=1e-6)
    assert all(math.isnan(e) for e in fly.tracking_errors(None, None, pt, at))


def test_replay_schedule_keeps_the_vehicles_records_in_order_from_the_start_offset_at_speed():
    recs = [replay.Record(1000.0 + k * 0.1, bytes([k]), 1 if k % 3 else 255, 1) for k in range(30)]
    plan = replay.schedule(recs, system_id=1, start_s=1.0, speed=2.0)
    sent = [p[0] for _, p in plan]
    assert sent == [k for k in range(30) if k % 3 and 1000.0 + k * 0.1 >= 1000.1 + 1.0]
    offsets = [o for o, _ in plan]
    assert offsets == pytest.approx([(0.1 * k - 1.1) / 2.0 for k in sent], abs=1e-9)


def test_replay_play_waits_for_each_packets_offset():
    now = [0.0]
    sent = []
    replay.play([(0.0, b"a"), (0.3, b"b"), (0.31, b"c")], lambda p: sent.append((now[0], p)),
                clock=lambda: now[0], sleep=lambda s: now.__setitem__(0, now[0] + s))
    assert [p for _, p in sent] == [b"a", b"b", b"c"]
    assert [t for t, _ in sent] == pytest.approx([0.0, 0.3, 0.31], abs=1e-9)


def test_comparison_table_has_a_row_per_run_and_source():
    entry = report.RunEntry("case_c", "eso", {"headless": {"position_rms_m": 0.001}, "flown": {"position_rms_m": 0.002}})
    table = report.comparison_table([entry])
    assert table.count("<tr") == 3 and "0.0010" in table and "0.0020" in table and "case_c/eso" in table


def test_certificate_table_shows_each_bound_and_the_verdict():
    cert = {"theorem_4_position": {"theorem": "Theorem 4", "what": "|p_e| <= (eps_v + beta) / k", "unit": "m",
                                   "bound": 0.816, "measured": 0.7821, "holds": True, "constants": {}},
            "assumption_1_force_rate": {"theorem": "Assumption 1", "what": "rate", "unit": "N/s", "bound": 1.0,
                                        "measured": 3.2, "holds": False, "constants": {}}}
    table = report.certificate_table({"certificate": cert})
    assert table.count("<tr") == 3 and "0.816" in table and "0.7821" in table
    assert "holds" in table and "FAILS" in table and "&lt;=" in table and "tight bound" in table
    assert report.certificate_table({}) == ""
    row = report.comparison_table([report.RunEntry("c", "eso", {"headless": {"certificate_holds": False}})])
    assert "FAILS" in row
