"""The flight logic of many vehicles as array operations: which of the vehicles due need their Python path.

A flying vehicle's logic (``Autopilot.after_step``: ``Vehicle.update``'s land detector, battery, failsafe timers
and mode progress, then the mission transfer, the actuator watch, the geofence and the link health) changes
nothing on most of its 50 Hz runs: the land detector sees no ground contact, no timer has run out, the leg
being flown is not over, the vehicle is inside the fence. ``FleetLogic.quiet`` finds those vehicles for all
the vehicles due at once, in numpy: from a snapshot of each vehicle's state taken after its Python path last
ran (``refresh``: the thresholds, the deadlines of its timers, the leg's end), and from the OUT rows of now.
A quiet vehicle's logic is then only its battery's integration (``battery_step``: the same arithmetic as
``battery.Battery.update``, over the arrays, written back) and its telemetry; every other vehicle, and every
vehicle that was handed a message (``stale``: a command, a parameter, a heartbeat may change any of it),
runs the per-vehicle path, which alone makes every transition, says every text and takes every action. So
the events and their times are the per-vehicle path's (tests/sitl/flight/test_fleet_logic.py compares them
on random fleets); the single vehicle of ``serve`` and ``Bench`` keep the per-vehicle path alone.

Quiet means, for vehicle i at time t (the time ``after_step`` passes the vehicle), all of:

* the snapshot: armed, off the ground since arming, in HOLD, OFFBOARD, AUTO.TAKEOFF or AUTO.MISSION flying a
  leg; the land detector with no stage begun; no sticks, no orbit; no pending failsafe action, or one due
  after t; no mission transfer, log download, injected failure, failed motor or saturation episode going
  on; the motor-failure watch with nothing to find or turn (``motor_failure.FlyOn.quiet``); no uploaded
  fence zones; no signing; a power-model battery (or none);
* the land detector (``land_detector``): off the ground and no ground contact (|v_d| >= LNDMC_Z_VEL_MAX or
  the upward force asked >= LNDMC_THR_FRAC m g);
* the link-loss timer: t - (last GCS heartbeat) <= COM_DL_LOSS_T x link_time_scale (or no link watch);
  offboard loss: t - (last setpoint) <= COM_OF_LOSS_T in OFFBOARD; the pending action's due time after t;
* the battery's warning after this step no higher than the one acted on;
* the geofence: inside GF_MAX_HOR_DIST and GF_MAX_VER_DIST (within a relative margin FENCE_MARGIN: a vehicle
  that close to the fence goes by the per-vehicle path, whose distance is math.hypot's);
* progress: the takeoff ramp not yet at its altitude; the mission's leg not yet done, nor its blend due;
  the link health's next sample after t; no actuator saturation in the OUT row.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20.common import MISSION_STATE_ACTIVE

from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight import battery
from tiltsitl.sitl.flight.battery import MAH_PER_COULOMB, BatteryState
from tiltsitl.sitl.flight.geofence import NONE as FENCE_OFF
from tiltsitl.sitl.protocol.streams import LOGIC_PERIOD_S, TIME_EPS_S

FULL, QUIET, IDLE = 0, 1, 2   # what a due vehicle runs (FleetLogic.quiet)
FENCE_MARGIN = 1e-9   # relative: this close to the fence (or beyond) the per-vehicle path decides
INF = math.inf
_VD, _FD = OUT.vel_ned_m_s + 2, OUT.cmd_force_ned_n + 2
_X, _Y, _Z = OUT.pos_ned_m, OUT.pos_ned_m + 1, OUT.pos_ned_m + 2
_MOTORS = OUT["motor_rad_s"]
QUIET_MODES = (modes.HOLD, modes.OFFBOARD, modes.TAKEOFF, modes.MISSION)

# the snapshot's float columns (one row per vehicle), and the battery's
SNAP = ("z_vel_max", "thr_force_n", "link_s", "link_limit_s", "offboard_s", "offboard_limit_s", "pending_s",
        "leg_t0_s", "leg_duration_s", "blend_s", "health_s", "tko_start_s", "tko_speed", "tko_dist_m",
        "fence_hor_m", "fence_ver_m", "bat_warning_acted")
BAT = ("last_s", "soc", "charge_c", "energy_j", "warning", "enabled", "min_pct", "eff", "avionics_w", "n_cells",
       "v_empty", "v_charged", "capacity_mah", "r_cell", "low", "critical", "emergency", "kf", "cd")
_S = {name: k for k, name in enumerate(SNAP)}
_B = {name: k for k, name in enumerate(BAT)}


def mission_deadlines(auto) -> tuple[float, float, float] | None:
    """(t0, duration, blend instant) of the leg AUTO.MISSION flies, while the mission can only be flying it (its
    progress, ``navigator.Mission._progress``, waits for ``t - t0 >= duration``, and a waypoint flown through
    for the blend instant; a leg that blends out of the one before is not done before its own end either);
    None when it may do anything else (no leg, a hold, a landing, the mission not running)."""
    m = auto.mission
    s, g = m.steps, m.guidance
    if g is None or s is None or not s.places or m.landing or g.leg is None or m.state != MISSION_STATE_ACTIVE:
        return None
    leg = g.leg
    blend = leg.t0_s + leg.profile.duration_s - s.overlap_s if s.overlap_s > 0.0 and len(s.places) == 1 else INF
    return leg.t0_s, leg.profile.duration_s, blend


def snapshot(ap) -> tuple[bool, list[float], list[float] | None]:
    """(whether vehicle ``ap`` can be quiet at all, its SNAP row, its BAT row or None): read from its Python
    objects after its per-vehicle path ran (nothing here changes them)."""
    v = ap.vehicle
    ld, fs, bat = v.land_detector, v.failsafes, v.battery
    row = [0.0] * len(SNAP)
    ok = (v.armed and v.mode in QUIET_MODES and ld.flew and ld._armed_s is not None and not ld.ground_contact
          and not ld.maybe_landed and not ld.landed and ld._landed_s is None
          and all(since is None for since in ld._since.values()) and v._touchdown is None and v._ground is None
          and v._out is ap._out and v.auto.orbit is None and not v.auto.zones and ap.signing is None
          and ap.missions.transfer.idle and ap.logs.idle and not ap.missions.mission.reached
          and not ap.missions.mission.issued and ap.actuators._episode is None and ap.actuators._watch is None
          and ap.actuators.failed_motor == int(ap.params.get("SIM_MOT_FAIL")) and (v.fly_on is None or v.fly_on.quiet)
          and ap._zones.outside is False and ap._fence.outside is False and not v.events
          and not (ap.failures.motors or ap.failures.sensors or ap.failures._events or ap.failures.position_lost
                   or ap.failures._descent))
    if not ok:
        return False, row, None
    get = ap.params.get
    trig, z_vel_max, thr_frac, _ = ld._limits.values()
    row[_S["z_vel_max"]], row[_S["thr_force_n"]] = z_vel_max, thr_frac * v.weight_n
    if fs.link_lost or fs._last_gcs_s is None or int(get("NAV_DLL_ACT")) == 0:
        row[_S["link_s"]], row[_S["link_limit_s"]] = 0.0, INF
    else:
        row[_S["link_s"]], row[_S["link_limit_s"]] = fs._last_gcs_s, get("COM_DL_LOSS_T") * max(1.0, fs.link_time_scale)
    if v.mode == modes.OFFBOARD:
        row[_S["offboard_s"]], row[_S["offboard_limit_s"]] = v._last_setpoint_s, get("COM_OF_LOSS_T")
    else:
        row[_S["offboard_s"]], row[_S["offboard_limit_s"]] = 0.0, INF
    row[_S["pending_s"]] = INF if fs.pending is None else fs.pending.due_s
    row[_S["leg_t0_s"]], row[_S["leg_duration_s"]], row[_S["blend_s"]] = 0.0, INF, INF
    if v.mode == modes.MISSION:
        deadlines = mission_deadlines(v.auto)
        if deadlines is None:
            return False, row, None
        row[_S["leg_t0_s"]], row[_S["leg_duration_s"]], row[_S["blend_s"]] = deadlines
    row[_S["health_s"]] = ap.link_health._next_sample_s
    row[_S["tko_start_s"]], row[_S["tko_speed"]], row[_S["tko_dist_m"]] = 0.0, 0.0, INF
    if v.mode == modes.TAKEOFF:
        row[_S["tko_start_s"]], row[_S["tko_speed"]] = v._mode_start_s, get("MPC_TKO_SPEED")
        row[_S["tko_dist_m"]] = abs(v._takeoff_goal_z_m() - v._anchor.pos_ned_m[2])
    action, hor, ver = (get(name) for name in ("GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"))
    fence_on = int(action) != FENCE_OFF
    row[_S["fence_hor_m"]] = hor if fence_on and hor > 0.0 else INF
    row[_S["fence_ver_m"]] = ver if fence_on and ver > 0.0 else INF
    row[_S["bat_warning_acted"]] = fs.battery_warning
    (enabled, drain_s, min_pct, eff, avionics_w, n_cells, v_empty, v_charged, capacity_mah, r_cell, low, critical,
     emergency) = bat._values.values()
    if bat._last_s is None or not bat._was_armed or bat.force_empty or (enabled and (drain_s > 0.0
                                                                                    or capacity_mah <= 0.0)):
        return False, row, None
    b = [bat._last_s, bat.soc, bat.charge_c, bat.energy_j, bat._warning, 1.0 if enabled else 0.0, min_pct, eff,
         avionics_w, int(n_cells), v_empty, v_charged, capacity_mah, r_cell, low, critical, emergency, bat.kf_n_s2,
         bat.cd_m]
    return True, row, b


def battery_step(bat: np.ndarray, t: float, motor_rad_s: np.ndarray) -> dict[str, np.ndarray]:
    """``battery.Battery.update`` of armed power-model packs (rows of BAT) to time ``t``, over the arrays, in
    its order of operations (so the floats are its own): the new state, nothing written."""
    c = {name: bat[:, k] for name, k in _B.items()}
    dt = np.maximum(t - c["last_s"], 0.0)
    n_cells = c["n_cells"]
    v_oc = n_cells * (c["v_empty"] + c["soc"] * (c["v_charged"] - c["v_empty"]))
    n = np.abs(motor_rad_s)
    mech = c["cd"] * c["kf"] * np.sum(n ** 3, axis=1)
    power = mech / c["eff"] + c["avionics_w"]
    r = n_cells * np.maximum(c["r_cell"], 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = v_oc * v_oc - 4.0 * r * power
        current = np.where(r <= 0.0, power / v_oc, (v_oc - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * r))
        current = np.where((power <= 0.0) | (v_oc <= 0.0), 0.0, current)
    v = v_oc - current * n_cells * np.maximum(c["r_cell"], 0.0)   # (Battery.update's order: I n R)
    charge = c["charge_c"] + current * dt
    energy = c["energy_j"] + v * current * dt
    capacity_c = c["capacity_mah"] / MAH_PER_COULOMB
    soc = np.maximum(1.0 - charge / capacity_c, c["min_pct"] / 100.0)
    level = np.where(soc < c["emergency"], battery.WARNING_EMERGENCY,
                     np.where(soc < c["critical"], battery.WARNING_CRITICAL,
                              np.where(soc < c["low"], battery.WARNING_LOW, battery.WARNING_NONE)))
    warning = np.maximum(c["warning"], level)   # armed since the last update: it only rises
    with np.errstate(invalid="ignore", divide="ignore"):
        remaining = np.where(current > 0.0, soc * capacity_c / current, np.nan)
    return {"soc": soc, "voltage_v": v, "current_a": current, "charge_c": charge, "energy_j": energy,
            "consumed_mah": charge * MAH_PER_COULOMB, "remaining_s": remaining, "warning": warning,
            "power_w": power}


class FleetLogic:
    """The snapshot of ``autopilots`` (one row each), the vectorised checks, and the quiet vehicles' step."""

    def __init__(self, autopilots: list, out: np.ndarray):
        n = len(autopilots)
        self.autopilots = autopilots
        self.out = out                                  # the fleet's OUT rows (one per vehicle)
        self.stale = np.ones(n, dtype=bool)             # handed something since the snapshot: no snapshot
        self.eligible = np.zeros(n, dtype=bool)         # the snapshot allows quiet runs
        self.powered = np.zeros(n, dtype=bool)          # its battery is enabled (else nothing integrates)
        self.snap = np.zeros((n, len(SNAP)))
        self.bat = np.zeros((n, len(BAT)))
        self.telemetry_due = np.zeros(n)                # each vehicle's next telemetry message (Autopilot.next_due_s)
        self.quiet_runs = 0                             # counts, for the bench and the console
        self.full_runs = 0

    def ran(self, i: int, full: bool) -> None:
        """Vehicle i's logic ran (``full``: its per-vehicle path, else its telemetry alone): when its next
        telemetry message is due, and after a full run its snapshot again."""
        if full:
            self.refresh(i)
        self.telemetry_due[i] = self.autopilots[i].next_due_s()

    def next_logic_s(self, i: int, now_s: float) -> float:
        """``Autopilot.next_logic_s`` of a quiet vehicle (armed: never at rest) whose telemetry is not due."""
        return min(now_s + LOGIC_PERIOD_S, float(self.telemetry_due[i]))

    def refresh(self, i: int) -> None:
        """Vehicle i's per-vehicle path ran: its snapshot again."""
        ok, row, bat = snapshot(self.autopilots[i])
        self.eligible[i], self.stale[i] = ok, False
        self.snap[i] = row
        if bat is not None:
            self.bat[i] = bat
            self.powered[i] = bat[_B["enabled"]] != 0.0

    def quiet(self, due: np.ndarray, t: float, t_out: float) -> np.ndarray:
        """Of the vehicles ``due`` (indices), FULL: those that must run their per-vehicle path at time ``t``;
        QUIET: those that need not (their battery integrated to t here, ``battery_step``, written back), whose
        telemetry is due at the OUT rows' time ``t_out``; IDLE: quiet, and no telemetry due either (nothing
        of theirs runs: their links' listeners are looked at again with their next message)."""
        if due.size == 0:
            return np.zeros(0, dtype=np.int8)
        s = self.snap[due]
        out = self.out[due]
        col = {name: s[:, k] for name, k in _S.items()}
        ok = self.eligible[due] & ~self.stale[due]
        ok &= out[:, OUT.on_ground] == 0.0
        ok &= out[:, OUT.saturated] == 0.0
        ok &= ~((np.abs(out[:, _VD]) < col["z_vel_max"]) & (-out[:, _FD] < col["thr_force_n"]))   # no contact
        ok &= t - col["link_s"] <= col["link_limit_s"]
        ok &= t - col["offboard_s"] <= col["offboard_limit_s"]
        ok &= t < col["pending_s"]
        ok &= (t - col["leg_t0_s"] < col["leg_duration_s"]) & (t < col["blend_s"])
        ok &= t < col["health_s"]
        ok &= col["tko_speed"] * np.maximum(t - col["tko_start_s"], 0.0) < col["tko_dist_m"]
        ok &= np.hypot(out[:, _X], out[:, _Y]) < col["fence_hor_m"] * (1.0 - FENCE_MARGIN)
        ok &= -out[:, _Z] < col["fence_ver_m"] * (1.0 - FENCE_MARGIN)
        powered = ok & self.powered[due]
        if powered.any():
            rows = due[powered]
            new = battery_step(self.bat[rows], t, self.out[rows][:, _MOTORS])
            rises = new["warning"] > self.snap[rows, _S["bat_warning_acted"]]
            ok[np.flatnonzero(powered)[rises]] = False
            keep = ~rises
            self._write_battery(rows[keep], t, {k: a[keep] for k, a in new.items()})
        for i in due[ok & ~self.powered[due]]:
            self.autopilots[i].vehicle.battery._last_s = t   # (a pack switched off only keeps the time)
        self.quiet_runs += int(ok.sum())
        self.full_runs += int(ok.size - ok.sum())
        return np.where(ok, np.where(self.telemetry_due[due] > t_out + TIME_EPS_S, IDLE, QUIET), FULL).astype(np.int8)

    def _write_battery(self, rows: np.ndarray, t: float, new: dict[str, np.ndarray]) -> None:
        b = self.bat
        b[rows, _B["last_s"]] = t
        b[rows, _B["soc"]], b[rows, _B["charge_c"]] = new["soc"], new["charge_c"]
        b[rows, _B["energy_j"]], b[rows, _B["warning"]] = new["energy_j"], new["warning"]
        cols = [new[k].tolist() for k in ("soc", "voltage_v", "current_a", "charge_c", "energy_j", "consumed_mah",
                                          "remaining_s", "warning", "power_w")]
        n_cells = b[rows, _B["n_cells"]].astype(int).tolist()
        for i, soc, v, cur, charge, energy, consumed, remaining, warning, power, cells in zip(rows.tolist(), *cols,
                                                                                            n_cells):
            pack = self.autopilots[i].vehicle.battery
            pack._last_s, pack.soc, pack.charge_c, pack.energy_j, pack.power_w = t, soc, charge, energy, power
            pack._warning = int(warning)
            pack.state = BatteryState(True, soc, v, cur, consumed, energy,
                                      None if remaining != remaining else remaining, int(warning), cells)
