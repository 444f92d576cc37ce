"""Telemetry schedules in simulation time, and pacing against the wall clock."""

import pytest

from tiltsitl.base import geodesy
from tiltsitl.base import params
from tiltsitl.sitl import clock
from tiltsitl.sitl.clock import Pacer
from tiltsitl.sitl.protocol import streams
from tiltsitl.telemetry import messages as telemetry


def counts(schedule, seconds, step_s=0.002):
    n = {}
    for k in range(round(seconds / step_s)):
        for name in schedule.due(k * step_s):
            n[name] = n.get(name, 0) + 1
    return n


def test_default_link_rates_send_position_and_attitude_at_50_hz():
    n = counts(streams.Schedule(streams.link_rates_hz(1.0)), 2.0)
    for name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "ATTITUDE_QUATERNION",
                 "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS", "DEBUG_VECT"):
        assert n[name] == 100, name
    assert n["HEARTBEAT"] == 2 and n["SYS_STATUS"] == 2 and n["EXTENDED_SYS_STATE"] == 2


def test_the_log_keeps_the_headless_rates():
    assert streams.DEFAULT_RATE_HZ.items() >= telemetry.DEFAULT_RATE_HZ.items()


def test_a_slowed_down_simulation_still_sends_a_heartbeat_every_wall_second():
    assert streams.link_rates_hz(0.25)["HEARTBEAT"] == pytest.approx(4.0)
    assert streams.link_rates_hz(20.0)["HEARTBEAT"] == 1.0


def test_set_interval_starts_at_once_and_none_stops():
    s = streams.Schedule(streams.DEFAULT_RATE_HZ)
    s.due(0.0)
    s.set_interval("HEARTBEAT", 0.5, 0.1)
    assert "HEARTBEAT" in s.due(0.1) and "HEARTBEAT" not in s.due(0.4)   # at once, then on the 0.5 s grid from 0
    assert "HEARTBEAT" in s.due(0.5) and "HEARTBEAT" not in s.due(0.9) and "HEARTBEAT" in s.due(1.0)
    s.set_interval("HEARTBEAT", None, 0.6)
    assert all("HEARTBEAT" not in s.due(t / 10) for t in range(6, 40))
    s.reset("HEARTBEAT", 4.0)
    assert s.interval_s["HEARTBEAT"] == 1.0


def test_streams_asked_at_different_steps_share_the_instants_of_their_interval_after_the_first():
    # a GCS's burst of SET_MESSAGE_INTERVALs (10 Hz) handled over three control steps: after the first message of
    # each (at once), every one is due at the multiples of 0.1 s, so the vehicle's logic runs 10 times a second
    s = streams.Schedule({})
    for name, t in (("LOCAL_POSITION_NED", 2.501), ("ATTITUDE", 2.503), ("ALTITUDE", 2.504)):
        s.set_interval(name, 0.1, t)
        assert s.due(t) == [name]
    instants = {}
    for k in range(2505, 3301):   # every control step of 1 kHz up to 3.3 s
        for name in s.due(k / 1000):
            instants.setdefault(k, []).append(name)
    assert sorted(instants) == list(range(2600, 3301, 100))
    assert all(len(names) == 3 for names in instants.values())



def test_a_late_schedule_skips_instead_of_bursting():
    s = streams.Schedule({"LOCAL_POSITION_NED": 50.0})
    assert s.due(0.0) == ["LOCAL_POSITION_NED"]
    assert s.due(1.0) == ["LOCAL_POSITION_NED"] and s.due(1.001) == []
    assert s.next_due_s == pytest.approx(1.02)


def test_every_data_stream_group_names_known_streams():
    for group in streams.DATA_STREAMS.values():
        assert set(group) <= set(streams.NAMES)


def test_home_defaults_agree_with_telemetry():
    home = geodesy.Home()
    assert (params.BY_NAME["SIM_HOME_LAT"].default, params.BY_NAME["SIM_HOME_LON"].default,
            params.BY_NAME["SIM_HOME_ALT"].default) == (home.lat_deg, home.lon_deg, home.alt_m)


def test_pacer_waits_when_ahead_and_steps_when_behind():
    p = Pacer(speed=4.0, wall_s=100.0, sim_s=0.0)
    assert p.ahead_wall_s(sim_s=2.0, wall_s=100.0) == pytest.approx(0.5)   # 2 s of sim are 0.5 s of wall
    assert p.ahead_wall_s(sim_s=2.0, wall_s=101.0) == pytest.approx(-0.5)


def test_pacer_reports_the_speed_it_achieves_when_it_cannot_keep_up_and_when_it_recovers():
    p = Pacer(speed=10.0, wall_s=0.0, sim_s=0.0)
    notes = []
    sim = 0.0
    for k in range(1, 501):  # 5 s of wall at x5: behind
        sim += 0.05
        notes.append(p.check(sim, k * 0.01))
    said = [n for n in notes if n]
    assert len(said) == 1 and "Cannot keep up with speed x10: running at x5.0" in said[0]
    assert p.lagging
    for k in range(501, 1001):  # then at x10
        sim += 0.1
        notes.append(p.check(sim, k * 0.01))
    assert [n for n in notes[500:] if n] == ["Keeping up with speed x10 again"]
    assert not p.lagging
    assert p.achieved(sim, 10.0) == pytest.approx(7.5)


def test_pacer_repeats_the_report_while_it_stays_behind():
    p = Pacer(speed=10.0, wall_s=0.0, sim_s=0.0)
    said = [n for k in range(1, 2501) if (n := p.check(k * 0.01, k * 0.01))]  # x1 for 25 s
    assert len(said) == 1 + int((25.0 - clock.WINDOW_WALL_S) // clock.REPEAT_WALL_S)


def test_pacer_rejects_a_speed_that_is_not_positive():
    with pytest.raises(ValueError, match="speed"):
        Pacer(0.0, 0.0, 0.0)


def test_a_fast_run_chunks_within_one_telemetry_period():
    """Below x10 a cycle is one control period; faster runs hold more control periods per cycle (0.2 ms
    of wall time), but never beyond one fast-telemetry period (50 Hz: 20 ms at 1 kHz)."""
    from tiltsitl.sitl import server

    assert [server.cycle_steps(s, 1000.0) for s in (1, 10, 20, 50, 100, 200, 1000)] == [1, 2, 4, 10, 20, 20, 20]
    assert server.cycle_steps(100, 250.0) == 5


def test_a_schedule_not_looked_at_resumes_on_its_own_grid():
    # a link nobody listened to is not looked at; when someone comes, each stream sends once and goes on
    # at the instants it would have had (k / rate from its start), not from the moment it came back
    s = streams.Schedule({"LOCAL_POSITION_NED": 50.0, "HEARTBEAT": 1.0})
    assert s.due(0.0) == ["HEARTBEAT", "LOCAL_POSITION_NED"]
    assert s.due(3.7123) == ["HEARTBEAT", "LOCAL_POSITION_NED"]
    assert s.next_due_s == pytest.approx(3.72)
    assert s.due(3.719) == [] and s.due(3.72) == ["LOCAL_POSITION_NED"] and s.due(3.74) == ["LOCAL_POSITION_NED"]
    assert s.due(4.0) == ["HEARTBEAT", "LOCAL_POSITION_NED"]


def test_the_next_due_time_is_the_soonest_slot_of_the_streams_on_after_any_look():
    """Against the streams' own next slots, after looks at random times (some behind, some early) and
    interval changes: ``next_due_s`` is their minimum, and nothing is due before it."""
    import random
    rng = random.Random(7)
    sched = streams.Schedule(streams.link_rates_hz(1.0))
    t = 0.0
    for k in range(300):
        t += rng.choice([1e-3, 7e-3, 0.02, 0.35, 1.7])
        if k % 37 == 0:
            sched.set_interval(rng.choice(streams.NAMES), rng.choice([None, 0.05, 0.3]), t)
        sched.due(t)
        on = [sched._next[n] for n in streams.NAMES if sched.interval_s[n] is not None]
        assert sched.next_due_s == min(on)
        assert sched.due(sched.next_due_s - 1e-6) == []
