"""MAVSDK-Python's Param plugin against the real server: PX4's integer parameters are INT32 (bytewise, as
AUTOPILOT_VERSION declares), the rest REAL32; ``set_param_int`` / ``get_param_int`` / ``set_param_float`` /
``get_all_params`` work as against PX4 SITL, and a PARAM_SET of the wrong type changes nothing."""

import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.plugins.param import ParamError, ParamResult
from pymavlink import mavutil
from sitl_support import Server, free_udp_port

from tiltsitl.base.params import PARAMS
from tiltsitl.mavlink import wire

SPEED = "4"


async def param_session(port: int):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED) as srv:
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None, srv.console()
            param = ParamAsync(system)
            # the failing call: MAVSDK sends 3 bytewise; the vehicle takes 3, not 4.2e-45
            await param.set_param_int("COM_OBL_RC_ACT", 3)
            assert await param.get_param_int("COM_OBL_RC_ACT") == 3
            assert await param.get_param_int("CAL_ACC0_ID") == 1310988     # PX4 SITL's simulated IMU
            assert await param.get_param_int("RTL_TYPE") == 0
            await param.set_param_float("MPC_XY_CRUISE", 4.5)
            assert abs(await param.get_param_float("MPC_XY_CRUISE") - 4.5) < 1e-6
            everything = await param.get_all_params()
            ints = {p.name: p.value for p in everything.int_params}
            floats = {p.name: p.value for p in everything.float_params}
            assert set(ints) == {p.name for p in PARAMS if p.integer}
            assert set(floats) == {p.name for p in PARAMS if not p.integer}
            assert ints["COM_OBL_RC_ACT"] == 3 and ints["MAV_SYS_ID"] == 1 and abs(floats["MPC_XY_CRUISE"] - 4.5) < 1e-6
            wrong = None
            try:   # an INT32 PARAM_SET of a float parameter: PX4 answers nothing, so MAVSDK times out
                await param.set_param_int("MPC_XY_CRUISE", 3)
            except ParamError as e:
                wrong = e.result
            assert wrong == ParamResult.TIMEOUT, wrong
            assert abs(await param.get_param_float("MPC_XY_CRUISE") - 4.5) < 1e-6     # unchanged
            return srv


def test_mavsdk_param_plugin_sets_and_reads_int32_and_float_parameters():
    srv = asyncio.run(param_session(free_udp_port()))
    assert "COM_OBL_RC_ACT: " not in srv.console()                       # the INT32 set was never refused
    assert "MPC_XY_CRUISE: type mismatch: sent as INT32, the parameter is REAL32" in srv.console()


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_pymavlink_reads_int32_bytewise_and_a_wrong_type_is_refused_without_param_value():
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED) as srv:
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        try:
            assert c.wait_heartbeat(timeout=15.0) is not None, srv.console()
            c.mav.param_request_read_send(1, 1, b"GF_ACTION", -1)
            v = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=5.0)
            assert v.param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32 and wire.param_value_of(v) == 2
            c.mav.send(wire.param_set(1, 1, "GF_ACTION", 5))                 # INT32 5: Land
            v = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=5.0)
            assert (v.param_id, wire.param_value_of(v)) == ("GF_ACTION", 5)
            c.mav.param_set_send(1, 1, b"GF_ACTION", 1.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)   # a float
            text = c.recv_match(type="STATUSTEXT", blocking=True, timeout=5.0)
            assert "GF_ACTION: type mismatch" in wire.statustext_text(text.text)
            assert c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5) is None     # PX4: no answer
            c.mav.param_request_read_send(1, 1, b"GF_ACTION", -1)
            v = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=5.0)
            assert wire.param_value_of(v) == 5                                           # unchanged
        finally:
            c.close()
