"""The rotor numbering of eqs. (1)-(2) against the printed matrices (13)-(14), (33) (docs/paper-corrections.md).

The paper places rotor i at azimuth pi/2 i + pi/4 with i = 1..4, but its matrices number the rotors from
the one at 45 degrees (front right). The project follows the matrices: rotor k sits at 45 + 90 (k - 1)
degrees. Here the wrench map is derived from eqs. (1), (2), (6), (10), (11) alone, with plain numpy
rotations, for both numberings, and checked against eq. (33) as printed (one entry corrected).
"""

import math

import numpy as np
from test_effectiveness import A33, AF, CD, S2, L  # eq. (33) written out by hand, beside this file

from tiltsitl.allocation import effectiveness

SPIN = (-1.0, 1.0, -1.0, 1.0)   # sign of each rotor's drag moment along its thrust, as the printed columns imply


def rz(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrench_map(azimuths):
    """6x8 map of N = [N_l1, N_v1, ...] to [F; M] (FRD) for rotors at ``azimuths``, from eqs. (1), (2), (10),
    (11): hub Rz(theta) [l, 0, 0]; thrust up the tilted axis, so N_v along -z and N_l along Rz(theta) y."""
    A = np.zeros((6, 8))
    for k, (theta, spin) in enumerate(zip(azimuths, SPIN)):
        hub = rz(theta) @ np.array([L, 0.0, 0.0])
        for j, direction in enumerate((rz(theta) @ np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0]))):
            A[:3, 2 * k + j] = direction
            A[3:, 2 * k + j] = np.cross(hub, direction) + spin * CD * direction
    return A


OURS = [math.pi / 2 * (k - 1) + math.pi / 4 for k in range(1, 5)]
PRINTED = [math.pi / 2 * i + math.pi / 4 for i in range(1, 5)]


def test_rotor_k_sits_front_right_back_right_back_left_front_left():
    """Rotor k = 1..4 at 45, 135, 225, 315 degrees in FRD (x forward, y right), written out by hand."""
    a = L * S2
    np.testing.assert_allclose(AF.rotor_positions_frd_m(), [[a, a, 0], [-a, a, 0], [-a, -a, 0], [a, -a, 0]],
                               atol=1e-15)


def test_only_the_matrices_numbering_gives_the_printed_eq33():
    np.testing.assert_allclose(wrench_map(OURS), A33, atol=1e-15)
    np.testing.assert_allclose(effectiveness.allocation_matrix(AF), A33, atol=1e-15)
    assert np.abs(wrench_map(PRINTED) - A33).max() > 0.1


def test_the_printed_numbering_turns_a_roll_command_into_pitch():
    """Allocating with eq. (33) on rotors numbered as eq. (1) prints them: every rotor gets its neighbour's
    command, so the wrench comes out turned by 90 degrees about z (roll -> pitch, north -> east)."""
    out = wrench_map(PRINTED) @ np.linalg.pinv(A33)
    roll, pitch = np.eye(6)[3], np.eye(6)[4]
    np.testing.assert_allclose(out @ roll, pitch, atol=1e-12)
    np.testing.assert_allclose(wrench_map(OURS) @ np.linalg.pinv(A33) @ roll, roll, atol=1e-12)
