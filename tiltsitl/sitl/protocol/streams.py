"""Which telemetry message is due when, per link, in simulation time.

Default rates: telemetry.DEFAULT_RATE_HZ (what a headless run logs: the fast streams at 50 Hz,
HEARTBEAT 1 Hz) plus the vehicle status messages at 1 Hz; a network link also gets the position and
attitude that ground stations read (GLOBAL_POSITION_INT, ATTITUDE) at the fast rate, as PX4 streams
them to an offboard link. SET_MESSAGE_INTERVAL changes one message, REQUEST_DATA_STREAM a group
(``DATA_STREAMS``, after ArduPilot's grouping, which is what MAVProxy asks for), on the link that asked.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.telemetry import messages as telemetry

STATUS_RATE_HZ = 1.0
BATTERY_RATE_HZ = 0.5   # PX4's BATTERY_STATUS on its normal and onboard links (src/modules/mavlink/mavlink_main.cpp)
HEARTBEAT_PERIOD_WALL_S = 1.0   # clients drop a link after ~3 s without one, in their (wall) time
DEFAULT_RATE_HZ: dict[str, float] = {
    **telemetry.DEFAULT_RATE_HZ,
    "SYS_STATUS": STATUS_RATE_HZ,
    "EXTENDED_SYS_STATE": STATUS_RATE_HZ,
    "SYSTEM_TIME": STATUS_RATE_HZ,
    "MISSION_CURRENT": STATUS_RATE_HZ,   # as PX4 streams it (MAVSDK follows the mission by it)
    "BATTERY_STATUS": BATTERY_RATE_HZ,
}
LINK_FAST = ("GLOBAL_POSITION_INT", "ATTITUDE")
# What PX4 streams on a normal link (a ground station's) of the streams a headless log leaves out
# (src/modules/mavlink/mavlink_main.cpp, configure_streams_to_default, MAVLINK_MODE_NORMAL: ALTITUDE 1 Hz,
# GPS_RAW_INT 1 Hz, VFR_HUD 4 Hz); the others of messages.PX4_STREAMS (HIL_STATE_QUATERNION, SCALED_IMU,
# ODOMETRY) when a client asks. VFR_HUD at 5 Hz, not 4: a 4 Hz slot (0.25 s) falls off the logic's 50 Hz
# grid, and every message due off it runs the vehicle's logic once more.
LINK_PX4_HZ = {"ALTITUDE": 1.0, "GPS_RAW_INT": 1.0, "VFR_HUD": 5.0}
NAMES: tuple[str, ...] = tuple(DEFAULT_RATE_HZ)
ID_OF: dict[str, int] = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in NAMES}
NAME_OF: dict[int, str] = {i: name for name, i in ID_OF.items()}

DATA_STREAMS: dict[int, tuple[str, ...]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("HIGHRES_IMU", "SCALED_IMU"),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "EXTENDED_SYS_STATE", "POSITION_TARGET_LOCAL_NED",
                                              "ATTITUDE_TARGET", "MISSION_CURRENT", "BATTERY_STATUS",
                                              "GPS_RAW_INT"),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW",),
    mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: ("ACTUATOR_OUTPUT_STATUS",),
    mavlink.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION"),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "DEBUG_VECT", "HOME_POSITION"),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(n for group in DATA_STREAMS.values() for n in group)

TIME_EPS_S = 1e-9  # float tolerance of "due now" (the schedule, the server and the swarm)
# A vehicle's logic (modes, failsafes, missions, the telemetry due) runs when its next message is due on
# some link, and at the latest this long after the last time (simulated seconds: the fast rate's period)
LOGIC_PERIOD_S = 1.0 / telemetry.FAST_RATE_HZ
# ... and this long at most for a vehicle at rest (``Autopilot.at_rest``), so that a listener that comes
# to a link (a udpout port nobody listened on) is found: the HEARTBEAT's period
REST_PERIOD_S = 1.0


def link_rates_hz(speed: float) -> dict[str, float]:
    """Default rates of a network link at simulation speed ``speed``: DEFAULT_RATE_HZ with LINK_FAST at
    the fast rate and the HEARTBEAT at least once a wall-clock second (a slowed-down simulation must
    not lose its link)."""
    rates = {**DEFAULT_RATE_HZ, **{name: telemetry.FAST_RATE_HZ for name in LINK_FAST}, **LINK_PX4_HZ}
    rates["HEARTBEAT"] = max(rates["HEARTBEAT"], 1.0 / (HEARTBEAT_PERIOD_WALL_S * speed))
    return rates


class Schedule:
    """Next due time of each message on one link. Intervals in simulation seconds; None = off.
    ``due(t)`` returns the names due at t (in NAMES order) and moves each to its next slot; a link
    that fell behind (or was not looked at while nobody listened) skips the missed slots instead of
    bursting, and keeps its phase: the next slot is the first of its grid after t."""

    def __init__(self, rates_hz: dict[str, float]):
        self.defaults = {name: _interval(rates_hz.get(name, 0.0)) for name in NAMES}
        self.interval_s: dict[str, float | None] = dict(self.defaults)
        self._next: dict[str, float] = {name: 0.0 for name in NAMES}
        self._to_grid: set[str] = set()   # sent once at a request's time: their next slot is on the grid from 0
        self.next_due_s = 0.0
        self._update_next_due()

    def due(self, t: float) -> list[str]:
        now = t + TIME_EPS_S
        if now < self.next_due_s:
            return []
        names = []
        nexts = self._next
        soonest = math.inf   # the next due time, found in the same pass
        for name, iv in self._on:
            nxt = nexts[name]
            if now >= nxt:
                names.append(name)
                if name in self._to_grid:
                    self._to_grid.discard(name)
                    nxt = (math.floor(now / iv) + 1) * iv
                else:
                    nxt += iv
                if nxt <= now:   # behind: on to the first slot of the grid after t
                    nxt += (math.floor((now - nxt) / iv) + 1) * iv
                nexts[name] = nxt
            if nxt < soonest:
                soonest = nxt
        self.next_due_s = soonest
        return names

    def set_interval(self, name: str, interval_s: float | None, now_s: float) -> None:
        """Stream ``name`` every interval_s (None: stop), the first one at once, the next ones on the grid
        of that interval from time 0, as the default streams are: whenever each request came, streams of
        one interval share their instants. (Phased at each request's time, a GCS's burst of
        SET_MESSAGE_INTERVALs that arrives over a few control steps gave the 10 Hz streams of each vehicle
        of a swarm three phases, each a pass of its logic: 30 passes a second instead of 10.)"""
        self.interval_s[name] = interval_s
        self._next[name] = now_s
        self._to_grid.add(name)
        self._update_next_due()

    def restart(self, now_s: float) -> None:
        """Every stream due at now_s, its phase starting there (after a reset of the simulated vehicle, so
        that a flown run is sampled at the instants its headless twin is)."""
        self._next = {name: now_s for name in NAMES}
        self._to_grid.clear()
        self._update_next_due()

    def reset(self, name: str, now_s: float) -> None:
        """Back to the default interval."""
        self.set_interval(name, self.defaults[name], now_s)

    def _update_next_due(self) -> None:
        """After an interval changed: the streams on (in NAMES order), and the next due time."""
        self._on = [(n, iv) for n in NAMES if (iv := self.interval_s[n]) is not None]
        self.next_due_s = min((self._next[n] for n, _ in self._on), default=math.inf)


def _interval(rate_hz: float) -> float | None:
    return 1.0 / rate_hz if rate_hz > 0.0 else None
