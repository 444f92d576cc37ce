"""The MAVLink mission microservice, vehicle side: upload, download, clear, for MISSION, FENCE and RALLY.

A state machine and nothing else: ``handle(msg, peer, now_s)`` takes one decoded message and
``tick(now_s)`` the passing of time; both return an ``Outcome``: the replies (each with the ``peer``
it answers, an opaque token of the caller's: the channel), texts for the pilot, and the mission
types whose plan changed. Times are simulation seconds; ``time_scale`` stretches the timeouts so
that they are the spec's in the client's (wall) time when the simulation runs faster.

Upload (MISSION_COUNT -> MISSION_REQUEST_INT seq 0 .. n-1 -> MISSION_ITEM_INT -> MISSION_ACK) is
atomic: the items collect in a buffer, each checked as it arrives (``check_item``), the whole plan
checked at the end (``check_plan``); only then does it replace the stored plan and get a new opaque
id. A refused item, a timeout, or a count beyond MISSION_MAX ends the upload with the MAV_MISSION_RESULT
that says why and the old plan intact. Timeouts are PX4's (mavlink_mission.h): the item asked for is
asked again every RETRY_S, and the upload is cancelled after GIVE_UP_S without an item (the spec's
1500 ms x 5 retries would give up on a link that loses a fifth of its packets: a 50-item upload over
it fails about one time in ten; PX4's outlast it).
Replies go to the sender's system and component (MAVProxy ignores others). The spec's rules, and
where PX4's behaviour is followed:

* A count of 0 clears the plan (ACK ACCEPTED). MISSION_CLEAR_ALL clears one type or all (255).
* A MISSION_COUNT from the same sender with the same type and count while its upload runs is a
  repeat (a client's retry after a lost request, or a late duplicate on a bad link): the item expected
  is asked for again, nothing received is lost. Another count from the same sender restarts its
  upload. From another sender, while an upload runs: MISSION_ACK DENIED to it, and the upload goes on.
* The MISSION_ACK of an accepted upload is sent again ACK_REPEATS times, RETRY_S apart: MAVSDK does not
  ask again when it loses it (it times out, though the plan is on board). Extra ACKs are harmless: a
  client not waiting for one ignores it.
* An item already received (a duplicate) re-requests the one expected; an item ahead of the one
  requested is refused (INVALID_SEQUENCE); an item with no upload running is answered
  INVALID_SEQUENCE, except the last item of the upload just finished, whose ACK was lost: it is
  acknowledged again.
* Items arrive as MISSION_ITEM_INT (MAVSDK, QGroundControl, MAVProxy) or legacy MISSION_ITEM, and
  are requested as they came: PX4 switches to MISSION_REQUEST after a float item.
* Download: MISSION_REQUEST_LIST -> MISSION_COUNT (with the opaque id), then any MISSION_REQUEST_INT
  is answered with MISSION_ITEM_INT; a legacy MISSION_REQUEST with MISSION_ITEM (as PX4 does;
  MAVSDK itself refuses MISSION_REQUEST, so it only matters for older clients). A seq beyond the plan:
  MISSION_ACK INVALID_SEQUENCE.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.mavlink import wire
from tiltsitl.mavlink.plan_item import TYPE_NAMES, TYPES, PlanItem
from tiltsitl.sitl.flight.plan import MISSION_MAX, Refusal

RETRY_S = 0.25            # PX4's MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT: ask again for a missing item (client s)
GIVE_UP_S = 5.0           # PX4's MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT: no item for this long cancels
ACK_REPEATS = 3           # the accepting MISSION_ACK again, RETRY_S apart (all four lost: 0.2 % at 20 % loss)
ALL_TYPES = mavlink.MAV_MISSION_TYPE_ALL
EPS_S = 1e-9             # float tolerance of "the time has come"
WARN = mavlink.MAV_SEVERITY_WARNING
INFO = mavlink.MAV_SEVERITY_INFO

Sender = tuple[int, int]  # (system, component) of a client


@dataclass(frozen=True)
class Plan:
    items: tuple[PlanItem, ...] = ()
    opaque_id: int = 0


@dataclass
class Outcome:
    replies: list = field(default_factory=list)     # (peer, message)
    texts: list = field(default_factory=list)       # (MAV_SEVERITY, text)
    changed: list = field(default_factory=list)     # mission types whose plan was replaced

    def extend(self, other: Outcome) -> Outcome:
        if other is NOTHING:
            return self
        self.replies += other.replies
        self.texts += other.texts
        self.changed += other.changed
        return self


NOTHING = Outcome()   # what a step with nothing under way returns (read only: never extended)


@dataclass
class _Upload:
    sender: Sender
    peer: object
    mission_type: int
    count: int
    items: list = field(default_factory=list)
    asked_s: float = 0.0
    progress_s: float = 0.0   # when the upload began or its last item came
    use_int: bool = True

    @property
    def expected(self) -> int:
        return len(self.items)


@dataclass(frozen=True)
class _Done:
    sender: Sender
    mission_type: int
    count: int
    opaque_id: int


class MissionTransfer:
    """The plans on board (``plans[mission_type]``) and the upload in progress.

    ``check_item(seq, item, mission_type) -> Refusal | None`` and ``check_plan(items, mission_type)``
    judge what arrives; ``time_scale()`` is simulation seconds per client second."""

    def __init__(self, check_item: Callable[[int, PlanItem, int], Refusal | None],
                 check_plan: Callable[[list, int], Refusal | None], time_scale: Callable[[], float] = lambda: 1.0):
        self.plans: dict[int, Plan] = {t: Plan() for t in TYPES}
        self._check_item = check_item
        self._check_plan = check_plan
        self._time_scale = time_scale
        self._upload: _Upload | None = None
        self._done: _Done | None = None
        self._repeat: tuple | None = None   # (peer, ack, next due, repeats left) of the last accepted upload
        self._ids = itertools.count(1)
        self._handlers = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_ACK": lambda msg, peer, now_s: Outcome(),  # the end of a download: nothing to do
        }

    MESSAGES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_ACK")

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    @property
    def idle(self) -> bool:
        """No upload under way and no ACK to repeat: ``tick`` has nothing to time."""
        return self._upload is None and self._repeat is None

    def handle(self, msg, peer, now_s: float) -> Outcome:
        return self._handlers[msg.get_type()](msg, peer, now_s)

    def tick(self, now_s: float) -> Outcome:
        """Ask again for an item the client has not sent within RETRY_S; cancel after GIVE_UP_S; repeat
        the last accepting ACK."""
        up = self._upload
        if up is None and self._repeat is None:   # nothing under way (most steps)
            return NOTHING
        scale = self._time_scale()
        if self._repeat is not None and now_s >= self._repeat[2] - EPS_S:
            peer, ack, _, left = self._repeat
            self._repeat = (peer, ack, now_s + RETRY_S * scale, left - 1) if left > 1 else None
            return Outcome([(peer, ack)])
        if up is None or now_s - up.asked_s < RETRY_S * scale - EPS_S:
            return Outcome()
        if now_s - up.progress_s >= GIVE_UP_S * scale - EPS_S:
            self._upload = None
            return self._fail(up, mavlink.MAV_MISSION_OPERATION_CANCELLED,
                              f"{TYPE_NAMES[up.mission_type]} upload timed out waiting for item {up.expected} "
                              f"({GIVE_UP_S:g} s): old plan kept")
        return self._ask(up, now_s)

    def clear(self, mission_type: int) -> list[int]:
        """Clear one type (or ALL_TYPES); the types changed."""
        types = list(TYPES) if mission_type == ALL_TYPES else [mission_type]
        for t in types:
            self.plans[t] = Plan((), next(self._ids))
        return types

    # --- upload -------------------------------------------------------------------------------------

    def _on_count(self, msg, peer, now_s: float) -> Outcome:
        sender, mission_type, count = _sender(msg), int(msg.mission_type), int(msg.count)
        if mission_type not in TYPES:
            return self._refuse(sender, peer, mission_type, mavlink.MAV_MISSION_UNSUPPORTED,
                                f"mission type {mission_type} unsupported (0 mission, 1 fence, 2 rally)")
        up = self._upload
        if up is not None and up.sender != sender:
            return self._refuse(sender, peer, mission_type, mavlink.MAV_MISSION_DENIED,
                                f"upload refused: busy with a {TYPE_NAMES[up.mission_type]} upload from "
                                f"{up.sender[0]}/{up.sender[1]}")
        if up is not None and (up.mission_type, up.count) == (mission_type, count):
            return self._ask(up, now_s)  # a repeated count: ask again for the item expected
        self._upload = None              # a new count from the same sender: its earlier upload is abandoned
        if count > MISSION_MAX:
            return self._refuse(sender, peer, mission_type, mavlink.MAV_MISSION_NO_SPACE,
                                f"{TYPE_NAMES[mission_type]} upload refused: {count} items, at most {MISSION_MAX}")
        if count == 0:
            return self._commit(sender, peer, mission_type, [], now_s)
        self._done = self._repeat = None
        self._upload = up = _Upload(sender, peer, mission_type, count, progress_s=now_s)
        return self._ask(up, now_s)

    def _on_item(self, msg, peer, now_s: float) -> Outcome:
        sender, mission_type, seq = _sender(msg), int(msg.mission_type), int(msg.seq)
        up = self._upload
        if up is None or up.sender != sender or up.mission_type != mission_type:
            done = self._done
            if done is not None and (done.sender, done.mission_type, done.count - 1) == (sender, mission_type, seq):
                return Outcome([(peer, wire.MissionAck(*sender, mavlink.MAV_MISSION_ACCEPTED, mission_type,
                                                       done.opaque_id))])
            if up is not None and up.sender == sender:  # an item of another type in the middle of an upload
                self._upload = None
                return self._fail(up, mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                  f"{TYPE_NAMES.get(mission_type, 'plan')} item {seq} in the middle of a "
                                  f"{TYPE_NAMES[up.mission_type]} upload: upload cancelled, old plan kept")
            return self._refuse(sender, peer, mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                f"mission item {seq} refused: no upload in progress (send MISSION_COUNT first)")
        if seq < up.expected:
            return self._ask(up, now_s)  # a duplicate: ask again for the one we want
        if seq > up.expected:
            self._upload = None
            return self._fail(up, mavlink.MAV_MISSION_INVALID_SEQUENCE,
                              f"{TYPE_NAMES[mission_type]} item {seq} out of order (expected {up.expected}): "
                              "old plan kept")
        try:
            item = PlanItem.from_int(msg) if msg.get_type() == "MISSION_ITEM_INT" else PlanItem.from_float(msg)
        except ValueError as e:
            self._upload = None
            return self._fail(up, mavlink.MAV_MISSION_INVALID_PARAM5_X, f"{TYPE_NAMES[mission_type]} item {seq}: {e}")
        refusal = self._check_item(seq, item, mission_type)
        if refusal is not None:
            self._upload = None
            return self._fail(up, refusal.result, f"{refusal.text}: upload refused, old plan kept")
        up.items.append(item)
        up.use_int = msg.get_type() == "MISSION_ITEM_INT"
        up.progress_s = now_s
        if up.expected < up.count:
            return self._ask(up, now_s)
        self._upload = None
        refusal = self._check_plan(up.items, mission_type)
        if refusal is not None:
            return self._fail(up, refusal.result, f"{refusal.text}: upload refused, old plan kept")
        return self._commit(sender, peer, mission_type, up.items, now_s)

    def _ask(self, up: _Upload, now_s: float) -> Outcome:
        up.asked_s = now_s
        request = mavlink.MAVLink_mission_request_int_message if up.use_int else mavlink.MAVLink_mission_request_message
        return Outcome([(up.peer, request(*up.sender, up.expected, up.mission_type))])

    def _commit(self, sender: Sender, peer, mission_type: int, items: list, now_s: float) -> Outcome:
        plan = Plan(tuple(items), next(self._ids))
        self.plans[mission_type] = plan
        self._done = _Done(sender, mission_type, len(items), plan.opaque_id)
        ack = wire.MissionAck(*sender, mavlink.MAV_MISSION_ACCEPTED, mission_type, plan.opaque_id)
        self._repeat = (peer, ack, now_s + RETRY_S * self._time_scale(), ACK_REPEATS)
        text = (f"{TYPE_NAMES[mission_type]} cleared" if not items
                else f"{TYPE_NAMES[mission_type]} of {len(items)} items uploaded")
        return Outcome([(peer, ack)], [(INFO, text)], [mission_type])

    def _fail(self, up: _Upload, result: int, text: str) -> Outcome:
        return self._refuse(up.sender, up.peer, up.mission_type, result, text)

    def _refuse(self, sender: Sender, peer, mission_type: int, result: int, text: str) -> Outcome:
        return Outcome([(peer, wire.MissionAck(*sender, result, mission_type))], [(WARN, text)])

    # --- download and clear -------------------------------------------------------------------------

    def _on_request_list(self, msg, peer, now_s: float) -> Outcome:
        sender, mission_type = _sender(msg), int(msg.mission_type)
        plan = self.plans.get(mission_type)
        if plan is None:
            return self._refuse(sender, peer, mission_type, mavlink.MAV_MISSION_UNSUPPORTED,
                                f"mission type {mission_type} unsupported")
        return Outcome([(peer, wire.MissionCount(*sender, len(plan.items), mission_type, plan.opaque_id))])

    def _on_request(self, msg, peer, now_s: float) -> Outcome:
        sender, mission_type, seq = _sender(msg), int(msg.mission_type), int(msg.seq)
        plan = self.plans.get(mission_type)
        if plan is None or not 0 <= seq < len(plan.items):
            count = 0 if plan is None else len(plan.items)
            return self._refuse(sender, peer, mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                f"request for item {seq} refused: the {TYPE_NAMES.get(mission_type, 'plan')} "
                                f"has {count} items")
        item = plan.items[seq]
        reply = item.to_int if msg.get_type() == "MISSION_REQUEST_INT" else item.to_float
        return Outcome([(peer, reply(seq, sender, mission_type))])

    def _on_clear_all(self, msg, peer, now_s: float) -> Outcome:
        sender, mission_type = _sender(msg), int(msg.mission_type)
        if mission_type not in (*TYPES, ALL_TYPES):
            return self._refuse(sender, peer, mission_type, mavlink.MAV_MISSION_UNSUPPORTED,
                                f"mission type {mission_type} unsupported")
        if self._upload is not None and self._upload.mission_type in (mission_type, ALL_TYPES):
            self._upload = None  # clearing what is being uploaded ends the upload
        types = self.clear(mission_type)
        ack = wire.MissionAck(*sender, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        name = "all plans" if mission_type == ALL_TYPES else TYPE_NAMES[mission_type]
        return Outcome([(peer, ack)], [(INFO, f"{name} cleared")], types)


def _sender(msg) -> Sender:
    return msg.get_srcSystem(), msg.get_srcComponent()
