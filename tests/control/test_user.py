"""User controllers (control/user.py): the contract against closed forms, one kernel for all of them, the
Python path against the compiled one, a NaN that stops one vehicle of a batch, and the built-in controllers
through the same contract (control/eso_pd.py, control/pid.py)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are
from scipy.spatial.transform import Rotation

from tiltsitl import core, runner
from tiltsitl.base import airframe as airframes
from tiltsitl.base.layout import CTRL, OUT, STATE, hold_setpoint
from tiltsitl.base.params import BY_NAME, ROW, ParamError
from tiltsitl.control import cascade, eso_pd, pid, user
from tiltsitl.reference import mission

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "controllers"
AF = airframes.load()
# a state away from the reference in every coordinate: position, velocity, attitude, body rate
P0, V0, W0 = (0.3, -0.2, -1.4), (0.5, 0.1, -0.3), (0.4, -0.7, 0.9)
Q0 = Rotation.from_euler("ZYX", [20.0, -10.0, 15.0], degrees=True)
REF_POS = (0.0, 0.0, -1.0)


def scalar_first(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def fleet_at_offset(controller, params=None, n=1) -> core.Fleet:
    fleet = core.Fleet.create(AF, params or {}, n=n, pos_ned_m=P0, quat=tuple(scalar_first(Q0)), controller=controller)
    fleet.x[:, STATE["vel_ned_m_s"]] = V0
    fleet.x[:, STATE["omega_frd_rad_s"]] = W0
    return fleet


def test_a_pd_written_from_the_template_asks_for_the_closed_form_pd_wrench():
    c = user.load(EXAMPLES / "template.py")
    fleet = fleet_at_offset(c, {"TPL_KP": 5.0, "TPL_KD": 3.0, "TPL_KR": 80.0, "TPL_KW": 15.0})
    fleet.advance(0.001, hold_setpoint(REF_POS))
    out = fleet.out[0]
    m, g, J = AF.mass_kg, AF.gravity_m_s2, np.array(AF.inertia_kg_m2)
    F = m * (5.0 * (np.array(REF_POS) - P0) + 3.0 * (0.0 - np.array(V0))) - m * g * np.array([0.0, 0.0, 1.0])
    q_e = Q0.as_quat()   # the reference is level: q_e = q_ref^-1 o q = q (x, y, z, w)
    sgn = 1.0 if q_e[3] >= 0 else -1.0
    w = np.array(W0)
    M = J * (-80.0 * 2.0 * sgn * q_e[:3] - 15.0 * w) + np.cross(w, J * w)
    assert np.allclose(out[OUT["cmd_force_ned_n"]], F, rtol=1e-12, atol=1e-12)
    assert np.allclose(out[OUT["cmd_moment_frd_nm"]], M, rtol=1e-12, atol=1e-12)


def test_the_parameters_a_file_declares_live_in_the_row_and_refuse_bad_values():
    c = user.load(EXAMPLES / "template.py")
    row = core.parameter_row(AF, {"TPL_KD": 2.5}, c)
    assert row[ROW.ctl_param + 0] == 9.0 and row[ROW.ctl_param + 1] == 2.5   # TPL_KP's default, TPL_KD given
    assert BY_NAME["TPL_KD"].unit == "1/s" and BY_NAME["TPL_KD"].slot == 1
    with pytest.raises(ParamError, match="TPL_KD: -1 is out of range"):
        core.parameter_row(AF, {"TPL_KD": -1.0}, c)
    se3 = user.load(EXAMPLES / "se3.py")
    with pytest.raises(ParamError, match="another user controller"):
        core.parameter_row(AF, {"TPL_KD": 1.0}, se3)


def test_every_user_controller_runs_in_one_compiled_kernel():
    for name in ("template", "se3", "lqr"):
        fleet = fleet_at_offset(user.load(EXAMPLES / f"{name}.py"))
        fleet.advance(0.01, hold_setpoint(REF_POS))
        assert np.all(np.isfinite(fleet.x))
    kernels = [s for s in core._advance_serial.signatures if "FunctionType" in str(s[-1])]
    assert len(kernels) == 1   # compiled once for the function type, not once per controller


def lqi_gains_by_riccati(q, r):
    """The LQR gains of the triple integrator (int e, e, e_dot) from scipy's Riccati solver."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    P = solve_continuous_are(A, B, np.diag(q), np.array([[r]]))
    return (B.T @ P / r).ravel()


@pytest.mark.parametrize("q, r", [((8.0, 40.0, 10.0), 1.0), ((2000.0, 1e4, 200.0), 1.0), ((1.0, 0.0, 0.0), 4.0)])
def test_the_lqr_example_gains_are_the_riccati_solution(q, r):
    module = user._import(str(EXAMPLES / "lqr.py"), None, "lqr.py")
    assert np.allclose(module.lqi_gains(*q, r), lqi_gains_by_riccati(q, r), rtol=1e-9)


def test_the_python_path_flies_the_compiled_path_digits(tmp_path):
    """The template's PD as plain Python (--python) against the compiled template: the same flight."""
    m = mission.load(mission.resolve("case_c"), controllers=user.load)
    run = m.runs[0]
    compiled = m.flown_by(user.load(EXAMPLES / "template.py").spec).runs[0]
    python = m.flown_by(user.load(EXAMPLES / "pd_python.py", compiled=False).spec).runs[0]
    a, _, _ = runner.simulate_run(compiled, m.airframe, steps=500)
    b, _, fleet = runner.simulate_python(python, m.airframe, steps=500)
    assert run.controller is None and a.shape == b.shape
    assert np.nanmax(np.abs(a[:, OUT["pos_ned_m"]] - b[:, OUT["pos_ned_m"]])) < 1e-9
    assert np.nanmax(np.abs(a[:, OUT["cmd_force_ned_n"]] - b[:, OUT["cmd_force_ned_n"]])) < 1e-6


NAN_AFTER = '''
from tiltsitl.control.user import Controller, Parameter


def control(t, state, reference, dt, airframe, params, memory, wrench):
    for i in range(6):
        wrench[i] = 0.0
    wrench[2] = -airframe[0] * airframe[7] - 2.0 * airframe[0] * (reference[2] - state[2]) * -1.0
    if t >= params[0]:
        wrench[1] = wrench[1] / 0.0 * 0.0   # NaN from this time on


CONTROLLER = Controller("nan after", control, params=(Parameter("NAN_AT", 1e6, 0.0, 1e6, "s", "when"),))
'''


def test_a_nan_stops_that_vehicles_motors_and_the_others_fly_on(tmp_path):
    path = tmp_path / "nan_after.py"
    path.write_text(NAN_AFTER)
    c = user.load(path)
    fleet = core.Fleet.create(AF, [{"NAN_AT": 0.05}, {}], pos_ned_m=(0.0, 0.0, -5.0), controller=c)
    fleet.advance(0.3, hold_setpoint((0.0, 0.0, -5.0)))
    assert list(fleet.faulted()) == [True, False]
    assert fleet.c[0, CTRL.ctl_fault_s] == pytest.approx(0.05, abs=1.5e-3)
    assert np.all(fleet.x[0, STATE["motor_rad_s"]] == 0.0)          # motors stopped: it falls
    assert fleet.x[0, STATE.vel_ned_m_s + 2] > 0.2 * AF.gravity_m_s2
    assert abs(fleet.x[1, STATE.pos_ned_m + 2] + 5.0) < 0.05          # the other holds its height


def test_the_built_in_eso_pd_through_the_contract_is_the_closed_form_law():
    """eso_pd.wrench: F_d = m (F0 - g e3 - z_f2), F0 = (K_p e + K_d v_d_dot) / (1 + K_d) (eqs. 16-17, 21);
    pid.wrench: m (F0 + k_i i_v - g e3) and the integral advanced by dt e."""
    row = core.parameter_row(AF, {})
    gains, model = cascade.gains(row), core._model(row)
    s = core._setpoint(hold_setpoint(REF_POS)[None], 0.0, 0.0, 1.0)
    q = tuple(scalar_first(Q0))
    body = (P0, V0, q, W0)
    z = ((0.1, 0.2, 0.3), (0.4, -0.5, 0.6), (0.0, 0.0, 0.0), (0.7, 0.8, -0.9), (0.01, 0.02, 0.03), (0.0, 0.0, 0.0))
    F_d, M_d, mem, ref = eso_pd.wrench(gains, model, s, body, z, True)
    K, kp, kd = 2.0, 8.0, 0.8   # the defaults (POS_K, VEL_KP, VEL_KD)
    v_d = K * (np.array(REF_POS) - P0)
    v_d_dot = K * (0.0 - np.array(V0))
    F0 = (kp * (v_d - V0) + kd * v_d_dot) / (1.0 + kd)
    m, g = AF.mass_kg, AF.gravity_m_s2
    assert np.allclose(F_d, m * (F0 - np.array([0, 0, g]) - np.array(z[1])), rtol=1e-14)
    assert mem == z
    F_p, _, mem_p, _ = pid.wrench(gains, model, s, body, z, True)
    assert np.allclose(F_p, m * (F0 + 2.0 * np.array(z[4]) - np.array([0, 0, g])), rtol=1e-14)
    assert np.allclose(mem_p[4], np.array(z[4]) + 0.001 * (v_d - V0), rtol=1e-14)
    F_off, M_off, _, _ = eso_pd.wrench(gains, model, s, body, z, False)
    assert F_off == (0.0, 0.0, 0.0) and M_off == (0.0, 0.0, 0.0)
    assert math.isfinite(M_d[0])


def test_a_controller_file_moved_with_its_cache_loads_from_that_cache_in_a_new_process(tmp_path):
    """numba keeps the compiled controller in __pycache__ beside the file, naming its module: a name from
    the file's bytes, not its path, so a folder moved or copied whole (its cache inside) loads its compiled
    functions from that cache (a name from the path missed it: every function compiled again)."""
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir()
    (first / "template.py").write_text((EXAMPLES / "template.py").read_text())
    code = ("import sys\nfrom tiltsitl import core\nfrom tiltsitl.base import airframe\n"
            "from tiltsitl.base.layout import hold_setpoint\nfrom tiltsitl.control import user\n"
            "c = user.load(sys.argv[1])\n"
            "fleet = core.Fleet.create(airframe.load(), {}, controller=c)\n"
            "fleet.advance(0.01, hold_setpoint((0.0, 0.0, -1.0)))\n"
            "print('cache hits', min(f.cache_hits for f in c.functions))")
    hits = []
    for folder in (first, second):
        if folder is second:
            first.rename(second)
        done = subprocess.run([sys.executable, "-c", code, str(folder / "template.py")], capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        hits.append(int(done.stdout.split("cache hits")[-1]))
    assert hits == [0, 1]   # compiled where it was written, then found in the cache it moved with
