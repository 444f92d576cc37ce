"""The swarm's flight logic as arrays (tiltsitl/sitl/flight/fleet_logic.py) against the per-vehicle path.

The battery's array step is Battery.update's arithmetic, bit for bit, on random packs. Then random fleets
(fences, batteries that run low, GCS links and offboard streams that stop, takeoffs, missions, landings)
fly twice through the one serve shell, once with the vectorised checks and once per vehicle, fed the same
messages at the same simulated times: every vehicle says the same texts at the same times, and ends in the
same state, to the bit.
"""

from __future__ import annotations

import argparse
import math
import random
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as C
from sitl_support import GCS_COMPONENT, GCS_SYSTEM, VELOCITY_MASK, position_target

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import modes, ports
from tiltsitl.mavlink.framing import Packer, Parser
from tiltsitl.mavlink.wire import param_field
from tiltsitl.sitl import cli, server
from tiltsitl.sitl.flight import fleet_logic
from tiltsitl.sitl.flight.battery import PARAMS as BATTERY_PARAMS
from tiltsitl.sitl.flight.battery import Battery

NAN = math.nan
KINDS = ("takeoff", "mission", "offboard", "drift")   # drift: an offboard velocity, out of the fence
MOTOR_FAIL_S = 7.0   # a holding ("takeoff") vehicle's motor stops: the ESC check must find it on either path
AF = airframe.load()


class Store(dict):
    def get(self, name):   # noqa: D102 - a parameter store of plain values
        return self[name]


def test_the_battery_step_over_arrays_is_battery_update_to_the_bit():
    rng = np.random.default_rng(7)
    packs, rows, motors = [], [], []
    for _ in range(200):
        store = Store(SIM_BAT_ENABLE=1.0, SIM_BAT_DRAIN=0.0, SIM_BAT_MIN_PCT=rng.choice([0.0, 20.0]),
                      SIM_BAT_EFF=rng.uniform(0.5, 0.9), SIM_BAT_AVION_W=rng.uniform(0.0, 10.0),
                      BAT1_N_CELLS=float(rng.integers(1, 7)), BAT1_V_EMPTY=3.5, BAT1_V_CHARGED=4.2,
                      BAT1_CAPACITY=rng.uniform(50.0, 5000.0), BAT1_R_INTERNAL=rng.choice([0.0, rng.uniform(0, 0.05)]),
                      BAT_LOW_THR=0.15, BAT_CRIT_THR=0.07, BAT_EMERGEN_THR=0.05)
        pack = Battery(store, AF.kf_n_s2, AF.cd_m)
        n = rng.uniform(0.0, AF.motor_max_rad_s, 4) * rng.choice([-1.0, 1.0], 4)
        pack.update(0.0, n, True)
        pack.update(rng.uniform(0.0, 100.0), n, True)     # a state of charge somewhere on the way down
        values = [store[k] for k in BATTERY_PARAMS]
        rows.append([pack._last_s, pack.soc, pack.charge_c, pack.energy_j, pack._warning, 1.0, *values[2:],
                     AF.kf_n_s2, AF.cd_m])
        motors.append(rng.uniform(0.0, AF.motor_max_rad_s, 4) * rng.choice([-1.0, 0.0, 1.0], 4))
        packs.append(pack)
    bat = np.array([r[:5] + [r[5]] + [r[6]] + r[7:] for r in rows])
    t = 101.0 + 0.02
    new = fleet_logic.battery_step(bat[:, [fleet_logic.BAT.index(k) for k in fleet_logic.BAT]], t, np.array(motors))
    for k, (pack, n) in enumerate(zip(packs, motors)):
        s = pack.update(t, n, True)
        assert new["soc"][k] == s.soc and new["voltage_v"][k] == s.voltage_v and new["current_a"][k] == s.current_a
        assert new["consumed_mah"][k] == s.consumed_mah and new["energy_j"][k] == s.energy_j
        assert new["warning"][k] == s.warning and new["power_w"][k] == pack.power_w
        assert (s.time_remaining_s is None and np.isnan(new["remaining_s"][k])) or new["remaining_s"][k] == s.time_remaining_s


# --- random fleets, flown twice -------------------------------------------------------------------------

def _shell(count: int, params: list[dict], fleet_logic_on: bool):
    """A serve shell of ``count`` vehicles (each its ``params``) on free ports, a listener on every port it
    sends to (so no send is refused and every link's telemetry runs alike in both runs)."""
    for _ in range(20):
        off = ports.free_port_offset(count)
        sinks = []
        try:
            for port in [ports.gcs_port(off)] + [ports.offboard_port(i, off) for i in range(count)]:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sinks.append(s)
                s.bind(("127.0.0.1", port))
                s.setblocking(False)
            break
        except OSError:
            for s in sinks:
                s.close()
    ns = argparse.Namespace(speed=1.0, home=None, airframe=None, signing_key=None, log=None, batch_datagrams=True,
                            ulog=None, count=count, lockstep=False, endpoint=[], sysid=None, port_offset=off,
                            spawn="grid:40", log_dir=None,
                            param=[f"{i}:{k}={v}" for i, p in enumerate(params) for k, v in p.items()])
    cfg = cli.configure(ns)
    cfg = server.ServeConfig(**{**cfg.__dict__, "fleet_logic": fleet_logic_on})
    shell = server.Shell(cfg, core.Fleet.create(AF, cfg.params))
    return shell, sinks


def _plans(rng: random.Random, count: int):
    params, plans = [], []
    for i in range(count):
        params.append({"BAT1_CAPACITY": round(rng.uniform(300.0, 900.0), 1), "SIM_BAT_MIN_PCT": 0, "COM_LOW_BAT_ACT": rng.randrange(4),
                       "GF_MAX_HOR_DIST": round(rng.uniform(3.0, 30.0), 2), "GF_ACTION": rng.randrange(1, 6),
                       "NAV_DLL_ACT": rng.randrange(4), "COM_DL_LOSS_T": round(rng.uniform(1.0, 4.0), 2),
                       "COM_FAIL_ACT_T": round(rng.uniform(0.5, 3.0), 2), "COM_OF_LOSS_T": round(rng.uniform(0.3, 1.5), 2),
                       "COM_OBL_RC_ACT": rng.choice([3, 4, 5]), "COM_DISARM_LAND": round(rng.uniform(0.5, 2.0), 2)})
        kind = KINDS[i % len(KINDS)]
        if kind == "drift":   # a fence it reaches
            params[-1]["GF_MAX_HOR_DIST"] = round(rng.uniform(3.0, 10.0), 2)
        reach = min(12.0, 0.6 * params[-1]["GF_MAX_HOR_DIST"])            # (a mission beyond the fence is refused)
        places = [(rng.uniform(-reach, reach), rng.uniform(-reach, reach), -rng.uniform(2.0, 5.0)) for _ in range(4)]
        plans.append({"kind": kind, "places": places, "land": rng.random() < 0.5,
                      "heartbeats_until_s": rng.choice([math.inf, rng.uniform(2.0, 12.0)]),
                      "offboard_s": (rng.uniform(3.5, 6.0), rng.uniform(7.0, 14.0))})
    return params, plans


def _mission(places, land: bool):
    items = [C.MAVLink_mission_item_int_message(0, 0, k, C.MAV_FRAME_LOCAL_NED, C.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                                0.0, 0.0, 0.0, NAN, round(n * 1e4), round(e * 1e4), z, 0)
             for k, (n, e, z) in enumerate(places)]
    if land:
        items.append(C.MAVLink_mission_item_int_message(0, 0, len(items), C.MAV_FRAME_LOCAL_NED, C.MAV_CMD_NAV_LAND, 0,
                                                        1, 0.0, 0.0, 0.0, NAN, 0, 0, 0.0, 0))
    return items


def drift_m_s(x: float, y: float, speed_m_s: float = 3.0) -> tuple[float, float]:
    """A horizontal velocity of ``speed_m_s`` towards (x, y)."""
    d = math.hypot(x, y)
    return speed_m_s * x / d, speed_m_s * y / d


class Driver:
    """Hands the messages of a ground station to one shell as its sockets would (``_dispatch``, ``woken``)."""

    def __init__(self, shell):
        self.shell = shell
        self.packer = Packer(GCS_SYSTEM, GCS_COMPONENT)
        self.texts: list = []
        for i, ap in enumerate(shell.autopilots):
            ap.console = lambda text, i=i: self.texts.append((round(shell.fleet.t, 6), i, text))

    def send(self, msg, vehicle: int | None = None, own: int = -1):
        """To ``vehicle`` (0-based) on its own listening port (``own`` 0: its offboard port), or on the shared
        GCS port by target_system."""
        (decoded,) = Parser().parse(self.packer.encode(msg))
        port = self.shell._own[vehicle][own] if vehicle is not None else self.shell.ports[0]
        self.shell.woken(sorted(set(self.shell._dispatch(decoded, port))))


def _fly(params, plans, fleet_logic_on: bool, duration_s: float):
    shell, sinks = _shell(len(params), params, fleet_logic_on)
    try:
        d = Driver(shell)
        heard: list[bytes] = []    # every datagram the shell sent, in order
        shell._step(1)
        # the telemetry kept cheap: LOCAL_POSITION_NED at 10 Hz on the GCS port, the rest off there and offboard
        stop = C.MAVLink_request_data_stream_message(0, 0, C.MAV_DATA_STREAM_ALL, 0, 0)
        d.send(stop)
        for i in range(len(plans)):
            d.send(stop, i, own=0)
        d.send(C.MAVLink_command_long_message(0, 0, C.MAV_CMD_SET_MESSAGE_INTERVAL, 0, C.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                              1e5, 0, 0, 0, 0, 0))
        hb = C.MAVLink_heartbeat_message(C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        for i, plan in enumerate(plans):
            d.send(hb, i)
            if plan["kind"] == "mission":
                items = _mission(plan["places"], plan["land"])
                d.send(C.MAVLink_mission_count_message(1 + i, 0, len(items), 0))
                for it in items:
                    it.target_system = 1 + i
                    d.send(it)
                d.send(C.MAVLink_command_long_message(1 + i, 0, C.MAV_CMD_DO_SET_MODE, 0, 1, modes.MAIN_AUTO,
                                                      modes.SUB_AUTO_MISSION, 0, 0, 0, 0))
        d.send(C.MAVLink_command_long_message(0, 0, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        for i, plan in enumerate(plans):
            if plan["kind"] != "mission":
                d.send(C.MAVLink_command_long_message(1 + i, 0, C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, NAN, NAN, NAN, NAN))
        tick_s, rate = 0.05, shell.rate_hz
        for k in range(1, round(duration_s / tick_s)):
            t = k * tick_s
            for i, plan in enumerate(plans):
                if k % 20 == 0 and t < plan["heartbeats_until_s"]:
                    d.send(hb, i)
                if plan["kind"] == "takeoff" and k == round(MOTOR_FAIL_S / tick_s):   # a motor stops while it holds
                    d.send(C.MAVLink_param_set_message(1 + i, 1, b"SIM_MOT_FAIL", param_field(1 + i % 4, C.MAV_PARAM_TYPE_INT32),
                                                       C.MAV_PARAM_TYPE_INT32))
                start, stop = plan["offboard_s"]
                if plan["kind"] in ("offboard", "drift") and start <= t < stop:
                    x, y, z = plan["places"][0]
                    d.send(position_target(x, y, z, target=1 + i) if plan["kind"] == "offboard" else
                           C.MAVLink_set_position_target_local_ned_message(0, 1 + i, 1, C.MAV_FRAME_LOCAL_NED,
                                                                           VELOCITY_MASK, NAN, NAN, NAN,
                                                                           *drift_m_s(x, y), 0.0, 0, 0, 0, 0, 0))
                    if t - tick_s < start:
                        d.send(C.MAVLink_command_long_message(1 + i, 0, C.MAV_CMD_DO_SET_MODE, 0, 1, modes.MAIN_OFFBOARD,
                                                              0, 0, 0, 0, 0))
            shell._catch_up(round(tick_s * rate), look=False)
            for s in sinks:
                while True:
                    try:
                        heard.append(s.recv(65536))
                    except BlockingIOError:
                        break
        states = [(ap.vehicle.mode, ap.vehicle.armed, ap.vehicle.battery.soc, ap.vehicle.battery.state,
                   ap.vehicle.failsafes.in_force, ap.vehicle.auto.mission.current) for ap in shell.autopilots]
        quiet = shell.logic.quiet_runs if shell.logic else 0
        return d.texts, states, shell.fleet.out.copy(), shell.fleet.x.copy(), quiet, heard
    finally:
        shell.close()
        for s in sinks:
            s.close()


def _said(datagrams: list[bytes]) -> list:
    """Every message of ``datagrams`` in order: sender, sequence number, fields (the wall clock's Unix time,
    which differs between two runs, left out; as text, where NaN equals NaN)."""
    parser = Parser()
    return [(m.get_srcSystem(), m.get_seq(), repr({k: v for k, v in m.to_dict().items() if k != "time_unix_usec"}))
            for d in datagrams for m in parser.parse(d)]


@pytest.mark.parametrize("seed", [1, 2])
def test_random_fleets_say_the_same_at_the_same_times_with_the_checks_as_arrays(seed):
    params, plans = _plans(random.Random(seed), 6)
    texts_a, states_a, out_a, x_a, quiet, heard_a = _fly(params, plans, True, 12.0)
    texts_b, states_b, out_b, x_b, none, heard_b = _fly(params, plans, False, 12.0)
    assert none == 0 and quiet > 1000       # the per-vehicle run had no array path; the other used it
    said = " ".join(text for _, _, text in texts_b)
    for kind in ("Takeoff complete", "Geofence breached", "battery level", "Failsafe", "Motor failure detected"):
        assert kind in said                 # the fleets went through transitions, failsafes and breaches
    assert texts_a == texts_b
    assert len(heard_a) > 100 and _said(heard_a) == _said(heard_b)   # the telemetry too, field for field
    assert states_a == states_b
    assert np.array_equal(out_a, out_b, equal_nan=True) and np.array_equal(x_a, x_b, equal_nan=True)
    assert not np.isnan(out_a[:, OUT.pos_ned_m]).any()
