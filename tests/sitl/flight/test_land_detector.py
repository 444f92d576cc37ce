"""The land detector (ground contact -> maybe landed -> landed, each held for its time) drives
EXTENDED_SYS_STATE and disarms COM_DISARM_LAND s after a landing in every mode (OFFBOARD and AUTO.LAND
here, over UDP with two values of the parameter; the navigator's tests land AUTO.MISSION and AUTO.RTL),
never with COM_DISARM_LAND 0 or less, and COM_DISARM_PRFLT s after arming a vehicle that never takes off."""

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, Gcs, Server, free_udp_port, offboard_hover, position_target

from tiltsitl.mavlink import modes

pytestmark = pytest.mark.slow(50)  # about 50 s on an idle machine: started early in a parallel run

C = mavlink


def test_offboard_touchdown_goes_contact_maybe_landed_landed_then_disarms_after_com_disarm_land():
    b = offboard_hover(3.0, z=-1.0)
    d = b.vehicle.land_detector
    hover = []
    b.run(1.0, each=lambda: (b.send(position_target(0.0, 0.0, -1.0)), hover.append(d.ground_contact)))
    assert not any(hover) and not d.landed            # hovering holds its weight: no ground contact
    trace = []

    def each():
        b.send(position_target(0.0, 0.0, 0.5))        # a target below the ground: it sets down and pushes
        trace.append((b.fleet.t, b.vehicle.landed, d.ground_contact, d.maybe_landed, d.landed, b.vehicle.armed,
                      b.vehicle.landed_state))
    b.run(12.0, each=each)
    touch = next(t for t, ground, *_ in trace if ground)
    contact = next(t for t, _, c, *_ in trace if c)
    maybe = next(t for t, _, _, m, *_ in trace if m)
    landed = next(t for t, _, _, _, lnd, *_ in trace if lnd)
    disarmed = next(t for t, *_, armed, _ in trace if not armed)
    trig = b.store.get("LNDMC_TRIG_TIME")
    assert touch <= contact < maybe < landed < disarmed
    assert maybe - contact >= trig / 3 - 0.01 and landed - maybe >= trig - 0.01
    assert abs(disarmed - landed - b.store.get("COM_DISARM_LAND")) < 0.01
    assert b.vehicle.mode == modes.OFFBOARD
    assert "Landed, disarmed after 2 s (COM_DISARM_LAND)" in b.texts()
    states = [s for *_, s in trace]
    assert C.MAV_LANDED_STATE_ON_GROUND in states and states[0] == C.MAV_LANDED_STATE_IN_AIR
    assert [m for m in b.read() + b.inbox if m.get_type() == "EXTENDED_SYS_STATE"][-1].landed_state \
        == C.MAV_LANDED_STATE_ON_GROUND


def test_armed_on_the_ground_without_a_takeoff_disarms_after_com_disarm_prflt():
    b = Bench()
    assert b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == C.MAV_RESULT_ACCEPTED
    armed_at = b.fleet.t
    while b.vehicle.armed and b.fleet.t < armed_at + 20.0:
        b.step()
    assert abs(b.fleet.t - armed_at - b.store.get("COM_DISARM_PRFLT")) < 0.01
    assert "Disarmed: no takeoff within 10 s of arming (COM_DISARM_PRFLT)" in b.texts()
    never = Bench(COM_DISARM_PRFLT=-1)
    never.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    never.run(12.0)
    assert never.vehicle.armed


def interval(gcs, name, period_us, each):
    assert gcs.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(C, f"MAVLINK_MSG_ID_{name}"), period_us,
                       each=each).result == C.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("how, delay_s", [("AUTO.LAND", 1.0), ("OFFBOARD", 3.0)])
def test_on_the_server_the_disarm_comes_com_disarm_land_after_landed_by_the_vehicles_clock(how, delay_s):
    """The delay from EXTENDED_SYS_STATE ON_GROUND (the detector's landed) to the HEARTBEAT's armed bit
    cleared, both stamped with the vehicle's time_boot_ms (the latest ATTITUDE, 50 Hz on a network link):
    COM_DISARM_LAND, set to 1 s for AUTO.LAND and 3 s for OFFBOARD (the default 2 s fits neither)."""
    port = free_udp_port()
    gcs = Gcs(port)
    stream = {"target": position_target(0.0, 0.0, -1.5), "sent": 0.0}

    def each():
        if time.monotonic() - stream["sent"] >= 0.05:
            stream["sent"] = time.monotonic()
            gcs.mav.send(stream["target"])
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "2",
                    "--param", f"COM_DISARM_LAND={delay_s:g}") as srv:
            gcs.connect()
            for name in ("HEARTBEAT", "EXTENDED_SYS_STATE"):
                interval(gcs, name, 50_000, each)
            assert gcs.command(C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD,
                               each=each).result == C.MAV_RESULT_ACCEPTED
            assert gcs.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=each).result == C.MAV_RESULT_ACCEPTED
            gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == C.MAV_LANDED_STATE_IN_AIR, 30.0, each)
            gcs.wait("LOCAL_POSITION_NED", lambda m: abs(m.z + 1.5) < 0.1, 30.0, each)
            if how == "AUTO.LAND":
                assert gcs.command(C.MAV_CMD_NAV_LAND, each=each).result == C.MAV_RESULT_ACCEPTED
            else:
                stream["target"] = position_target(0.0, 0.0, 0.5)   # below the ground: it sets down, stays OFFBOARD
            clock_ms, on_ground_ms, deadline = 0, None, time.monotonic() + 60.0
            while time.monotonic() < deadline:
                each()
                m = gcs.pump(0.02)
                if m is None:
                    continue
                if m.get_type() == "ATTITUDE":
                    clock_ms = m.time_boot_ms
                elif m.get_type() == "EXTENDED_SYS_STATE" and on_ground_ms is None \
                        and m.landed_state == C.MAV_LANDED_STATE_ON_GROUND:
                    on_ground_ms = clock_ms
                elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == C.MAV_COMP_ID_AUTOPILOT1 \
                        and not m.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED:
                    break
            else:
                raise AssertionError(f"not disarmed within 60 s: {gcs.texts}")
            assert on_ground_ms is not None
            measured_s = (clock_ms - on_ground_ms) / 1e3
            print(f"{how}: COM_DISARM_LAND {delay_s:g} s, measured {measured_s:.3f} s")
            assert abs(measured_s - delay_s) < 0.12   # two 20 Hz streams and a 50 Hz clock
            assert srv.stop() == 0
        what = "Landing complete" if how == "AUTO.LAND" else "Landed"
        assert f"{what}, disarmed after {delay_s:g} s (COM_DISARM_LAND)" in srv.console()
    finally:
        gcs.close()


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_com_disarm_land_zero_or_negative_keeps_it_armed_on_the_ground(value):
    b = offboard_hover(3.0, z=-1.0, COM_DISARM_LAND=value)
    assert b.command(C.MAV_CMD_NAV_LAND)[0].result == C.MAV_RESULT_ACCEPTED
    b.run(12.0)
    assert b.vehicle.landed and b.vehicle.land_detector.landed and b.vehicle.armed
    assert b.vehicle.landed_state == C.MAV_LANDED_STATE_ON_GROUND and b.vehicle.mode == modes.LAND
    assert f"Landing complete, armed on the ground (COM_DISARM_LAND {value:g}: no auto-disarm)" in b.texts()


def test_thresholds_read_from_the_store_follow_a_parameter_set_and_a_plain_store_is_read_every_time():
    """``params.Derived`` (the land detector's thresholds): a ParamStore's value once set is the one read
    next; a store with no change count (a dict's get) is read again at every look."""
    import numpy as np

    from tiltsitl.base.params import ROW, Derived
    from tiltsitl.sitl.protocol.params import ParamStore
    store = ParamStore(np.zeros(ROW.size))
    limits = Derived(store, ("LNDMC_TRIG_TIME", "COM_DISARM_LAND"))
    assert limits.values() == (1.0, 2.0)
    store.set("lndmc_trig_time", 3.5)
    assert limits.values() == (3.5, 2.0)
    plain = {"LNDMC_TRIG_TIME": 1.0, "COM_DISARM_LAND": 2.0}
    seen = Derived(plain, ("LNDMC_TRIG_TIME", "COM_DISARM_LAND"))
    assert seen.values() == (1.0, 2.0)
    plain["COM_DISARM_LAND"] = 4.0
    assert seen.values() == (1.0, 4.0)
