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

# Rotor k = 1..4 at azimuth 45, 135, 225, 315 degrees in FRD (docs/paper-corrections.md: the paper's
# pi/2 i + pi/4 with i = 1..4 shifts every rotor by one place).
ROTOR_AZIMUTH_RAD = np.deg2rad([45.0, 135.0, 225.0, 315.0])
# Spin directions: the sign of each rotor's drag moment along its thrust (eq. 11, docs/paper-corrections.md).
ROTOR_SPIN = np.array([-1.0, 1.0, -1.0, 1.0])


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
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.kf_n_s2))

    def rotor_positions_frd_m(self) -> np.ndarray:
        """(4, 3) rotor hub positions in the body frame (eq. 2)."""
        c, s = np.cos(ROTOR_AZIMUTH_RAD), np.sin(ROTOR_AZIMUTH_RAD)
        return self.arm_m * np.stack([c, s, np.zeros(4)], axis=1)


def load(path: str | Path | None = None) -> Airframe:
    """Read and validate an airframe file; None loads the paper's vehicle."""
    if path is None:
        path = resources.files("tiltsitl") / "data" / "paper_airframe.toml"
    t = tomlfile.load(path)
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
        raise tomlfile.FileError(f"{path}: limits.motor_max_rad_s must exceed limits.motor_min_rad_s")
    if af.tilt_max_rad <= af.tilt_min_rad:
        raise tomlfile.FileError(f"{path}: limits.tilt_max_deg must exceed limits.tilt_min_deg")
    return af
