"""The mission side of the autopilot: the transfer state machine on the links, the plans into the
vehicle's navigator, MISSION_CURRENT and MISSION_ITEM_REACHED out, and the mission commands.

Commands (COMMAND_LONG / COMMAND_INT):

* MAV_CMD_MISSION_START (param1 first item, NaN: the current one): AUTO.MISSION (PX4 ignores the last
  item, param2, and so does this).
* MAV_CMD_DO_SET_MISSION_CURRENT (param1 seq, -1: unchanged; param2 1: reset the jump counters) and
  MISSION_SET_CURRENT: the item to fly next; answered with MISSION_CURRENT. A seq beyond the plan is
  refused (DENIED / a STATUSTEXT) and nothing changes.
* MAV_CMD_DO_PAUSE_CONTINUE (param1 0 pause: HOLD where it is; 1 continue: AUTO.MISSION again).
* MAV_CMD_NAV_RETURN_TO_LAUNCH: AUTO.RTL.

MISSION_CURRENT carries seq, total, mission_state (MISSION_STATE_*), mission_mode (1 in AUTO.MISSION)
and the opaque ids of the three plans (``wire.MissionCurrent``); it is streamed at 1 Hz (framed with the
other status streams, from ``current_values``) and sent at once when the current item changes.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.mavlink import modes, wire
from tiltsitl.mavlink.checks import is_whole
from tiltsitl.mavlink.plan_item import FENCE, MISSION, RALLY, PlanItem, place_ned
from tiltsitl.sitl.flight import plan
from tiltsitl.sitl.flight.plan_fence import Zones
from tiltsitl.sitl.protocol.mission_transfer import NOTHING, MissionTransfer, Outcome

C = mavlink


class MissionService:
    """``autopilot``: the Autopilot (its vehicle, params, home, statustext, time and channels)."""

    def __init__(self, autopilot):
        self.ap = autopilot
        self.transfer = MissionTransfer(self._check_item, plan.plan_refusal,
                                        time_scale=lambda: autopilot.vehicle.failsafes.link_time_scale)
        self._last_current: tuple | None = None
        self.handlers = {name: self._on_transfer for name in MissionTransfer.MESSAGES}
        self.handlers["MISSION_SET_CURRENT"] = self._on_set_current
        self.commands = {
            C.MAV_CMD_MISSION_START: self._cmd_mission_start,
            C.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_current,
            C.MAV_CMD_DO_PAUSE_CONTINUE: self._cmd_pause_continue,
            C.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, msg, ch: (self._set_mode(modes.RTL), []),
        }

    @property
    def mission(self):
        return self.ap.vehicle.auto.mission

    # --- the transfer --------------------------------------------------------------------------------

    def _check_item(self, seq: int, item: PlanItem, mission_type: int):
        refusal = plan.item_refusal(seq, item, mission_type, self.ap.params, self.ap.home)
        if refusal is None and mission_type == MISSION and item.command in plan.PLACED - {C.MAV_CMD_DO_SET_ROI_LOCATION} \
                and not (item.command in plan.HERE_ALLOWED and item.here):
            outside = self.ap.vehicle.auto.zone_refusal(place_ned(item, self.ap.home))
            if outside is not None:
                return plan.Refusal(C.MAV_MISSION_INVALID_PARAM5_X,
                                  f"mission item {seq}: {plan.command_name(item.command)}: {outside}")
        return refusal

    def _on_transfer(self, msg, ch) -> None:
        self._apply(self.transfer.handle(msg, ch, self.ap.time_s))

    def tick(self) -> None:
        """After each step: transfer timeouts, items reached, the current item when it changed."""
        out = self.transfer.tick(self.ap.time_s)
        if out is not NOTHING:
            self._apply(out)
        m = self.mission
        if m.issued:
            issued, m.issued = m.issued, []
            for seq, item in issued:
                self._issue(seq, item)
        if m.reached:
            reached, m.reached = m.reached, []
            for seq in reached:
                self.ap.broadcast(mavlink.MAVLink_mission_item_reached_message(seq))
        now = (m.current, m.state, self.ap.vehicle.mode == modes.MISSION)
        if now != self._last_current:
            self._last_current = now
            for msg in self.current_messages():
                self.ap.broadcast(msg)

    def _issue(self, seq: int, item: PlanItem) -> None:
        """Mission item ``seq`` reached: run as its command (plan.ISSUED); a refusal is said, and the
        mission goes on (PX4 does not wait for the answer of an issued command)."""
        result = self.ap.run_command(item.command, plan.command_params(item))
        if result != C.MAV_RESULT_ACCEPTED:
            name = C.enums["MAV_RESULT"][result].name.removeprefix("MAV_RESULT_")
            self.ap.statustext(C.MAV_SEVERITY_WARNING,
                               f"mission item {seq}: {plan.command_name(item.command)} {name}; the mission goes on")

    def _apply(self, out: Outcome) -> None:
        # the reason before the answer (as PX4 logs a refusal before its MISSION_ACK): a client that stops
        # reading at the ACK has read why, now that each packet is its own datagram
        for severity, text in out.texts:
            self.ap.statustext(severity, text)
        for peer, msg in out.replies:
            peer.send(msg)
        for mission_type in out.changed:
            self._plan_changed(mission_type)

    def _plan_changed(self, mission_type: int) -> None:
        items = self.transfer.plans[mission_type].items
        auto = self.ap.vehicle.auto
        auto.home = self.ap.home
        if mission_type == MISSION:
            self.mission.load(items)
            if self.ap.vehicle.mode == modes.MISSION and self.ap.vehicle.armed:
                self.ap.vehicle.set_mode(self.ap.time_s, modes.HOLD)   # a new mission is not flown unasked
        elif mission_type == RALLY:
            auto.rally_ned = [place_ned(it, self.ap.home) for it in items]
        elif mission_type == FENCE:
            auto.zones = Zones.from_items(items, self.ap.home)

    # --- current item ---------------------------------------------------------------------------------

    def current_values(self) -> dict[str, int]:
        """MISSION_CURRENT's fields now, by name (the stream's values, ``replies.STATUS_STREAMS``)."""
        m, plans = self.mission, self.transfer.plans
        return {"seq": min(m.current, max(len(m.items) - 1, 0)), "total": len(m.items), "mission_state": m.state,
                "mission_mode": 1 if self.ap.vehicle.mode == modes.MISSION else 0,
                "mission_id": plans[MISSION].opaque_id, "fence_id": plans[FENCE].opaque_id,
                "rally_points_id": plans[RALLY].opaque_id}

    def current_messages(self) -> list:
        return [wire.MissionCurrent(**self.current_values())]

    def _on_set_current(self, msg, ch) -> None:
        if not self.mission.set_current(int(msg.seq)):
            self.ap.statustext(C.MAV_SEVERITY_WARNING, f"Set current refused: item {msg.seq} is not in the "
                                                       f"mission of {len(self.mission.items)} items")
        self._restart_if_flying()
        for m in self.current_messages():
            ch.send(m)

    def _cmd_set_current(self, p: list, msg, ch):
        seq, reset = p[0], p[1]
        if reset == 1.0:
            self.mission.jumps_done = {}
        if seq == -1.0 or math.isnan(seq):
            return C.MAV_RESULT_ACCEPTED, self.current_messages()
        if not (is_whole(seq) and self.mission.set_current(int(seq))):
            self.ap.statustext(C.MAV_SEVERITY_WARNING, f"Set current refused: item {seq:g} is not in the "
                                                       f"mission of {len(self.mission.items)} items")
            return C.MAV_RESULT_DENIED, []
        self._restart_if_flying()
        return C.MAV_RESULT_ACCEPTED, self.current_messages()

    def _restart_if_flying(self) -> None:
        v = self.ap.vehicle
        if v.mode == modes.MISSION and v.armed:
            v.reanchor(self.ap.time_s)   # fly to the new current item from here

    # --- commands ---------------------------------------------------------------------------------------

    def _set_mode(self, mode: int) -> int:
        return self.ap.vehicle.set_mode(self.ap.time_s, mode)

    def _cmd_mission_start(self, p: list, msg, ch):
        first = p[0]
        if not math.isnan(first):
            if not (is_whole(first) and self.mission.set_current(int(first))):
                self.ap.statustext(C.MAV_SEVERITY_WARNING, f"Mission start refused: no item {first:g}")
                return C.MAV_RESULT_DENIED, []
        return self._set_mode(modes.MISSION), []

    def _cmd_pause_continue(self, p: list, msg, ch):
        if p[0] == 0.0:
            return self._set_mode(modes.HOLD), []
        if p[0] == 1.0:
            return self._set_mode(modes.MISSION), []
        self.ap.statustext(C.MAV_SEVERITY_WARNING, f"Pause/continue: param1 must be 0 or 1, not {p[0]}")
        return C.MAV_RESULT_DENIED, []
