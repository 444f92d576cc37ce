"""The land detector (ground contact -> maybe landed -> landed, each held for its time) drives
EXTENDED_SYS_STATE and disarms COM_DISARM_LAND s after a landing in any mode (OFFBOARD here), and
COM_DISARM_PRFLT s after arming a vehicle that never takes off."""

from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, offboard_hover, position_target

from tiltsitl.mavlink import modes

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
