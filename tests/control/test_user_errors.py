"""A user controller that cannot fly is refused before anything flies, with what is wrong and where (exit 2),
through the real command line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tiltsitl.base.exitcodes import EXIT_USAGE

TEMPLATE = Path(__file__).resolve().parents[2] / "examples" / "controllers" / "template.py"
HEAD = "from tiltsitl.control.user import Controller, Parameter\n\n"
GOOD = "def control(t, state, reference, dt, airframe, params, memory, wrench):\n    {body}\n\n\n"
TAIL = "CONTROLLER = Controller('bad', control)\n"
MISSION = """name = "hover"
duration_s = 0.1
[trajectory]
kind = "hold"
position_ned_m = [0, 0, -1]
"""

# case: (the controller file, or None for none; the mission's [params]; what the error says)
CASES = {
    "missing file": (None, "", "no such file: "),
    "import error": (HEAD + "import no_such_module_here\n" + GOOD.format(body="pass") + TAIL, "",
                     "import failed: ModuleNotFoundError: No module named 'no_such_module_here' ("),
    "numba compile error": (HEAD + GOOD.format(body="wrench[0] = 'a string' + 1.0\n    wrench[1] = 0.0") + TAIL, "",
                            "numba cannot compile control function control ("),
    "writes past the wrench": (HEAD + GOOD.format(body="for i in range(7):\n        wrench[i] = 1.0") + TAIL, "",
                               "the probe call from hover failed: IndexError"),
    "leaves the moment unwritten": (HEAD + GOOD.format(body="for i in range(3):\n        wrench[i] = 1.0") + TAIL,
                                    "", "control must write all 6 entries of wrench"),
    "undeclared parameter": (TEMPLATE.read_text(), "[params]\nTPL_KQ = 2\n", "TPL_KQ: unknown parameter"),
}


@pytest.mark.slow(12)   # seconds on an idle machine: make test-slow
@pytest.mark.parametrize("case", list(CASES))
def test_a_controller_that_cannot_fly_is_refused_before_the_run_with_its_reason(tmp_path, case):
    source, params, expected = CASES[case]
    path, mission = tmp_path / "law.py", tmp_path / "hover.toml"
    if source is not None:
        path.write_text(source)
    mission.write_text(MISSION + params)
    r = subprocess.run([sys.executable, "-m", "tiltsitl.cli", "simulate", str(mission), "--out", str(tmp_path / "out"),
                        "--no-plots", "--controller", str(path)], capture_output=True, text=True, timeout=120,
                       cwd=tmp_path)   # (numba names files relative to here: the error must still say which)
    assert r.returncode == EXIT_USAGE, r.stderr
    assert expected in r.stderr, r.stderr
    assert "simulating" not in r.stderr and not (tmp_path / "out").exists()   # nothing flew
    if case in ("import error", "numba compile error"):
        assert f"{path}, line " in r.stderr   # where: the file and its line


def test_a_sweep_says_it_needs_a_compiled_controller(tmp_path):
    r = subprocess.run([sys.executable, "-m", "tiltsitl.cli", "sweep", "case_c", "--vary", "TPL_KP=2:8:2", "--out",
                        str(tmp_path / "s"), "--controller", str(TEMPLATE), "--python"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == EXIT_USAGE
    assert "a sweep needs a compiled controller: drop --python" in r.stderr, r.stderr
