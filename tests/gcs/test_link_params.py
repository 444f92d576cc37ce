"""``Link.set_param`` follows the MAVLink parameter protocol against the real ``tiltsitl serve`` behind a
UDP relay that loses the first PARAM_SETs: it re-sends until the PARAM_VALUE echo arrives, a STATUSTEXT
that is not the vehicle's refusal of that parameter ("Cannot keep up", on a loaded machine) ends
nothing, and a refusal ends the wait at once, with the vehicle's reason."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Relay, Server, free_udp_port

from gcs.link import Link, ParamRefused, split_frames
from tiltsitl.sitl.clock import Pacer

VEHICLE_WAIT_S = 30.0
# the words of the vehicle's clock when it falls behind (a 2.5 s window in which 0.1 s were simulated)
CANNOT_KEEP_UP = Pacer(8.0, 0.0, 0.0).check(0.1, 2.5)
RESENDS_BEFORE_DEADLINE = 40   # PARAM_SETs of 20 s of re-sending: far more than a refusal's answer needs


class LosingParamSets(Relay):
    """Drops the first ``drop`` datagrams of the client that carry a PARAM_SET; after each it tells the
    client, as the vehicle would, that it cannot keep up. Counts the PARAM_SETs that came in."""

    def __init__(self, client_port: int, drop: int):
        super().__init__(client_port)
        self.drop, self.dropped, self.param_sets = drop, 0, 0
        self._vehicle_side = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)

    def _relay(self, data: bytes, dest) -> None:
        if dest == self.vehicle and any(f.msgid == mavlink.MAVLINK_MSG_ID_PARAM_SET for f in split_frames(data)[0]):
            self.param_sets += 1
            if self.dropped < self.drop:
                self.dropped += 1
                note = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, CANNOT_KEEP_UP.encode(), 0, 0)
                self._send(note.pack(self._vehicle_side), self.clients[0])
                return
        super()._relay(data, dest)


@pytest.fixture
def lossy_vehicle():
    """(link, relay): a real vehicle whose link loses the first 4 PARAM_SETs, each loss with a STATUSTEXT."""
    client_port = free_udp_port()
    with LosingParamSets(client_port, drop=4) as relay:
        with Server("--endpoint", f"udpout:127.0.0.1:{relay.vehicle_port}"):
            with Link.open(f"udpin:127.0.0.1:{client_port}") as link:
                link.wait_vehicle(VEHICLE_WAIT_S)
                yield link, relay


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_a_parameter_is_set_through_lost_param_sets_and_unrelated_statustexts(lossy_vehicle):
    link, relay = lossy_vehicle
    assert CANNOT_KEEP_UP.startswith("Cannot keep up with speed x8")
    assert link.set_param("MPC_LAND_SPEED", 0.8) == pytest.approx(0.8, rel=1e-7)
    assert relay.dropped == 4 and relay.param_sets >= 5       # the fifth went through
    assert link.state.params["MPC_LAND_SPEED"] == pytest.approx(0.8, rel=1e-7)
    assert sum(CANNOT_KEEP_UP in t for t in link.state.statustexts) == 4   # what the old link gave up on
    # an INT32 parameter goes out in its type, bytewise, and its echo is read so (PX4's encoding)
    assert link.set_param("NAV_DLL_ACT", 2) == 2 and link.state.params["NAV_DLL_ACT"] == 2


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_a_refusal_ends_the_wait_with_the_vehicles_reason(lossy_vehicle):
    link, relay = lossy_vehicle
    kept = link.set_param("MPC_LAND_SPEED", 0.7)                  # through the 4 lost PARAM_SETs first
    sets_before = relay.param_sets
    with pytest.raises(ParamRefused) as out_of_range:
        link.set_param("MPC_LAND_SPEED", 1e6, deadline_s=60.0)
    assert out_of_range.value.echoed == pytest.approx(kept)     # the vehicle kept its value and said so
    assert "param set refused: MPC_LAND_SPEED: 1e+06 is out of range" in out_of_range.value.reason
    # an unknown name gets no PARAM_VALUE, only the STATUSTEXT; 16 characters: the longest a name can be
    with pytest.raises(ParamRefused) as unknown:
        link.set_param("MPC_LAND_SPEEDXY", 1.0, deadline_s=60.0)
    assert unknown.value.echoed is None
    assert "param set refused: MPC_LAND_SPEEDXY: unknown parameter 'MPC_LAND_SPEEDXY'" in unknown.value.reason
    assert CANNOT_KEEP_UP not in unknown.value.reason
    assert relay.param_sets - sets_before < RESENDS_BEFORE_DEADLINE   # the refusals ended the waits, not the deadline


def test_silence_until_the_deadline_says_how_many_param_sets_went_unanswered():
    client_port = free_udp_port()
    with LosingParamSets(client_port, drop=10**6) as relay:
        with Server("--endpoint", f"udpout:127.0.0.1:{relay.vehicle_port}"):
            with Link.open(f"udpin:127.0.0.1:{client_port}") as link:
                link.wait_vehicle(VEHICLE_WAIT_S)
                with pytest.raises(ParamRefused) as silent:
                    link.set_param("MPC_LAND_SPEED", 0.9, timeout_s=0.2, deadline_s=1.0)
    assert silent.value.echoed is None
    assert f"no answer to {relay.param_sets} PARAM_SETs in 1 s" in silent.value.reason
    assert "the vehicle said: Cannot keep up" in silent.value.reason


class LosingTheFirstList(Relay):
    """Drops the client's first PARAM_REQUEST_LIST: the vehicle never sends that list (as when the whole burst
    of one-packet datagrams meets a full receive buffer). Counts the lists asked for."""

    def __init__(self, client_port: int):
        super().__init__(client_port)
        self.lists = 0

    def _relay(self, data: bytes, dest) -> None:
        if dest == self.vehicle and any(f.msgid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST
                                        for f in split_frames(data)[0]):
            self.lists += 1
            if self.lists == 1:
                return
        super()._relay(data, dest)


@pytest.mark.slow(3)   # seconds on an idle machine: make test-slow
def test_a_parameter_list_lost_whole_is_asked_for_again():
    client_port = free_udp_port()
    with LosingTheFirstList(client_port) as relay:
        with Server("--endpoint", f"udpout:127.0.0.1:{relay.vehicle_port}"):
            with Link.open(f"udpin:127.0.0.1:{client_port}") as link:
                link.wait_vehicle(VEHICLE_WAIT_S)
                params = link.fetch_params(timeout_s=1.0)
    assert relay.lists == 2 and params["MPC_XY_CRUISE"] == pytest.approx(5.0) and len(params) > 150
