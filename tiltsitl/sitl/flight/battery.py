"""The flight battery: a pack drained by the rotors' electrical power, with voltage sag under load, and
PX4 SITL's timed drain.

Two ways to drain, chosen by SIM_BAT_DRAIN (docs/mavlink.md, "Battery"):

* SIM_BAT_DRAIN > 0: PX4 SITL's battery simulator as it is (PX4 src/modules/simulation/battery_simulator/
  BatterySimulator.cpp): armed, the state of charge falls by dt / SIM_BAT_DRAIN; disarmed it is full
  again; it never falls below SIM_BAT_MIN_PCT; the voltage is the open-circuit one of that charge, and
  no current is measured (-1).
* SIM_BAT_DRAIN = 0 (the default here; PX4's range starts at 1 s): the power model. The rotors' mechanical
  power is their aerodynamic drag torque times their speed, k_m n^2 * n per rotor with k_m = c_d k_f
  (docs/frames.md: drag moment = c_d * thrust, thrust = k_f n^2); over the motor and ESC efficiency
  SIM_BAT_EFF, plus the avionics' SIM_BAT_AVION_W, it is the electrical power P the pack delivers. The
  pack is an open-circuit voltage V_oc(soc) (PX4's linear map of the charge onto BAT1_V_EMPTY ..
  BAT1_V_CHARGED per cell, times BAT1_N_CELLS) behind the internal resistance R = BAT1_N_CELLS *
  BAT1_R_INTERNAL: it delivers P = V I with V = V_oc - I R, so I = (V_oc - sqrt(V_oc^2 - 4 R P)) / 2R.
  The charge I dt leaves BAT1_CAPACITY; the charge is kept over a disarm (a real pack does not refill),
  and never falls below SIM_BAT_MIN_PCT either (PX4's way to hold a battery at a level in SITL).

Warnings after PX4's battery library (src/lib/battery/battery.cpp, determineWarning): below BAT_LOW_THR
low, below BAT_CRIT_THR critical, below BAT_EMERGEN_THR emergency; while armed the warning only rises
(PX4's commander, HealthAndArmingChecks/checks/batteryCheck.cpp). The failsafe acting on them is
``failsafes.Failsafes.check_battery``.

Pure functions for the physics; ``Battery`` is the thin shell that integrates them in simulation time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltsitl.base.params import Derived

SECONDS_PER_HOUR = 3600.0
MAH_PER_COULOMB = 1000.0 / SECONDS_PER_HOUR
# battery_status warning levels, PX4's (msg/BatteryStatus.msg) and MAV_BATTERY_CHARGE_STATE's order
WARNING_NONE, WARNING_LOW, WARNING_CRITICAL, WARNING_EMERGENCY = 0, 1, 2, 3
PARAMS = ("SIM_BAT_ENABLE", "SIM_BAT_DRAIN", "SIM_BAT_MIN_PCT", "SIM_BAT_EFF", "SIM_BAT_AVION_W", "BAT1_N_CELLS",
          "BAT1_V_EMPTY", "BAT1_V_CHARGED", "BAT1_CAPACITY", "BAT1_R_INTERNAL", "BAT_LOW_THR", "BAT_CRIT_THR",
          "BAT_EMERGEN_THR")


# --- the physics: pure functions ------------------------------------------------------------------

def rotor_power_w(motor_rad_s, kf_n_s2: float, cd_m: float) -> float:
    """Mechanical power of the rotors: sum over rotors of k_m |n|^3, k_m = c_d k_f (drag torque k_m n^2
    times the speed n)."""
    n = np.abs(np.asarray(motor_rad_s, dtype=float))
    return float(cd_m * kf_n_s2 * np.sum(n ** 3))


def hover_power_w(mass_kg: float, gravity_m_s2: float, kf_n_s2: float, cd_m: float, rotors: int = 4) -> float:
    """Mechanical power of ``rotors`` vertical rotors carrying the weight m g: each carries m g / rotors =
    k_f n^2, so P = rotors c_d k_f n^3 = c_d m g sqrt(m g / (rotors k_f))."""
    weight = mass_kg * gravity_m_s2
    return cd_m * weight * math.sqrt(weight / (rotors * kf_n_s2))


def electrical_power_w(mechanical_w: float, efficiency: float, avionics_w: float) -> float:
    """What the pack delivers: the rotors' mechanical power over the motor+ESC efficiency, plus the avionics."""
    return mechanical_w / efficiency + avionics_w


def open_circuit_v(soc: float, n_cells: int, v_empty: float, v_charged: float) -> float:
    """PX4 SITL's pack voltage of a state of charge (0..1): linear from empty to charged, per cell."""
    return n_cells * (v_empty + soc * (v_charged - v_empty))


def load_current_a(power_w: float, v_oc: float, r_ohm: float) -> float:
    """The current at which a source V_oc behind R delivers ``power_w`` (P = (V_oc - I R) I, the smaller
    root). More than the pack can give (V_oc^2 / 4R): the current of its maximum power, V_oc / 2R."""
    if power_w <= 0.0 or v_oc <= 0.0:
        return 0.0
    if r_ohm <= 0.0:
        return power_w / v_oc
    disc = v_oc * v_oc - 4.0 * r_ohm * power_w
    return (v_oc - math.sqrt(max(disc, 0.0))) / (2.0 * r_ohm)


def warning_of(soc: float, low: float, critical: float, emergency: float) -> int:
    """PX4's battery warning for a state of charge (src/lib/battery/battery.cpp, determineWarning)."""
    if soc < emergency:
        return WARNING_EMERGENCY
    if soc < critical:
        return WARNING_CRITICAL
    if soc < low:
        return WARNING_LOW
    return WARNING_NONE


def timed_soc(soc: float, dt_s: float, drain_s: float, armed: bool) -> float:
    """PX4 SITL's timed drain (BatterySimulator.cpp): armed, minus dt / SIM_BAT_DRAIN; disarmed, full."""
    return soc - dt_s / drain_s if armed else 1.0


# --- the shell: one pack, integrated in simulation time ---------------------------------------------

@dataclass
class BatteryState:
    """What BATTERY_STATUS and SYS_STATUS show. Current and charge are None when not measured (the timed
    drain); ``soc`` 0..1."""

    enabled: bool = True
    soc: float = 1.0
    voltage_v: float = 0.0
    current_a: float | None = None
    consumed_mah: float | None = None
    energy_j: float | None = None
    time_remaining_s: float | None = None
    warning: int = WARNING_NONE
    n_cells: int = 0


class Battery:
    """The vehicle's pack. ``params`` has ``get(name)`` (user units); ``kf_n_s2``, ``cd_m``: the airframe's thrust
    and drag coefficients, which make the rotors' load (``rotor_power_w``)."""

    def __init__(self, params, kf_n_s2: float, cd_m: float):
        self._params = params
        self._values = Derived(params, PARAMS)   # read again only after a PARAM_SET (a swarm updates often)
        self.kf_n_s2 = kf_n_s2
        self.cd_m = cd_m
        self._last_s: float | None = None
        self._was_armed = False
        self.soc = 1.0                 # the state of charge, 0..1 (SIM_BAT_MIN_PCT applied)
        self.charge_c = 0.0            # the power model: charge drawn since start (coulomb)
        self.energy_j = 0.0            # ... and the energy delivered, the integral of V I dt
        self.power_w = 0.0             # the electrical power of the last update
        self.state = BatteryState()
        self._warning = WARNING_NONE
        # PX4's injected battery failure (MAV_CMD_INJECT_FAILURE, FAILURE_UNIT_SYSTEM_BATTERY, OFF): the pack reads
        # empty (BatterySimulator.cpp: the empty cell voltage), here with its charge at 0, until cleared (OK)
        self.force_empty = False

    def update(self, time_s: float, motor_rad_s, armed: bool) -> BatteryState:
        """Integrate from the last update to ``time_s`` with the load of ``motor_rad_s`` (the rectangle
        rule at the interval's end: the logic runs every 20 ms or less while the rotors turn)."""
        (enabled, drain_s, min_pct, eff, avionics_w, n_cells, v_empty, v_charged, capacity_mah, r_cell,
         low, critical, emergency) = self._values.values()
        dt = 0.0 if self._last_s is None else max(time_s - self._last_s, 0.0)
        self._last_s = time_s
        n_cells = int(n_cells)
        floor = min_pct / 100.0
        if not enabled:
            self.state = BatteryState(enabled=False)
            self._warning = WARNING_NONE
            return self.state
        if drain_s > 0.0:   # PX4 SITL's timed drain
            self.soc = max(timed_soc(self.soc, dt, drain_s, armed), floor)
            v = open_circuit_v(self.soc, n_cells, v_empty, v_charged)
            current = consumed = energy = remaining = None
            self.power_w = 0.0
        else:               # the power model
            v_oc = open_circuit_v(self.soc, n_cells, v_empty, v_charged)
            mech = rotor_power_w(motor_rad_s, self.kf_n_s2, self.cd_m) if armed else 0.0
            self.power_w = electrical_power_w(mech, eff, avionics_w)
            current = load_current_a(self.power_w, v_oc, n_cells * max(r_cell, 0.0))
            v = v_oc - current * n_cells * max(r_cell, 0.0)
            self.charge_c += current * dt
            self.energy_j += v * current * dt
            capacity_c = capacity_mah / MAH_PER_COULOMB
            if capacity_c > 0.0:   # BAT1_CAPACITY unset (-1): PX4's simulator does not drain either
                self.soc = max(1.0 - self.charge_c / capacity_c, floor)
            else:
                self.soc = max(self.soc, floor)
            consumed, energy = self.charge_c * MAH_PER_COULOMB, self.energy_j
            # at the present current, the charge left lasts (PX4 averages the current; here the load now)
            remaining = self.soc * capacity_c / current if current > 0.0 and capacity_c > 0.0 else None
        soc = self.soc
        if self.force_empty:
            soc, v = 0.0, open_circuit_v(0.0, n_cells, v_empty, v_charged)
        level = warning_of(soc, low, critical, emergency)
        # armed, the warning only rises (PX4's batteryCheck.cpp); disarmed it follows the charge
        self._warning = max(self._warning, level) if armed and self._was_armed else level
        self._was_armed = armed
        real = (lambda x: None if x is None else float(x))   # noqa: E731 - plain floats, not numpy scalars
        self.state = BatteryState(True, float(soc), float(v), real(current), real(consumed), real(energy),
                                  real(remaining), self._warning, n_cells)
        return self.state
