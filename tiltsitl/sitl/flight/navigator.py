"""The navigator: AUTO.MISSION and AUTO.RTL as targets for the position and attitude loops (PX4's
navigator is the model: one class per mode, the items handled in common).

``Mission`` runs the uploaded items (``plan``) one after another; ``Rtl`` is the return
(climb to RTL_RETURN_ALT unless within RTL_MIN_DIST of home, fly to the nearest rally point or home,
descend, land), which a NAV_RETURN_TO_LAUNCH item also runs. Each step is a ``path.Leg`` (jerk-,
acceleration- and speed-limited, MPC_JERK_AUTO, MPC_ACC_HOR, MPC_XY_CRUISE, MPC_Z_V_AUTO_UP/DN) or a
wait; ``target(t)`` gives the PositionTarget (position with the leg's velocity and acceleration as
feed-forward) and, when the body attitude is commanded, an AttitudeTarget:

* ROI (DO_SET_ROI_LOCATION): the body x axis points at the ROI in 3-D, yaw and pitch, the pitch
  limited to MIS_TILT_MAX; the vehicle is fully actuated, so pointing does not move it.
* Attitude hold (MAV_CMD_USER_2, this vehicle's command: param1 roll, param2 pitch in degrees, NaN
  0): the body holds that roll and pitch, with the leg's yaw, from the item on until the next such
  item (0, 0 ends it). A USER command because no MAVLink command sets a body attitude along a leg:
  DO_SET_ROI points a camera or the heading, DO_MOUNT_CONTROL a gimbal.
* Otherwise level, with the heading of the last yaw item (waypoint param4, CONDITION_YAW).

Items: NAV_WAYPOINT (param1 hold s, param2 acceptance radius m, 0: NAV_ACC_RAD, param4 yaw deg, NaN:
keep), NAV_TAKEOFF (climb at the place to its altitude; "here" when lat = lon = 0), NAV_LAND (fly
there at the current height, descend at MPC_LAND_SPEED to the ground), NAV_LOITER_TIME (param1 s),
NAV_LOITER_UNLIM (hold until the pilot moves on), NAV_DELAY (param1 s where it is), NAV_RETURN_TO_LAUNCH
(without a home, COM_HOME_EN 0: land where it is), DO_CHANGE_SPEED (param2 m/s,
-1 back to MPC_XY_CRUISE), DO_JUMP (param1 item, param2 repeats, -1 for ever), CONDITION_YAW (param1
deg, param4 1 relative; done within MIS_YAW_ERR), DO_SET_ROI_LOCATION / DO_SET_ROI_NONE, and the items the
vehicle runs as the command of that name when reached (``issued``: COMPONENT_ARM_DISARM, DO_SET_ACTUATOR,
as PX4's MissionBlock::issue_command publishes them). The legs fly at DO_CHANGE_SPEED's speed (any
speed is taken at upload, as PX4) within MPC_XY_VEL_MAX. A mission
started on the ground whose first item is not a takeoff climbs to MIS_TAKEOFF_ALT first (as PX4).
An item is reached when its leg is flown, the vehicle is within the acceptance radius and its hold
is over; ``reached`` collects the seq numbers for MISSION_ITEM_REACHED.

Pure: the vehicle's state in (``update``), targets out; the vehicle acts on ``landing``/``finished``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.geodesy import Home
from tiltsitl.base.layout import ATT_MODE_ATTITUDE
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.mavlink import modes
from tiltsitl.mavlink.plan_item import PlanItem, place_ned
from tiltsitl.sitl.flight import plan
from tiltsitl.sitl.flight import path
from tiltsitl.sitl.flight.path import Blend, Leg
from tiltsitl.sitl.flight.plan_fence import Zones
from tiltsitl.sitl.flight.setpoints import AttitudeTarget, PositionTarget

C = mavlink
LAND_BELOW_GROUND_M = 1.0     # a landing aims this far below the ground so that it touches down for sure
ZERO3 = (0.0, 0.0, 0.0)


@dataclass
class Steps:
    """What one item (or the RTL) still has to do: places to fly to in turn, then a hold."""

    places: list                       # NED places still to fly to
    accept_m: float
    hold_s: float = 0.0
    forever: bool = False              # NAV_LOITER_UNLIM
    land: bool = False                 # the last leg goes down to the ground
    yaw_goal_rad: float | None = None  # CONDITION_YAW: done when within MIS_YAW_ERR
    arrived_s: float | None = None
    pass_through: bool = False         # a waypoint without hold time: the next waypoint's leg may blend in
    overlap_s: float = 0.0             # how long before this leg ends the next one starts (path.blend_overlap)
    scale_out: float = 1.0             # the limit scale of the corner this leg ends in


@dataclass
class Guidance:
    """The common state of a navigation mode: the leg being flown and what the body points at."""

    params: object
    home: Home
    leg: Leg | None = None
    hold_ned: tuple = ZERO3
    yaw_rad: float = 0.0
    roi_ned: tuple | None = None
    attitude_rp_rad: tuple | None = None   # roll, pitch held along the legs (attitude-hold item)
    cruise_m_s: float | None = None        # DO_CHANGE_SPEED; None: MPC_XY_CRUISE
    previous: Leg | None = None            # a passed-through waypoint's leg, still ending as this one starts

    def cruise(self) -> float:
        """The horizontal speed of the legs: DO_CHANGE_SPEED's, else MPC_XY_CRUISE, within MPC_XY_VEL_MAX (PX4
        takes any speed at upload and limits it in flight: FlightTaskAuto's min(cruising speed, MPC_XY_VEL_MAX))."""
        get = self.params.get
        return min(self.cruise_m_s or get("MPC_XY_CRUISE"), get("MPC_XY_VEL_MAX"))

    def plan(self, start, end, time_s: float, down_speed: float | None = None, scale: float = 1.0) -> Leg:
        """The leg from ``start`` to ``end``, its acceleration and jerk limits divided by ``scale``."""
        get = self.params.get
        return Leg.between(start, end, time_s, self.cruise(), get("MPC_Z_V_AUTO_UP"),
                           down_speed or get("MPC_Z_V_AUTO_DN"), get("MPC_ACC_HOR") / scale,
                           get("MPC_JERK_AUTO") / scale)

    def fly(self, start, end, time_s: float, down_speed: float | None = None, blend_from: Leg | None = None,
            scale: float = 1.0) -> None:
        """Fly to ``end``; ``blend_from``: the leg this one blends out of (its end still runs)."""
        self.leg = self.plan(start, end, time_s, down_speed, scale)
        self.previous = blend_from
        self.hold_ned = tuple(end)

    def done(self, time_s: float) -> bool:
        return self.leg is None or Blend(self.leg, self.previous).done(time_s)

    def position(self, time_s: float) -> PositionTarget:
        if self.done(time_s):
            pos, vel, acc = self.hold_ned, ZERO3, ZERO3
        else:
            pos, vel, acc = Blend(self.leg, self.previous).sample(time_s)
        return PositionTarget(0, tuple(pos), tuple(vel), tuple(acc), self.yaw_at(pos), 0.0, time_s)

    def yaw_at(self, pos) -> float:
        if self.roi_ned is not None:
            d = [r - p for r, p in zip(self.roi_ned, pos)]
            if math.hypot(d[0], d[1]) > 1e-3:
                return math.atan2(d[1], d[0])
        return self.yaw_rad

    def attitude(self, position: PositionTarget) -> AttitudeTarget | None:
        """ROI pointing in 3-D (pitch within MIS_TILT_MAX), an attitude hold, or None (level)."""
        limit = math.radians(self.params.get("MIS_TILT_MAX"))
        if self.roi_ned is not None:
            d = [r - p for r, p in zip(self.roi_ned, position.pos_ned_m)]
            pitch = max(-limit, min(limit, math.atan2(-d[2], math.hypot(d[0], d[1]))))  # nose up for an ROI above
            return AttitudeTarget(ATT_MODE_ATTITUDE, quat_from_euler(0.0, pitch, position.yaw_rad), ZERO3,
                                  position.time_s)
        if self.attitude_rp_rad is not None:
            roll, pitch = (max(-limit, min(limit, a)) for a in self.attitude_rp_rad)
            return AttitudeTarget(ATT_MODE_ATTITUDE, quat_from_euler(roll, pitch, position.yaw_rad), ZERO3,
                                  position.time_s)
        return None


def has_home(params) -> bool:
    """Whether the vehicle has a valid home. PX4 sets it on its own (from the first fix, again at arming)
    unless COM_HOME_EN is 0; here it is SIM_HOME_*, the origin of local NED. Without it AUTO_RTL cannot run
    (PX4 HealthAndArmingChecks/checks/homePositionCheck.cpp: home_position_invalid; commander/failsafe/
    framework.cpp getSelectedAction: a Return that cannot run falls through to Land)."""
    return int(params.get("COM_HOME_EN")) != 0


def rtl_places(pos_ned, params, rally_ned: list) -> tuple[list, tuple]:
    """The RTL's places after ``pos_ned``: up to RTL_RETURN_ALT (unless within RTL_MIN_DIST of home,
    or higher already), across to the nearest rally point (or home) at that height, then the landing
    point on the ground. Returns (places in the air, the landing point)."""
    x, y, z = (float(v) for v in pos_ned)
    dest = min(rally_ned, key=lambda r: math.hypot(r[0] - x, r[1] - y)) if rally_ned else (0.0, 0.0, 0.0)
    near = math.hypot(x - dest[0], y - dest[1]) <= params.get("RTL_MIN_DIST")
    z_return = z if near else min(z, -params.get("RTL_RETURN_ALT"))
    places = [] if near or z_return == z else [(x, y, z_return)]
    places.append((dest[0], dest[1], z_return))
    return places, (dest[0], dest[1], LAND_BELOW_GROUND_M)


@dataclass
class Mission:
    """AUTO.MISSION over ``items`` (plan_item.PlanItem) with ``current`` the item being flown."""

    items: tuple = ()
    current: int = 0
    state: int = C.MISSION_STATE_NO_MISSION
    reached: list = field(default_factory=list)
    issued: list = field(default_factory=list)   # (seq, item) of the commands items give (plan.ISSUED)
    jumps_done: dict = field(default_factory=dict)
    steps: Steps | None = None
    guidance: Guidance | None = None
    landing: bool = False          # the item being flown is a descent to the ground (land, RTL)
    extra_takeoff: bool = False    # started on the ground without a takeoff item: MIS_TAKEOFF_ALT first
    blend_from: Leg | None = None  # the leg of the waypoint just passed through, for the next leg to blend out of
    scale_in: float = 1.0          # the limit scale of the corner the next leg leaves from (path.limit_scale)

    def load(self, items: tuple) -> None:
        self.items, self.current, self.jumps_done = items, 0, {}
        self.state = C.MISSION_STATE_NOT_STARTED if items else C.MISSION_STATE_NO_MISSION
        self.steps, self.guidance, self.landing = None, None, False

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.current, self.steps = seq, None
        if self.state == C.MISSION_STATE_COMPLETE:
            self.state = C.MISSION_STATE_PAUSED
        return True

    def start(self, params, home: Home, pos_ned, yaw_rad: float, time_s: float, on_ground: bool) -> None:
        """Enter (or resume) the mission from where the vehicle is."""
        if self.state == C.MISSION_STATE_COMPLETE:
            self.current, self.jumps_done = 0, {}   # PX4 starts a finished mission again from the top
        self.guidance = Guidance(params, home, hold_ned=tuple(float(v) for v in pos_ned), yaw_rad=yaw_rad)
        self.steps = None
        self.blend_from, self.scale_in = None, 1.0
        self.state = C.MISSION_STATE_ACTIVE if self.items else C.MISSION_STATE_NO_MISSION
        first = self.items[self.current] if self.items else None
        self.extra_takeoff = on_ground and first is not None and first.command != C.MAV_CMD_NAV_TAKEOFF
        if self.extra_takeoff:
            x, y, _ = self.guidance.hold_ned
            self.steps = Steps([(x, y, -params.get("MIS_TAKEOFF_ALT"))], params.get("NAV_ACC_RAD"))
            self._begin(time_s)

    def pause(self) -> None:
        if self.state == C.MISSION_STATE_ACTIVE:
            self.state = C.MISSION_STATE_PAUSED

    def update(self, time_s: float, pos_ned, yaw_rad: float, rally_ned: list) -> None:
        """Progress: the item's steps, then the next item (DO_ items at once, in one update)."""
        g = self.guidance
        if g is None or self.state != C.MISSION_STATE_ACTIVE:
            return
        for _ in range(len(self.items) + 1):   # at most one pass over the items per update (a DO_JUMP loop)
            if self.steps is None:
                if self.current >= len(self.items):
                    self.state = C.MISSION_STATE_COMPLETE
                    return
                if not self._enter_item(self.items[self.current], time_s, rally_ned):
                    continue                    # a DO_ item: done at once (or a jump taken)
            if not self._progress(time_s, pos_ned, yaw_rad):
                return
            if self.extra_takeoff:
                self.extra_takeoff = False
            else:
                self.reached.append(self.current)
                self.current += 1
            self.steps = None

    def target(self, time_s: float) -> tuple[PositionTarget, AttitudeTarget | None]:
        pos = self.guidance.position(time_s)
        return pos, self.guidance.attitude(pos)

    # --- items ---------------------------------------------------------------------------------------

    def _enter_item(self, it: PlanItem, time_s: float, rally_ned: list) -> bool:
        """Start item ``it``: True when it has steps to fly; False when done at once (DO_ items)."""
        g = self.guidance
        get = g.params.get
        here = g.hold_ned
        accept = it.param(2, 0.0) if it.command == C.MAV_CMD_NAV_WAYPOINT else 0.0
        accept = accept if accept > 0.0 else get("NAV_ACC_RAD")
        place = here if it.command in plan.HERE_ALLOWED and it.here else (
            place_ned(it, g.home) if it.command in plan.PLACED else None)
        self.landing = False
        cmd = it.command
        if cmd == C.MAV_CMD_NAV_WAYPOINT:
            self._yaw_param(it.params[3])
            self.steps = Steps([place], accept, hold_s=it.param(1, 0.0), pass_through=self._passes(self.current))
        elif cmd == C.MAV_CMD_NAV_TAKEOFF:
            self._yaw_param(it.params[3])
            self.steps = Steps([(here[0], here[1], place[2])] + ([] if it.here else [place]), accept)
        elif cmd in (C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LOITER_UNLIM):
            if cmd == C.MAV_CMD_NAV_LOITER_UNLIM:
                self._yaw_param(it.params[3])
            target = place if not it.here else here
            self.steps = Steps([target], accept, hold_s=it.param(1, 0.0) if cmd == C.MAV_CMD_NAV_LOITER_TIME else 0.0,
                               forever=cmd == C.MAV_CMD_NAV_LOITER_UNLIM)
        elif cmd == C.MAV_CMD_NAV_LAND:
            self._yaw_param(it.params[3])
            x, y = (here[0], here[1]) if it.here else (place[0], place[1])
            self.steps = Steps([(x, y, here[2]), (x, y, LAND_BELOW_GROUND_M)], accept, land=True)
        elif cmd == C.MAV_CMD_NAV_DELAY:
            self.steps = Steps([], accept, hold_s=it.param(1, 0.0))
        elif cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH and not has_home(g.params):  # nowhere to return: land here
            self.steps = Steps([here, (here[0], here[1], LAND_BELOW_GROUND_M)], accept, land=True)
        elif cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            air, ground = rtl_places(here, g.params, rally_ned)
            self.steps = Steps(air + [ground], accept, land=True)
        elif cmd == C.MAV_CMD_CONDITION_YAW:
            angle = math.radians(it.param(1, 0.0))
            goal = g.yaw_rad + angle * (-1.0 if it.param(3, 0.0) < 0 else 1.0) if it.param(4, 0.0) == 1.0 else angle
            g.yaw_rad = math.remainder(goal, math.tau)
            self.steps = Steps([here], accept, yaw_goal_rad=g.yaw_rad)
        else:
            self._do(it)
            return False
        self._begin(time_s)
        return True

    def _do(self, it: PlanItem) -> None:
        g = self.guidance
        cmd = it.command
        if cmd == C.MAV_CMD_DO_JUMP:
            target, repeats = plan.jump_target(it), plan.jump_repeats(it)
            done = self.jumps_done.get(self.current, 0)
            if repeats < 0 or done < repeats:
                self.jumps_done[self.current] = done + 1
                self.current = target
                return
            self.jumps_done[self.current] = 0   # PX4 re-arms a finished jump (a loop around it repeats it)
        elif cmd == C.MAV_CMD_DO_CHANGE_SPEED:
            speed = it.param(2, -1.0)
            g.cruise_m_s = None if speed <= 0.0 else speed
        elif cmd == C.MAV_CMD_DO_SET_ROI_LOCATION or plan.roi_location(it):
            g.roi_ned = place_ned(it, g.home)
        elif cmd in (C.MAV_CMD_DO_SET_ROI_NONE, C.MAV_CMD_DO_SET_ROI):   # DO_SET_ROI here: MAV_ROI_NONE
            g.roi_ned = None
        elif cmd in plan.ISSUED:
            self.issued.append((self.current, it))   # the vehicle runs it as the command (PX4: issue_command)
        elif cmd == plan.ATTITUDE_HOLD:
            rp = (math.radians(it.param(1, 0.0)), math.radians(it.param(2, 0.0)))
            g.attitude_rp_rad = None if rp == (0.0, 0.0) else rp
        self.reached.append(self.current)
        self.current += 1

    def _yaw_param(self, yaw_deg: float) -> None:
        if not math.isnan(yaw_deg):
            self.guidance.yaw_rad = math.remainder(math.radians(yaw_deg), math.tau)

    def _passes(self, idx: int) -> bool:
        """Item ``idx`` is a waypoint without hold time followed by another waypoint: flown through."""
        if not 0 <= idx < len(self.items) - 1:
            return False
        it, nxt = self.items[idx], self.items[idx + 1]
        return all(i.command == C.MAV_CMD_NAV_WAYPOINT and not (i.command in plan.HERE_ALLOWED and i.here)
                   for i in (it, nxt)) and it.param(1, 0.0) == 0.0

    def _corner(self, before, idx: int) -> float | None:
        """The turn at waypoint ``idx`` flown through from ``before`` (None: it stops there)."""
        if not self._passes(idx):
            return None
        home = self.guidance.home
        corner, after = place_ned(self.items[idx], home), place_ned(self.items[idx + 1], home)
        if math.dist(before, corner) < 1e-6 or math.dist(corner, after) < 1e-6:
            return None   # a leg of no length has no direction to blend along
        return path.turn_angle(before, corner, after)

    def _chain_scale(self, before, idx: int) -> float:
        """The limit scale of a run of waypoints flown through from ``idx`` on: the largest of its corners'
        (path.limit_scale). One scale for the whole run keeps every blend's two legs alike, so that on a
        straight line the one's deceleration mirrors the other's acceleration and the speed stays."""
        scale, home = 1.0, self.guidance.home
        while (turn := self._corner(before, idx)) is not None:
            scale = max(scale, path.limit_scale(turn))
            before, idx = place_ned(self.items[idx], home), idx + 1
        return scale

    def _begin(self, time_s: float) -> None:
        """Fly to the steps' first place; a waypoint flown through plans when the next leg blends in."""
        s, g = self.steps, self.guidance
        blend_from, scale_in = self.blend_from, self.scale_in
        self.blend_from, self.scale_in = None, 1.0
        if s.places:
            target = s.places[0]
            down = g.params.get("MPC_LAND_SPEED") if s.land and len(s.places) == 1 else None
            turn = self._corner(g.hold_ned, self.current) if s.pass_through else None
            scale = max(scale_in, self._chain_scale(g.hold_ned, self.current) if s.pass_through else 1.0)
            g.fly(g.hold_ned, target, time_s, down, blend_from, scale)
            self.landing = s.land and len(s.places) == 1
            if turn is not None:
                get = g.params.get
                second = g.plan(target, place_ned(self.items[self.current + 1], g.home), 0.0, scale=scale)
                speed = path.cornering_speed(turn, s.accept_m, get("MPC_ACC_HOR"), get("MPC_XY_TRAJ_P"), g.cruise())
                s.overlap_s = path.blend_overlap(g.leg.profile, second.profile, turn, speed, s.accept_m)
                s.scale_out = scale

    def _progress(self, time_s: float, pos_ned, yaw_rad: float) -> bool:
        """Advance the current steps; True when the item is complete."""
        s, g = self.steps, self.guidance
        if s.places and s.overlap_s > 0.0 and len(s.places) == 1:   # flown through: the next leg blends in
            leg = g.leg
            # the vehicle follows its reference within the acceptance radius (the reference itself may
            # still be the deceleration's length short of the waypoint: a straight line goes on at cruise)
            if time_s >= leg.t0_s + leg.profile.duration_s - s.overlap_s \
                    and math.dist(pos_ned, g.position(time_s).pos_ned_m) <= s.accept_m:
                self.blend_from, self.scale_in = leg, s.scale_out
                s.places.pop(0)
                return True
        if s.places:
            if not g.done(time_s):
                return False
            if s.land and len(s.places) == 1:
                return False          # the vehicle reports the touchdown (``landed``)
            if math.dist(pos_ned, s.places[0]) > s.accept_m:
                return False
            s.places.pop(0)
            if s.places:
                self._begin(time_s)
                return False
            s.arrived_s = time_s
        if s.yaw_goal_rad is not None:
            err = abs(math.remainder(yaw_rad - s.yaw_goal_rad, math.tau))
            if err > math.radians(g.params.get("MIS_YAW_ERR")):
                return False
            s.yaw_goal_rad = None
            s.arrived_s = time_s
        if s.arrived_s is None:
            s.arrived_s = time_s
        return not s.forever and time_s - s.arrived_s >= s.hold_s

    def landed(self) -> None:
        """The vehicle touched down in a landing item: the item is done (the mission goes on, or ends)."""
        if self.steps is not None and self.steps.land:
            self.reached.append(self.current)
            self.current += 1
            self.steps = None
            self.landing = False
            if self.current >= len(self.items):
                self.state = C.MISSION_STATE_COMPLETE


ORBIT_FACE_CENTER, ORBIT_INITIAL_HEADING, ORBIT_UNCONTROLLED, ORBIT_TANGENT, ORBIT_RC = range(5)  # ORBIT_YAW_BEHAVIOUR


@dataclass
class Orbit:
    """PX4's orbit (DO_ORBIT): fly to the circle of ``radius_m`` about ``center_ned`` at its nearest point,
    then round it at ``speed_m_s`` (positive clockwise seen from above), the speed ramped up at
    MPC_ACC_HOR and limited so that the centripetal acceleration stays within it; ``orbits`` turns
    (0: for ever). Heading per ORBIT_YAW_BEHAVIOUR: 0 front to the centre, 1 and 2 and 4 the heading it
    had, 3 along the tangent."""

    guidance: Guidance
    center_ned: tuple
    radius_m: float
    speed_m_s: float
    yaw_behaviour: int
    orbits: float
    theta0: float
    circling_s: float | None = None

    @classmethod
    def start(cls, params, home: Home, start_ned, yaw_rad: float, time_s: float, center_ned, radius_m: float,
              speed_m_s: float, yaw_behaviour: int, orbits: float) -> Orbit:
        here = tuple(float(v) for v in start_ned)
        d = (here[0] - center_ned[0], here[1] - center_ned[1])
        theta0 = math.atan2(d[1], d[0]) if math.hypot(*d) > 1e-6 else 0.0
        limit = min(params.get("MPC_XY_VEL_MAX"), math.sqrt(params.get("MPC_ACC_HOR") * radius_m))
        speed = math.copysign(min(abs(speed_m_s), limit), speed_m_s)
        g = Guidance(params, home, hold_ned=here, yaw_rad=yaw_rad)
        orbit = cls(g, tuple(center_ned), radius_m, speed, yaw_behaviour, orbits, theta0)
        g.fly(here, orbit._on_circle(theta0), time_s)
        return orbit

    def _on_circle(self, theta: float) -> tuple:
        c = self.center_ned
        return (c[0] + self.radius_m * math.cos(theta), c[1] + self.radius_m * math.sin(theta), c[2])

    def _arc(self, tau: float) -> tuple[float, float, float]:
        """(arc length, speed, tangential acceleration) ``tau`` s after the circling began."""
        v, a = abs(self.speed_m_s), self.guidance.params.get("MPC_ACC_HOR")
        ramp = v / a
        if tau < ramp:
            return a * tau * tau / 2.0, a * tau, a
        return v * (tau - ramp / 2.0), v, 0.0

    def update(self, time_s: float) -> bool:
        """True when the orbits asked for are flown."""
        if self.circling_s is None:
            if self.guidance.leg.done(time_s):
                self.circling_s = time_s
            return False
        turns = self._arc(time_s - self.circling_s)[0] / (math.tau * self.radius_m)
        return self.orbits > 0 and turns >= self.orbits

    def target(self, time_s: float) -> tuple[PositionTarget, AttitudeTarget | None]:
        g = self.guidance
        if self.circling_s is None:
            pos = g.position(time_s)
            return PositionTarget(0, pos.pos_ned_m, pos.vel_ned_m_s, pos.acc_ned_m_s2, self._yaw(self.theta0),
                                  0.0, time_s), None
        s, v, a_t = self._arc(time_s - self.circling_s)
        sign = 1.0 if self.speed_m_s >= 0.0 else -1.0
        theta = self.theta0 + sign * s / self.radius_m
        radial, tangent = (math.cos(theta), math.sin(theta)), (-sign * math.sin(theta), sign * math.cos(theta))
        vel = (v * tangent[0], v * tangent[1], 0.0)
        a_c = v * v / self.radius_m   # centripetal, towards the centre
        acc = (a_t * tangent[0] - a_c * radial[0], a_t * tangent[1] - a_c * radial[1], 0.0)
        rate = sign * v / self.radius_m if self.yaw_behaviour in (ORBIT_FACE_CENTER, ORBIT_TANGENT) else 0.0
        return PositionTarget(0, self._on_circle(theta), vel, acc, self._yaw(theta), rate, time_s), None

    def _yaw(self, theta: float) -> float:
        if self.yaw_behaviour == ORBIT_FACE_CENTER:
            return math.remainder(theta + math.pi, math.tau)
        if self.yaw_behaviour == ORBIT_TANGENT:
            return math.remainder(theta + math.copysign(math.pi / 2.0, self.speed_m_s), math.tau)
        return self.guidance.yaw_rad


@dataclass
class Rtl:
    """AUTO.RTL: the places of ``rtl_places`` in turn, then the descent to the ground."""

    guidance: Guidance
    places: list
    landing: bool = False
    down: bool = False     # the descent touched the ground

    @classmethod
    def start(cls, params, home: Home, pos_ned, yaw_rad: float, time_s: float, rally_ned: list) -> Rtl:
        here = tuple(float(v) for v in pos_ned)
        air, ground = rtl_places(here, params, rally_ned)
        rtl = cls(Guidance(params, home, hold_ned=here, yaw_rad=yaw_rad), air + [ground])
        rtl._next(time_s)
        return rtl

    def _next(self, time_s: float) -> None:
        target = self.places[0]
        last = len(self.places) == 1
        self.guidance.fly(self.guidance.hold_ned, target, time_s,
                          self.guidance.params.get("MPC_LAND_SPEED") if last else None)
        self.landing = last

    def update(self, time_s: float, pos_ned) -> None:
        if self.landing or not self.guidance.done(time_s):
            return
        if math.dist(pos_ned, self.places[0]) <= self.guidance.params.get("NAV_ACC_RAD"):
            self.places.pop(0)
            self._next(time_s)

    def target(self, time_s: float) -> tuple[PositionTarget, AttitudeTarget | None]:
        pos = self.guidance.position(time_s)
        return pos, None


class AutoModes:
    """AUTO.MISSION and AUTO.RTL for the vehicle: ``enter`` when the vehicle is in one of them and armed,
    ``update`` every step (returns, once, the text that names a landing that ends the mode: the land
    detector then disarms the vehicle), ``target`` what the loops track. ``home`` and ``rally_ned`` are set by the MAVLink
    side (HOME, the uploaded rally points in NED)."""

    def __init__(self, params):
        self.params = params
        self.home = Home()
        self.rally_ned: list = []
        self.zones = Zones()                   # the uploaded fence (plan_fence), joined to GF_*
        self.mission = Mission()
        self.rtl: Rtl | None = None
        self.goto: Guidance | None = None      # DO_REPOSITION: HOLD flying to a new place
        self.cruise_m_s: float | None = None   # DO_CHANGE_SPEED (None: MPC_XY_CRUISE), for the legs to come
        self.orbit: Orbit | None = None

    def reposition(self, time_s: float, start_ned, yaw_rad: float, target_ned, speed_m_s: float | None) -> None:
        """DO_REPOSITION in HOLD: fly from ``start_ned`` (the hold point) to ``target_ned`` and hold there."""
        self.goto = Guidance(self.params, self.home, hold_ned=tuple(start_ned), yaw_rad=yaw_rad,
                             cruise_m_s=speed_m_s or self.cruise_m_s)
        self.goto.fly(start_ned, target_ned, time_s)

    def zone_refusal(self, pos_ned) -> str | None:
        """Why a place is outside the uploaded fence, or None."""
        found = self.zones.breach(pos_ned) if self.zones else None
        return None if found is None else f"{found} of the uploaded fence"

    def enter(self, mode: int, time_s: float, pos_ned, yaw_rad: float, on_ground: bool) -> None:
        self.goto = None   # a mode (re)entered holds where it is
        if mode == MISSION_MODE:
            self.mission.start(self.params, self.home, pos_ned, yaw_rad, time_s, on_ground)
            self.mission.guidance.cruise_m_s = self.cruise_m_s
        elif mode == RTL_MODE:
            self.rtl = Rtl.start(self.params, self.home, pos_ned, yaw_rad, time_s, self.rally_ned)

    def leave(self, mode: int) -> None:
        """The vehicle left ``mode`` (the pilot, a failsafe): a running mission pauses where it is."""
        if mode == MISSION_MODE:
            self.mission.pause()
        self.rtl = None if mode == RTL_MODE else self.rtl
        self.orbit = None if mode == ORBIT_MODE else self.orbit
        self.goto = None

    def update(self, mode: int, time_s: float, pos_ned, yaw_rad: float, touched_down: bool) -> str | None:
        if mode == MISSION_MODE and self.mission.guidance is not None:
            m = self.mission
            if m.landing and touched_down:
                m.landed()
                if m.state == C.MISSION_STATE_COMPLETE:
                    return "Mission complete: landed"
            m.update(time_s, pos_ned, yaw_rad, self.rally_ned)
        elif mode == RTL_MODE and self.rtl is not None:
            if self.rtl.landing and touched_down:
                if self.rtl.down:
                    return None
                self.rtl.down = True   # said once; the land detector disarms
                return "Return complete: landed"
            self.rtl.update(time_s, pos_ned)
        return None

    def orbit_done(self, time_s: float) -> bool:
        return self.orbit is not None and self.orbit.update(time_s)

    def landing(self, mode: int) -> bool:
        """The mode is flying its descent to the ground."""
        if mode == MISSION_MODE:
            return self.mission.landing
        return mode == RTL_MODE and self.rtl is not None and self.rtl.landing

    def target(self, mode: int, time_s: float) -> tuple[PositionTarget, AttitudeTarget | None] | None:
        """The targets of ``mode`` (None when it is not running: the vehicle holds)."""
        if mode == MISSION_MODE and self.mission.guidance is not None:
            return self.mission.target(time_s)
        if mode == RTL_MODE and self.rtl is not None:
            return self.rtl.target(time_s)
        if mode == ORBIT_MODE and self.orbit is not None:
            return self.orbit.target(time_s)
        if mode == modes.HOLD and self.goto is not None:
            return self.goto.position(time_s), None
        return None


MISSION_MODE = modes.MISSION
RTL_MODE = modes.RTL
ORBIT_MODE = modes.ORBIT
