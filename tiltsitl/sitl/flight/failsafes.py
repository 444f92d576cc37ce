"""The vehicle's failsafes, after PX4's (its parameters; each says what happened in a STATUSTEXT, and the
heartbeat shows MAV_STATE_CRITICAL while one is in force):

* Offboard loss: in OFFBOARD, no setpoint of either kind for COM_OF_LOSS_T -> HOLD; after a further
  COM_FAIL_ACT_T in that HOLD, the action COM_OBL_RC_ACT (PX4's values: 3 Return, 4 Land, 5 Hold: stay;
  its 0-2 fly by RC sticks and 6-7 stop the motors, which this vehicle does not offer as failsafes).
* GCS link loss: armed, a GCS has been heard (a HEARTBEAT of MAV_TYPE_GCS, ``gcs_heartbeat``) and
  none for COM_DL_LOSS_T -> HOLD, then after COM_FAIL_ACT_T the action NAV_DLL_ACT (PX4's values:
  3 Land, 2 Return, 1 Hold: stay, 0 no failsafe). COM_DL_LOSS_T counts seconds of the link, which beats once a wall
  second: the vehicle waits ``link_time_scale`` (the shell's --speed, when above 1) times longer in
  its own time. A heartbeat again cancels the pending action (the vehicle stays in HOLD).
* Return is AUTO.RTL (``Vehicle.return_to_launch``: climb to RTL_RETURN_ALT, fly to the nearest rally
  point or home, descend, land; the land detector disarms after COM_DISARM_LAND). Home is the origin of
  local NED (SIM_HOME_*) unless COM_HOME_EN is 0: then, as PX4's failsafe framework falls through from a
  Return that cannot run to Land (commander/failsafe/framework.cpp getSelectedAction), every failsafe's
  Return is a LAND where the vehicle is, and its text says so.
* Low battery (``battery``): after PX4's commander (failsafe/failsafe.cpp, fromBatteryWarningActParam) with
  COM_LOW_BAT_ACT (0 warning, 1 Return, 2 Land, 3 Return at critical and Land at emergency): the low level
  only warns; critical and emergency take the action (after COM_FAIL_ACT_T of HOLD, as every failsafe here).
  An emergency Land supersedes a Return under way or pending. The texts are PX4's (its commander's
  "Low battery level! Return advised", "Critical battery level!, executing RTL", ...).
* A failsafe already landing goes on landing. The pending action is dropped when the pilot commands a
  mode (set mode, takeoff, land) or disarms, or when the vehicle is no longer in the failsafe's HOLD.

``Failsafes`` watches one ``vehicle.Vehicle`` (its mode, arming and setpoint stream), switches its mode
with ``switch`` and tells the pilot with ``tell``. Plain Python, simulation time.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight import battery

# Failsafe actions: PX4's values of COM_OBL_RC_ACT and NAV_DLL_ACT (those this vehicle has)
OBL_RETURN, OBL_LAND, OBL_HOLD = 3, 4, 5
DLL_NONE, DLL_HOLD, DLL_RETURN, DLL_LAND = 0, 1, 2, 3
# the failsafes, as ``Failsafes.in_force`` names them
OFFBOARD_LOSS, LINK_LOSS, BATTERY = "offboard loss", "GCS link loss", "low battery"
BAT_WARN, BAT_RETURN, BAT_LAND, BAT_RETURN_OR_LAND = 0, 1, 2, 3   # PX4's values of COM_LOW_BAT_ACT
LAND, RETURN = "land", "return"                              # the actions, as ``PendingAction.action`` names them
ACTION_NAMES = {LAND: "LAND", RETURN: "Return (AUTO.RTL)"}


@dataclass(frozen=True)
class PendingAction:
    """A failsafe's action (LAND or RETURN), due at ``due_s`` unless cancelled; ``text`` is said when it
    happens."""

    cause: str
    due_s: float
    text: str
    action: str = LAND


class Failsafes:
    """The failsafes of ``vehicle``. ``params`` has ``get(name) -> float`` (user units)."""

    def __init__(self, params, vehicle):
        self._params = params
        self._vehicle = vehicle
        self.in_force: str | None = None          # OFFBOARD_LOSS or LINK_LOSS while one is in force
        self.pending: PendingAction | None = None
        self.link_lost = False
        self.link_time_scale = 1.0                # simulation seconds per wall second of the link (>= 1)
        self._last_gcs_s: float | None = None     # the latest GCS HEARTBEAT (None: no GCS heard yet)
        self.battery_warning = battery.WARNING_NONE   # the battery warning acted on (armed, it only rises)

    # --- watches, run by the vehicle on every update --------------------------------------------

    def check_link(self, time_s: float) -> None:
        """GCS link loss: armed, a GCS heard once, silent for COM_DL_LOSS_T (seconds of the link)."""
        if not self._vehicle.armed or self.link_lost or self._last_gcs_s is None:
            return
        action = int(self._params.get("NAV_DLL_ACT"))
        timeout = self._params.get("COM_DL_LOSS_T")
        if action == DLL_NONE or time_s - self._last_gcs_s <= timeout * max(1.0, self.link_time_scale):
            return
        self.link_lost = True
        self._fail_safe(time_s, LINK_LOSS, f"no GCS heartbeat for {timeout:g} s (COM_DL_LOSS_T)",
                        _DLL_LANDS.get(action), "NAV_DLL_ACT")

    def check_offboard(self, time_s: float) -> bool:
        """Offboard loss: in OFFBOARD without a setpoint stream (then True: the failsafe has acted)."""
        v = self._vehicle
        if v.mode != modes.OFFBOARD or v.streaming(time_s):
            return False
        timeout = self._params.get("COM_OF_LOSS_T")
        self._fail_safe(time_s, OFFBOARD_LOSS, f"no offboard setpoint for {timeout:g} s (COM_OF_LOSS_T)",
                        _OBL_LANDS.get(int(self._params.get("COM_OBL_RC_ACT"))), "COM_OBL_RC_ACT")
        return True

    def check_battery(self, time_s: float, warning: int) -> None:
        """The battery's warning (``battery.WARNING_*``) rose while armed: say it, and at critical or emergency
        take COM_LOW_BAT_ACT's action. Disarmed, the level is only noted (a level reached on the ground is
        not a failsafe in flight: arming below critical is refused, ``Vehicle.arm``)."""
        if not self._vehicle.armed:
            self.battery_warning = warning
            return
        if warning <= self.battery_warning:
            return
        self.battery_warning = warning
        act = int(self._params.get("COM_LOW_BAT_ACT"))
        text, lands, severity = _BATTERY_TEXTS[warning].get(act, _BATTERY_TEXTS[warning][BAT_WARN])
        v = self._vehicle
        v.tell(severity, text)
        if lands is None:
            return
        threshold = _BATTERY_THRESHOLDS[warning]
        what = f"battery {_BATTERY_LEVELS[warning]} (below {threshold} {self._params.get(threshold):g})"
        self._fail_safe(time_s, BATTERY, what, lands, "COM_LOW_BAT_ACT", supersede=True)

    def run_pending(self, time_s: float) -> None:
        """The pending action, when it is due and the vehicle is still armed in the failsafe's HOLD."""
        p = self.pending
        if p is None or time_s < p.due_s:
            return
        self.pending = None
        v = self._vehicle
        if v.armed and v.mode == modes.HOLD:
            self._act(p.action, time_s)
            v.tell(mavlink.MAV_SEVERITY_CRITICAL, p.text)

    def engage(self, time_s: float, cause: str, what: str, lands: str | None, param: str) -> None:
        """Another watch's failsafe (a motor failure, ``failures.Failures``): HOLD, then ``lands`` (None: hold;
        RETURN; LAND) after COM_FAIL_ACT_T, as the failsafes here do; ``param`` names the action's parameter."""
        self._fail_safe(time_s, cause, what, lands, param)

    # --- what the pilot does ------------------------------------------------------------------------

    def gcs_heartbeat(self, time_s: float) -> None:
        """A ground station's HEARTBEAT arrived (the link to the pilot is alive)."""
        self._last_gcs_s = time_s
        if not self.link_lost:
            return
        self.link_lost = False
        text = "GCS link regained"
        if self.pending is not None and self.pending.cause == LINK_LOSS:
            self.pending = None
            text += f", failsafe action cancelled: {modes.name_of(self._vehicle.mode)}"
        if self.in_force == LINK_LOSS:
            self.in_force = self.pending.cause if self.pending is not None else None
        self._vehicle.tell(mavlink.MAV_SEVERITY_INFO, text)

    def pilot_took_over(self, mode: int) -> None:
        """An accepted mode command ends the failsafe in force (not the link watch) and its action."""
        if self.pending is not None:
            self._vehicle.tell(mavlink.MAV_SEVERITY_INFO, f"Failsafe action cancelled: {modes.name_of(mode)} commanded")
        self.pending = None
        self.in_force = LINK_LOSS if self.link_lost and self.in_force == LINK_LOSS else None

    def disarmed(self) -> None:
        """Disarmed: no failsafe, no pending action, the link watch starts afresh."""
        self.pending = None
        self.in_force = None
        self.link_lost = False

    # --- internals ----------------------------------------------------------------------------------

    def _act(self, action: str, time_s: float) -> None:
        """Take a failsafe's action now: LAND here, or RETURN (AUTO.RTL)."""
        if action == RETURN:
            self._vehicle.return_to_launch(time_s)
        else:
            self._vehicle.switch(modes.LAND, time_s)

    def _fail_safe(self, time_s: float, cause: str, what: str, lands: str | None, param: str,
                   supersede: bool = False) -> None:
        """HOLD now, and the action ``lands`` after COM_FAIL_ACT_T (None: hold; RETURN: AUTO.RTL; LAND).
        A vehicle that is landing (AUTO.LAND, or the descent of its RTL or mission) goes on landing.
        ``supersede``: a LAND replaces a Return flying or pending at once (PX4 ranks Land above Return)."""
        v = self._vehicle
        self.in_force = cause
        severity = mavlink.MAV_SEVERITY_CRITICAL
        lands = lands if v.armed else None  # disarmed: nothing to land
        if lands == RETURN and not v.has_home:  # PX4 picks the fallback when it selects the action
            lands, param = LAND, f"{param}; no home to return to: COM_HOME_EN 0"
        if v.mode == modes.LAND or v.auto.landing(v.mode):
            v.tell(severity, f"Failsafe: {what}: landing goes on")
            return
        returning = v.mode == modes.RTL or (self.pending is not None and self.pending.action == RETURN)
        if supersede and lands == LAND and returning:
            self.pending = None
            self._act(LAND, time_s)
            v.tell(severity, f"Failsafe: {what}: {ACTION_NAMES[LAND]} ({param})")
            return
        if lands == RETURN and v.mode == modes.RTL:
            v.tell(severity, f"Failsafe: {what}: Return goes on")
            return
        action = ACTION_NAMES[lands] if lands is not None else "HOLD"
        delay_s = self._params.get("COM_FAIL_ACT_T")
        if lands is not None and delay_s <= 0.0:
            self._act(lands, time_s)
            v.tell(severity, f"Failsafe: {what}: {action} ({param})")
            return
        if v.mode != modes.HOLD:
            v.switch(modes.HOLD, time_s)
        if lands is None:
            v.tell(severity, f"Failsafe: {what}: HOLD ({param})")
            return
        if self.pending is not None:  # an earlier failsafe's action comes first
            v.tell(severity, f"Failsafe: {what}: HOLD ({self.pending.cause} action pending)")
            return
        self.pending = PendingAction(cause, time_s + delay_s, f"Failsafe: {action} after {delay_s:g} s of HOLD "
                                                              f"(COM_FAIL_ACT_T, {param})", lands)
        v.tell(severity, f"Failsafe: {what}: HOLD, {action} in {delay_s:g} s ({param})")


_BATTERY_LEVELS = {battery.WARNING_LOW: "low", battery.WARNING_CRITICAL: "critical",
                   battery.WARNING_EMERGENCY: "emergency"}
_BATTERY_THRESHOLDS = {battery.WARNING_LOW: "BAT_LOW_THR", battery.WARNING_CRITICAL: "BAT_CRIT_THR",
                       battery.WARNING_EMERGENCY: "BAT_EMERGEN_THR"}
# warning level -> COM_LOW_BAT_ACT -> (PX4's commander text, the action, severity); BAT_WARN is every level's fallback
_CRIT, _EMERG = mavlink.MAV_SEVERITY_CRITICAL, mavlink.MAV_SEVERITY_EMERGENCY
_BATTERY_TEXTS: dict[int, dict[int, tuple[str, str | None, int]]] = {
    battery.WARNING_LOW: {BAT_WARN: ("Low battery level! Return advised", None, _CRIT)},
    battery.WARNING_CRITICAL: {BAT_WARN: ("Critical battery level!, landing advised", None, _CRIT),
                               BAT_RETURN: ("Critical battery level!, executing RTL", RETURN, _CRIT),
                               BAT_RETURN_OR_LAND: ("Critical battery level!, executing RTL", RETURN, _CRIT),
                               BAT_LAND: ("Critical battery level!, landing aircraft", LAND, _EMERG)},
    battery.WARNING_EMERGENCY: {BAT_WARN: ("Dangerous battery level!, please land!", None, _EMERG),
                                BAT_RETURN: ("Dangerous battery level!, executing RTL", RETURN, _EMERG),
                                BAT_RETURN_OR_LAND: ("Dangerous battery level!, executing landing", LAND, _EMERG),
                                BAT_LAND: ("Dangerous battery level!, executing landing", LAND, _EMERG)},
}
_OBL_LANDS = {OBL_RETURN: RETURN, OBL_LAND: LAND, OBL_HOLD: None}
_DLL_LANDS = {DLL_HOLD: None, DLL_RETURN: RETURN, DLL_LAND: LAND}
