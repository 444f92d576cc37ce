"""From airframe geometry to the wrench the rotors make (eqs. 1-2, 6, 10-11, 13-14, 30-33).

Rotor k sits at r_k = l [cos theta_k, sin theta_k, 0] and tilts by alpha_k about its arm
(R_k = Rz(theta_k) Rx(alpha_k)); its thrust f_k = k_f n_k^2 points along
R_k [0, 0, -1] = [-sin theta_k sin alpha_k, cos theta_k sin alpha_k, -cos alpha_k] (FRD),
and it adds the drag moment sigma_k c_d times that force (eq. 11). With the lateral and
vertical components N_l = f sin alpha, N_v = f cos alpha (eqs. 30-31) the body wrench is
linear in N: [F; M] = A N with the constant 6x8 matrix of eq. (33) as corrected in docs/paper-corrections.md.

``allocation_matrix`` builds A from geometry, as PX4's ActuatorEffectiveness does
(moment = r x axis + km axis); ``exact_effectiveness`` is A(alpha) of eqs. (13)-(14).
"""

from __future__ import annotations

import numpy as np

from tiltsitl.base.airframe import ROTOR_AZIMUTH_RAD, ROTOR_SPIN, Airframe


def _columns(af: Airframe, direction: np.ndarray) -> np.ndarray:
    """(6, 4): body wrench per unit force of each rotor pushing along ``direction`` (4, 3)."""
    r = af.rotor_positions_frd_m()
    moment = np.cross(r, direction) + af.cd_m * ROTOR_SPIN[:, None] * direction
    return np.concatenate([direction, moment], axis=1).T


def lateral_directions() -> np.ndarray:
    """(4, 3) unit directions of positive N_l: [-sin theta, cos theta, 0]."""
    return np.stack([-np.sin(ROTOR_AZIMUTH_RAD), np.cos(ROTOR_AZIMUTH_RAD), np.zeros(4)], axis=1)


VERTICAL_DIRECTION = np.array([0.0, 0.0, -1.0])  # positive N_v lifts: up is -z in FRD


def allocation_matrix(af: Airframe) -> np.ndarray:
    """The constant 6x8 matrix A of eq. (32)-(33): [F_frd; M_frd] = A [N_l1, N_v1, ..., N_l4, N_v4]."""
    lat = _columns(af, lateral_directions())
    ver = _columns(af, np.tile(VERTICAL_DIRECTION, (4, 1)))
    A = np.empty((6, 8))
    A[:, 0::2], A[:, 1::2] = lat, ver
    return A


def exact_effectiveness(af: Airframe, tilt_rad) -> np.ndarray:
    """A(alpha) of eqs. (13)-(14), (6, 4): [F_frd; M_frd] = A(alpha) n^2, from the rotor frames directly."""
    tilt = np.asarray(tilt_rad, dtype=float)
    c, s = np.cos(ROTOR_AZIMUTH_RAD), np.sin(ROTOR_AZIMUTH_RAD)
    axes = np.empty((4, 3))
    for k in range(4):
        Rz = np.array([[c[k], -s[k], 0.0], [s[k], c[k], 0.0], [0.0, 0.0, 1.0]])
        ca, sa = np.cos(tilt[k]), np.sin(tilt[k])
        Rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
        axes[k] = Rz @ Rx @ np.array([0.0, 0.0, -1.0])  # eq. (1) and the rotor-frame thrust [0, 0, -k_f n^2]
    return af.kf_n_s2 * _columns(af, axes)


def rotor_forces(af: Airframe, motor_rad_s, tilt_rad) -> np.ndarray:
    """N = [N_l1, N_v1, ...] (eqs. 30-31) from motor speeds and tilts."""
    f = af.kf_n_s2 * np.asarray(motor_rad_s, dtype=float) ** 2
    N = np.empty(8)
    N[0::2], N[1::2] = f * np.sin(tilt_rad), f * np.cos(tilt_rad)
    return N
