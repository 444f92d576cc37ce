"""The battery (``flight.battery``): the power model against independent facts (the hover power of the
airframe in closed form, the sag I R with P = V I, the energy balance of the cell's EMF over a drain),
PX4 SITL's timed drain (SIM_BAT_DRAIN, SIM_BAT_MIN_PCT) as its BatterySimulator.cpp computes it,
BATTERY_STATUS and SYS_STATUS as PX4 fills them (one pass for a swarm's vehicles), the low-battery
failsafe with each COM_LOW_BAT_ACT and the arming refusal below BAT_CRIT_THR; over UDP, MAVSDK's
Telemetry.battery() and Action read them while the pack drains fast."""

import asyncio
import math

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, Server, free_udp_port, offboard_hover, until

from tiltsitl.base import airframe
from tiltsitl.base import geodesy
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import PARAMS
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight import battery
from tiltsitl.sitl.flight.battery import Battery
from tiltsitl.sitl.flight.vehicle import Vehicle
from tiltsitl.sitl.protocol import replies
from tiltsitl.telemetry import batch_encoder as be
from tiltsitl.telemetry import messages as T

AF = airframe.load()


class Params:
    def __init__(self, **values):
        self.values = {p.name: float(p.default) for p in PARAMS} | values

    def get(self, name):
        return self.values[name]


def pack(**params) -> Battery:
    """The paper airframe's pack with the registry's defaults and ``params``."""
    return Battery(Params(**params), AF.kf_n_s2, AF.cd_m)


def drain(b: Battery, seconds: float, motor_rad_s, armed=True, dt=0.02, t0=0.0):
    """Update ``b`` every dt for ``seconds``; the states, one per update after the first."""
    b.update(t0, motor_rad_s, armed)
    return [b.update(t0 + k * dt, motor_rad_s, armed) for k in range(1, round(seconds / dt) + 1)]


# --- the power model against independent facts ----------------------------------------------------

def test_hover_draws_the_closed_form_power_of_the_airframe():
    """Hovering on the real core, the pack delivers c_d m g sqrt(m g / 4 k_f) / SIM_BAT_EFF + SIM_BAT_AVION_W:
    the torque closed form from the weight alone, against the motor speeds the controller settled on."""
    b = offboard_hover(3.0)
    weight = AF.mass_kg * AF.gravity_m_s2
    closed_form = AF.cd_m * weight * math.sqrt(weight / (4 * AF.kf_n_s2))
    store = b.store
    want = closed_form / store.get("SIM_BAT_EFF") + store.get("SIM_BAT_AVION_W")
    assert b.vehicle.battery.power_w == pytest.approx(want, rel=1e-3)
    assert closed_form == pytest.approx(1714.0, rel=1e-3)   # 2.27 kg on a c_d of 0.18 m: 1.7 kW of rotor power


def test_the_sag_is_the_current_times_the_internal_resistance_and_v_times_i_the_load():
    b = pack()
    n = np.array([500.0, 520.0, 480.0, 510.0])
    (s,) = drain(b, 0.02, n)
    get = b._params.get
    cells = get("BAT1_N_CELLS")
    v_oc = cells * get("BAT1_V_CHARGED")           # full: the charged cell voltage
    r = cells * get("BAT1_R_INTERNAL")
    load_w = AF.cd_m * AF.kf_n_s2 * float(np.sum(n ** 3)) / get("SIM_BAT_EFF") + get("SIM_BAT_AVION_W")
    assert v_oc - s.voltage_v == pytest.approx(s.current_a * r, rel=1e-12)
    assert s.voltage_v * s.current_a == pytest.approx(load_w, rel=1e-12)
    assert s.voltage_v < v_oc - 1.0   # a visible sag at this load
    (stiff,) = drain(pack(BAT1_R_INTERNAL=-1.0), 0.02, n)   # no resistance: no sag, I = P / V
    assert stiff.voltage_v == pytest.approx(v_oc) and stiff.current_a == pytest.approx(load_w / v_oc)


def test_the_cells_emf_work_over_a_drain_is_the_energy_delivered_plus_the_heat_in_the_resistance():
    """60 s at a constant load: the energy delivered is P t; the EMF's work, closed form for PX4's linear
    V_oc(soc) = a + b soc with soc = 1 - Q / C: (a + b) Q - b Q^2 / 2C, equals it plus sum I^2 R dt; the
    charge drawn is the capacity's share lost."""
    b, dt, seconds = pack(SIM_BAT_MIN_PCT=0.0), 0.02, 60.0
    states = drain(b, seconds, [450.0] * 4, dt=dt)
    p = b.power_w
    get = b._params.get
    cells, r = get("BAT1_N_CELLS"), get("BAT1_N_CELLS") * get("BAT1_R_INTERNAL")
    a, slope = cells * get("BAT1_V_EMPTY"), cells * (get("BAT1_V_CHARGED") - get("BAT1_V_EMPTY"))
    capacity_c = get("BAT1_CAPACITY") * 3.6
    q = sum(s.current_a for s in states) * dt
    heat = sum(s.current_a ** 2 for s in states) * r * dt
    last = states[-1]
    assert last.energy_j == pytest.approx(p * seconds, rel=1e-9)
    assert (a + slope) * q - slope * q * q / (2 * capacity_c) == pytest.approx(last.energy_j + heat, rel=1e-4)
    assert last.consumed_mah == pytest.approx(q / 3.6, rel=1e-12)
    assert 1.0 - last.soc == pytest.approx(q / capacity_c, rel=1e-12)
    assert 0.2 < 1.0 - last.soc < 0.5   # a real part of the pack was drawn


def test_the_charge_stays_over_a_disarm_and_never_falls_below_sim_bat_min_pct():
    b = pack(BAT1_CAPACITY=100.0)
    drain(b, 10.0, [450.0] * 4)
    assert b.state.soc == pytest.approx(0.5)                   # the floor, PX4's default 50 %
    left = drain(b, 1.0, [0.0] * 4, armed=False, t0=10.0)[-1]
    assert left.soc == pytest.approx(0.5) and left.consumed_mah > 100.0   # still drawn, still held at the floor


# --- PX4 SITL's timed drain ---------------------------------------------------------------------------

def test_sim_bat_drain_drains_linearly_while_armed_stops_at_sim_bat_min_pct_and_refills_when_disarmed():
    """BatterySimulator.cpp: soc -= dt / SIM_BAT_DRAIN while armed, >= SIM_BAT_MIN_PCT, 1 when disarmed;
    V = cells (V_empty + soc (V_charged - V_empty)), no current measured."""
    b = pack(SIM_BAT_DRAIN=20.0, SIM_BAT_MIN_PCT=30.0)
    get = b._params.get
    empty, charged = get("BAT1_V_EMPTY"), get("BAT1_V_CHARGED")
    volts = (lambda soc: get("BAT1_N_CELLS") * (empty + soc * (charged - empty)))   # noqa: E731
    s = drain(b, 5.0, [900.0] * 4)[-1]                    # the load does not matter
    assert s.soc == pytest.approx(0.75) and s.voltage_v == pytest.approx(volts(0.75))
    assert s.current_a is None and s.consumed_mah is None and s.energy_j is None
    s = drain(b, 11.0, [900.0] * 4, t0=5.0)[-1]
    assert s.soc == pytest.approx(0.30) and s.voltage_v == pytest.approx(volts(0.30))
    s = drain(b, 0.1, [0.0] * 4, armed=False, t0=16.0)[-1]
    assert s.soc == 1.0 and s.voltage_v == pytest.approx(volts(1.0))


# --- the messages -------------------------------------------------------------------------------------

def test_battery_status_and_sys_status_carry_the_pack_as_px4_fills_them():
    b = pack()
    s = drain(b, 2.0, [450.0] * 4)[-1]
    values = replies.battery_values(s)
    m = T.message_from_fields(mavlink.MAVLink_battery_status_message, replies.battery_status_fields(1, values))
    assert m.voltages == [round(s.voltage_v * 1e3)] + [65535] * 9   # PX4: the total in the first cell's field
    assert m.current_battery == round(s.current_a * 100) and m.current_consumed == round(s.consumed_mah)
    assert m.energy_consumed == round(s.energy_j / 100) and m.battery_remaining == round(s.soc * 100)
    assert m.time_remaining == int(s.time_remaining_s) and m.temperature == 32767
    assert m.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK and m.voltages_ext == [0] * 4
    sys = T.message_from_fields(mavlink.MAVLink_sys_status_message, replies.sys_status_fields(1, 0, battery=values))
    bit = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    assert sys.onboard_control_sensors_present & sys.onboard_control_sensors_health & bit
    assert (sys.voltage_battery, sys.current_battery, sys.battery_remaining) == (
        round(s.voltage_v * 1e3), round(s.current_a * 100), round(s.soc * 100))
    off = replies.battery_values(drain(pack(SIM_BAT_ENABLE=0), 1.0, [450.0] * 4)[-1])
    m = T.message_from_fields(mavlink.MAVLink_battery_status_message, replies.battery_status_fields(1, off))
    assert m.voltages == [65535] * 10 and (m.current_battery, m.battery_remaining) == (-1, -1)
    assert m.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_UNDEFINED
    sys = T.message_from_fields(mavlink.MAVLink_sys_status_message, replies.sys_status_fields(1, 0, battery=off))
    assert not sys.onboard_control_sensors_present & bit and sys.voltage_battery == 65535


def test_a_pack_above_65_v_is_split_over_the_voltage_fields_as_px4_does():
    values = replies.battery_values(battery.BatteryState(voltage_v=67.2, soc=1.0, n_cells=16))
    m = T.message_from_fields(mavlink.MAVLink_battery_status_message, replies.battery_status_fields(1, values))
    assert m.voltages[:3] == [65534, 67200 - 65534, 65535] and sum(m.voltages[:2]) == 67200


def test_a_swarms_battery_status_is_framed_in_one_pass_byte_for_byte_as_pymavlink_packs_it():
    """Three vehicles' packs (one timed, one off) gathered as a swarm gathers its contexts."""
    states = [drain(pack(), 3.0, [450.0] * 4)[-1], drain(pack(SIM_BAT_DRAIN=30.0), 3.0, [0.0] * 4)[-1],
              drain(pack(SIM_BAT_ENABLE=0), 1.0, [0.0] * 4)[-1]]
    rows = np.zeros((3, OUT.size))
    contexts = [be.RowContext(geodesy.Home(), 1300.0, armed=True, custom_mode=modes.HOLD,
                              system_status=mavlink.MAV_STATE_ACTIVE, values=replies.battery_values(s)) for s in states]
    mavs = [mavlink.MAVLink(None, srcSystem=k + 1, srcComponent=1) for k in range(3)]
    packed = be.pack(rows, [be.Job(mavs[k], k, ("BATTERY_STATUS",)) for k in range(3)],
                     be.RowContext.of_vehicles(contexts), replies.BATCHED_STREAMS)
    for k, s in enumerate(states):
        want = T.message_from_fields(mavlink.MAVLink_battery_status_message,
                                     replies.battery_status_fields(1, replies.battery_values(s)))
        assert packed.packets[k] == [want.pack(mavlink.MAVLink(None, srcSystem=k + 1, srcComponent=1))]
    assert replies.BATTERY_VALUES == tuple(replies.battery_values(states[0]))


# --- the failsafe and arming --------------------------------------------------------------------------

def flying_vehicle(**params) -> Vehicle:
    v = Vehicle(Params(**params), AF)
    assert v.arm(0.0) == mavlink.MAV_RESULT_ACCEPTED
    v.events.clear()
    return v


def fly(v: Vehicle, t0: float, t1: float, dt: float = 0.05) -> list[str]:
    """Update ``v`` in the air, 50 m from home at 10 m (a Return there flies home: it is not landing yet),
    from t0 to t1; the texts it said."""
    row = np.zeros(OUT.size)
    row[OUT["quat"]] = (1.0, 0.0, 0.0, 0.0)
    row[OUT["pos_ned_m"]] = (50.0, 0.0, -10.0)
    row[OUT["cmd_force_ned_n"]] = (0.0, 0.0, -AF.mass_kg * AF.gravity_m_s2)   # hovering: no ground contact
    texts = []
    for k in range(round((t1 - t0) / dt) + 1):
        v.update(t0 + k * dt, row)
        texts += [e.text for e in v.events]
        v.events.clear()
    return texts


# 100 s timed drain from full: low below 15 % at 85 s, critical below 7 % at 93 s, emergency below 5 % at 95 s
TIMED = {"SIM_BAT_DRAIN": 100.0, "SIM_BAT_MIN_PCT": 0.0, "COM_FAIL_ACT_T": 0.0}


@pytest.mark.parametrize("action, at_critical, at_emergency, texts", [
    (0, modes.HOLD, modes.HOLD, ("Low battery level! Return advised", "Critical battery level!, landing advised",
                                 "Dangerous battery level!, please land!")),
    (1, modes.RTL, modes.RTL, ("Critical battery level!, executing RTL", "Dangerous battery level!, executing RTL")),
    (2, modes.LAND, modes.LAND, ("Critical battery level!, landing aircraft",
                                 "Dangerous battery level!, executing landing")),
    (3, modes.RTL, modes.LAND, ("Critical battery level!, executing RTL",
                                "Dangerous battery level!, executing landing")),
], ids=["0-warn", "1-return", "2-land", "3-return-then-land"])
def test_com_low_bat_act_warns_returns_or_lands_at_px4s_levels(action, at_critical, at_emergency, texts):
    v = flying_vehicle(COM_LOW_BAT_ACT=action, **TIMED)
    said = fly(v, 0.0, 84.9)
    assert v.mode == modes.HOLD and not said
    said += fly(v, 85.0, 86.0)
    assert said == ["Low battery level! Return advised"] and v.mode == modes.HOLD   # low only warns
    said += fly(v, 86.05, 93.5)
    assert v.mode == at_critical and v.battery.state.warning == battery.WARNING_CRITICAL
    said += fly(v, 93.55, 95.5)
    assert v.mode == at_emergency and v.battery.state.warning == battery.WARNING_EMERGENCY
    assert [t for t in texts if t not in said] == [], said


def test_the_failsafe_waits_com_fail_act_t_in_hold_before_returning():
    v = flying_vehicle(COM_LOW_BAT_ACT=3, **(TIMED | {"COM_FAIL_ACT_T": 1.0}))
    fly(v, 0.0, 93.1)
    assert v.mode == modes.HOLD and v.failsafes.pending is not None
    fly(v, 93.15, 94.2)
    assert v.mode == modes.RTL


def test_arming_is_refused_below_the_critical_level_and_allowed_when_sim_bat_min_pct_lifts_the_charge():
    """The power model keeps its charge on the ground: a 1 mAh pack drained by the avionics alone."""
    params = Params(BAT1_CAPACITY=1.0, SIM_BAT_MIN_PCT=0.0)
    v = Vehicle(params, AF)
    row = np.zeros(OUT.size)
    row[OUT["quat"]] = (1.0, 0.0, 0.0, 0.0)
    row[OUT.on_ground] = 1.0
    for k in range(200):   # 20 s of 5 W at 24 V: 1.2 mAh
        v.update(0.1 * k, row)
    assert v.battery.state.soc < params.get("BAT_CRIT_THR")
    assert v.arm(20.0) == mavlink.MAV_RESULT_DENIED
    assert v.events[-1].text.startswith("Arming denied: Low battery level")
    params.values["SIM_BAT_MIN_PCT"] = 80.0
    v.update(20.1, row)
    assert v.arm(20.2) == mavlink.MAV_RESULT_ACCEPTED


def test_an_injected_battery_failure_reads_empty_lands_and_clears():
    """PX4's FAILURE_UNIT_SYSTEM_BATTERY OFF: the empty cell voltage; the emergency level takes its action."""
    v = flying_vehicle(COM_LOW_BAT_ACT=2, COM_FAIL_ACT_T=0.0)
    fly(v, 0.0, 1.0)
    v.battery.force_empty = True
    said = fly(v, 1.05, 1.5)
    get = v._params.get
    assert v.battery.state.voltage_v == pytest.approx(get("BAT1_N_CELLS") * get("BAT1_V_EMPTY"))
    assert v.mode == modes.LAND and "Dangerous battery level!, executing landing" in said
    v.battery.force_empty = False
    fly(v, 1.55, 2.0)
    assert v.battery.state.soc > 0.9 and v.battery.state.warning == battery.WARNING_EMERGENCY   # armed: it stays


def test_battery_status_comes_at_any_rate_set_message_interval_asks_and_on_request():
    b = Bench()
    battery_id = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
    ack, _ = b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, battery_id, 100_000)   # 10 Hz
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    b.read()
    b.run(2.0)
    sent = [m for m in b.read() if m.get_type() == "BATTERY_STATUS"]
    assert 19 <= len(sent) <= 21
    ack, replies = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, battery_id)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and [m.get_type() for m in replies] == ["BATTERY_STATUS"]


def test_a_threshold_out_of_range_is_refused_aloud_and_changes_nothing():
    b = Bench()
    replies = b.send(mavlink.MAVLink_param_set_message(1, 1, b"BAT_CRIT_THR", 2.0, mavlink.MAV_PARAM_TYPE_REAL32))
    (echo,) = [m for m in replies if m.get_type() == "PARAM_VALUE"]
    assert echo.param_value == pytest.approx(0.07) and b.store.get("BAT_CRIT_THR") == pytest.approx(0.07)
    assert any("BAT_CRIT_THR" in t and "out of range" in t for t in b.texts()), b.texts()
    b.run(2.5)   # still streaming the pack, nothing broken
    assert [m for m in b.read() + b.inbox if m.get_type() == "BATTERY_STATUS"][-1].battery_remaining == 100


# --- over UDP: MAVSDK ---------------------------------------------------------------------------------

SPEED = "4"
# a 600 mAh pack under a 2.5 kW hover lasts about 18 s: low and critical (Return) on the way to a point 10 m
# north, emergency (Land) 25 % of the pack later, while the Return climbs
FAST_DRAIN = {"BAT1_CAPACITY": 600, "SIM_BAT_MIN_PCT": 0, "COM_LOW_BAT_ACT": 3, "COM_FAIL_ACT_T": 0,
              "BAT_LOW_THR": 0.4, "BAT_CRIT_THR": 0.3}
NORTH_DEG = math.degrees(10.0 / geodesy.EARTH_RADIUS_M)   # 10 m north on the flat-earth map


async def battery_now(telemetry):
    """The latest battery MAVSDK received, once it has one (a voltage)."""
    async for value in telemetry.subscribe_battery():
        if value.voltage_v > 0.0:
            return value


async def battery_flight(port: int, texts: list[str]):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    args = ["--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED]
    for name, value in FAST_DRAIN.items():
        args += ["--param", f"{name}={value}"]
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        with Server(*args) as srv:
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None, srv.console()
            action, telemetry = ActionAsync(system), TelemetryAsync(system)

            async def collect():
                async for t in telemetry.subscribe_status_text():
                    texts.append(t.text)
            collector = asyncio.ensure_future(collect())
            full = await asyncio.wait_for(battery_now(telemetry), 10.0)
            assert full.remaining_percent == pytest.approx(100.0, abs=0.5)
            assert full.voltage_v == pytest.approx(6 * 4.05, abs=0.05)   # disarmed: the avionics' 0.2 A barely sag it

            await action.arm()
            await action.takeoff()
            await until(lambda: _above(telemetry, 2.3), 20.0, "takeoff done")
            home = await telemetry.home()
            await action.goto_location(home.latitude_deg + NORTH_DEG, home.longitude_deg,
                                       home.absolute_altitude_m + 2.5, 0.0)
            await until(lambda: _in_mode(telemetry, FlightMode.RETURN_TO_LAUNCH), 40.0, "Return at critical")
            loaded = await asyncio.wait_for(battery_now(telemetry), 10.0)
            # the client's own numbers: V = V_oc(remaining) - I R, within the rounding of remaining (1 %)
            soc = loaded.remaining_percent / 100.0
            v_oc = 6 * (3.6 + soc * 0.45)
            assert loaded.current_battery_a > 50.0
            assert v_oc - loaded.voltage_v == pytest.approx(loaded.current_battery_a * 6 * 0.005, abs=0.03)
            await until(lambda: _in_mode(telemetry, FlightMode.LAND), 20.0, "Land at emergency")
            await until(lambda: _not(telemetry.armed), 60.0, "landed and disarmed")
            with pytest.raises(ActionError) as refused:
                await action.arm()
            assert refused.value.result == ActionResult.COMMAND_DENIED

            async def told():   # the refusal's STATUSTEXT may come after its COMMAND_ACK
                return any(t.startswith("Arming denied: Low battery level") for t in texts)
            await until(told, 10.0, "the arming refusal's text")
            collector.cancel()


async def _in_mode(telemetry, mode) -> bool:
    return await telemetry.flight_mode() == mode


async def _above(telemetry, height_m: float) -> bool:
    return (await telemetry.position()).relative_altitude_m > height_m


async def _not(value) -> bool:
    return not await value()


@pytest.mark.slow(11)   # seconds on an idle machine: make test-slow
def test_mavsdk_reads_the_battery_draining_into_return_then_land_and_arming_refused():
    texts: list[str] = []
    asyncio.run(asyncio.wait_for(battery_flight(free_udp_port(), texts), 150.0))
    for said in ("Low battery level! Return advised", "Critical battery level!, executing RTL",
                 "Dangerous battery level!, executing landing", "Arming denied: Low battery level"):
        assert any(t.startswith(said) for t in texts), texts
