"""Signs the paper prints wrongly or leaves open, against closed forms (docs/paper-corrections.md): the
thrust of eq. (7) points up the rotor axis, and the disturbances act in the frames of eqs. (5) and (8)."""

import math

import numpy as np

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import STATE
from tiltsitl.base.params import ROW
from tiltsitl.plant import dynamics

AF = airframe.load()


def test_a_level_rotor_lifts_and_raises_its_corner():
    """Rotor 1 (front right) alone, level, at n: thrust k_f n^2 up (-z in FRD; eq. 7 prints +, which pushes
    down), so it raises the right side (negative roll), the nose (positive pitch), and its drag yaws the
    vehicle by +c_d f (the sign of row M_z, column N_v1 of eq. 33)."""
    n = 500.0
    f = AF.kf_n_s2 * n * n
    a = AF.arm_m / math.sqrt(2.0)
    F, M = dynamics.rotor_wrench(core.parameter_row(AF), np.array([n, 0.0, 0.0, 0.0]), np.zeros(4))
    np.testing.assert_allclose(F, [0.0, 0.0, -f], atol=1e-12)
    np.testing.assert_allclose(M, [-a * f, a * f, AF.cd_m * f], atol=1e-12)


def test_four_level_rotors_at_the_hover_speed_carry_the_weight():
    n = math.sqrt(AF.mass_kg * AF.gravity_m_s2 / (4.0 * AF.kf_n_s2))
    F, M = dynamics.rotor_wrench(core.parameter_row(AF), np.full(4, n), np.zeros(4))
    np.testing.assert_allclose(F, [0.0, 0.0, -AF.mass_kg * AF.gravity_m_s2], rtol=1e-12)
    np.testing.assert_allclose(M, 0.0, atol=1e-12)


def test_disturbance_force_is_world_and_moment_is_body():
    """A vehicle yawed 90 degrees (nose east), motors off, high up, under a constant F_delta = m [1, 0, 0] N
    and M_delta = [0.01, 0, 0] N m: after 1 s it moves north at 1 m/s (plus free fall), whatever its attitude,
    and spins about its own x axis (east) at M / J_xx t. A body-frame force would push it east; a
    world-frame moment would spin it about north, its body -y."""
    m, jx, moment = AF.mass_kg, AF.inertia_kg_m2[0], 0.01
    quat = m3.quat_from_euler(0.0, 0.0, math.pi / 2)
    f = core.Fleet.create(AF, {"SIM_DIST_TYPE": 2, "SIM_DIST_FX": m * 1.0, "SIM_DIST_MX": moment},
                          pos_ned_m=(0.0, 0.0, -100.0), quat=quat)
    f.row[0, ROW.armed] = 0.0
    f.advance(1.0, core.hold_setpoint((0.0, 0.0, -100.0), quat))
    np.testing.assert_allclose(f.x[0, STATE["vel_ned_m_s"]], [1.0, 0.0, AF.gravity_m_s2], atol=1e-9)
    np.testing.assert_allclose(f.x[0, STATE["omega_frd_rad_s"]], [moment / jx, 0.0, 0.0], atol=1e-9)
