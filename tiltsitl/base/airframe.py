"""The airframe as data: mass, inertia, rotor geometry and coefficients, actuator limits and lags.

Loaded from a TOML file (the paper's vehicle ships as ``data/paper_airframe.toml``); every value
is validated and errors name the file and key. Geometry follows docs/frames.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from tiltsitl.base import tomlfile
from tiltsitl.base.tomlfile import Table

# Rotor k = 1..4 at azimuth 45, 135, 225, 315 degrees in FRD (docs/paper-corrections.md: the paper's
# pi/2 i + pi/4 with i = 1..4 shifts every rotor by one place).
ROTOR_AZIMUTH_RAD = np.deg2rad([45.0, 135.0, 225.0, 315.0])
# Spin directions: the sign of each rotor's drag moment along its thrust (eq. 11, docs/paper-corrections.md).
ROTOR_SPIN = np.array([-1.0, 1.0, -1.0, 1.0])
ROTORS = len(ROTOR_SPIN)
PAPER = resources.files("tiltsitl") / "data" / "paper_airframe.toml"   # the paper's vehicle


@dataclass(frozen=True)
class Airframe:
    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]   # diagonal of J_B, body FRD
    arm_m: float                                 # l
    gravity_m_s2: float
    kf_n_s2: float                               # thrust = kf n^2
    cd_m: float                                  # drag moment = cd * thrust
    motor_min_rad_s: float
    motor_max_rad_s: float
    tilt_min_rad: float
    tilt_max_rad: float
    motor_time_constant_s: float
    servo_time_constant_s: float

    @property
    def hover_motor_rad_s(self) -> float:
        """Motor speed at which four vertical rotors carry the weight: sqrt(m g / (4 kf))."""
        return self.hover_speed_rad_s(ROTORS)

    def hover_speed_rad_s(self, rotors: int, mass_scale: float = 1.0) -> float:
        """Motor speed at which ``rotors`` vertical rotors carry the true weight s m g (s = SIM_MASS_SCALE):
        rotors kf n^2 = s m g (eq. 7: thrust kf n^2 per rotor). The least n_max that can hover at all."""
        return math.sqrt(mass_scale * self.mass_kg * self.gravity_m_s2 / (rotors * self.kf_n_s2))

    def rotor_positions_frd_m(self) -> np.ndarray:
        """(4, 3) rotor hub positions in the body frame (eq. 2)."""
        c, s = np.cos(ROTOR_AZIMUTH_RAD), np.sin(ROTOR_AZIMUTH_RAD)
        return self.arm_m * np.stack([c, s, np.zeros(4)], axis=1)


def load(path: str | Path | None = None) -> Airframe:
    """Read and validate an airframe file; None loads the paper's vehicle."""
    return _read(tomlfile.load(PAPER if path is None else path))


def with_overrides(overrides: Table) -> Airframe:
    """The paper's vehicle with the values of ``overrides`` put over its own: a table with the sections and
    keys of an airframe file, each optional (a mission's ``[airframe]``, e.g. ``limits.motor_max_rad_s``).
    The result is validated as a whole file; errors name the overriding file and its key path, and an
    unknown key lists the close names."""
    merged = _merged(tomlfile.load(PAPER).data, overrides.data)
    return _read(Table(merged, overrides.file, overrides.where))


def check_hover(af: Airframe, rotors: int = ROTORS, mass_scale: float = 1.0) -> None:
    """Raise ValueError when ``rotors`` rotors at full speed cannot lift the true weight s m g: at most
    rotors kf n_max^2 upwards (every rotor vertical), against s m g. A necessary condition only (it
    ignores the moments), so it refuses a vehicle that cannot hover, never one that can."""
    weight_n = mass_scale * af.mass_kg * af.gravity_m_s2
    lift_n = rotors * af.kf_n_s2 * af.motor_max_rad_s ** 2
    if lift_n < weight_n:
        scale = f"{mass_scale:g} x " if mass_scale != 1.0 else ""
        raise ValueError(
            f"cannot hover on {rotors} rotors: they lift at most {rotors} kf n_max^2 = "
            f"{rotors} x {af.kf_n_s2:g} x {af.motor_max_rad_s:g}^2 = {lift_n:.2f} N, the weight is "
            f"{scale}m g = {weight_n:.2f} N (hover needs {weight_n / rotors:.2f} N per rotor, "
            f"n_max >= {af.hover_speed_rad_s(rotors, mass_scale):.2f} rad/s)")


def _merged(base: dict, over: dict) -> dict:
    """``over``'s keys over ``base``'s, table by table (a value that is not a table replaces)."""
    out = dict(base)
    for key, value in over.items():
        both = isinstance(value, dict) and isinstance(base.get(key), dict)
        out[key] = _merged(base[key], value) if both else value
    return out


def _read(t: Table) -> Airframe:
    name = t.string("name")
    body, rotor, limits, dyn = t.table("body"), t.table("rotor"), t.table("limits"), t.table("dynamics")
    t.done()
    af = Airframe(
        name=name,
        mass_kg=body.number("mass_kg", minimum=1e-3),
        inertia_kg_m2=body.vector("inertia_kg_m2", 3, minimum=1e-9),
        arm_m=body.number("arm_m", minimum=1e-3),
        gravity_m_s2=body.number("gravity_m_s2", minimum=0.0),
        kf_n_s2=rotor.number("kf_n_s2", minimum=1e-12),
        cd_m=rotor.number("cd_m", minimum=0.0),
        motor_min_rad_s=limits.number("motor_min_rad_s", minimum=0.0),
        motor_max_rad_s=limits.number("motor_max_rad_s", minimum=0.0),
        tilt_min_rad=math.radians(limits.number("tilt_min_deg", minimum=-180.0, maximum=180.0)),
        tilt_max_rad=math.radians(limits.number("tilt_max_deg", minimum=-180.0, maximum=180.0)),
        motor_time_constant_s=dyn.number("motor_time_constant_s", minimum=0.0, maximum=10.0),
        servo_time_constant_s=dyn.number("servo_time_constant_s", minimum=0.0, maximum=10.0),
    )
    for tab in (body, rotor, limits, dyn):
        tab.done()
    if af.motor_max_rad_s <= af.motor_min_rad_s:
        raise limits.error("motor_max_rad_s", f"must exceed motor_min_rad_s = {af.motor_min_rad_s:g}, "
                                              f"got {af.motor_max_rad_s:g}")
    if af.tilt_max_rad <= af.tilt_min_rad:
        raise limits.error("tilt_max_deg", f"must exceed tilt_min_deg = {math.degrees(af.tilt_min_rad):g}, "
                                           f"got {math.degrees(af.tilt_max_rad):g}")
    return af
