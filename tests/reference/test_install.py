"""A plain (non-editable) ``pip install .`` into a fresh venv, used from an empty folder outside the checkout:
the paper's missions come with the package, and ``tiltsitl simulate case_c`` and the demo find them by name.

One venv for the module, built the way a user's is but without copying numpy, scipy, numba, matplotlib and
pymavlink again (that took about a minute of unpacking): the venv sees a folder of links to exactly the
distributions the package declares and what they in turn require (``declared_dependencies``, read from the
installed metadata), nothing else of the test environment, so an import the package does not declare still
fails here, and pip resolves the declared requirements against them with nothing to download (``--no-index``:
a requirement they do not satisfy fails the install). The package itself is built from a copy of the checkout
by pip in its usual isolated build (setuptools from pip's local indexes), so the build writes nothing into the
checkout, and installed plain, not editable. The demo runs its first stage (``--headless-only``) on one
mission: the whole demo flies every paper mission over UDP for minutes; its flights are the fly tests'
business, and what the install changes is only where the missions are found (every default name is resolved
here as well).
"""

from __future__ import annotations

import importlib.metadata as metadata
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from tiltsitl import runner
from tiltsitl.base.exitcodes import EXIT_USAGE
from tiltsitl.reference import mission

pytestmark = pytest.mark.slow(90)  # about 90 s on an idle machine: started early in a parallel run

ROOT = Path(__file__).resolve().parents[2]
NOT_SOURCE = shutil.ignore_patterns(".git", ".venv", "out", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                                    "*.tlog", "bench.json")
INSTALL_TIMEOUT_S = 1200.0   # about a minute from the local indexes; far longer on a loaded machine
RUN_TIMEOUT_S = 900.0        # the first run compiles the numba core of the fresh install


class Installed:
    def __init__(self, venv: Path, empty: Path):
        self.bin, self.empty = venv / "bin", empty

    def run(self, *argv: str, expect: int = 0) -> subprocess.CompletedProcess:
        """``argv`` with the venv's programs, in the empty folder; fails the test with its output unless it
        exits with ``expect``."""
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
        cmd = [str(self.bin / argv[0]), *argv[1:]]
        p = subprocess.run(cmd, cwd=self.empty, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
        assert p.returncode == expect, f"{' '.join(argv)} -> {p.returncode}\n{p.stdout}\n{p.stderr}"
        return p

    def python(self, code: str) -> str:
        return self.run("python", "-c", code).stdout


def declared_dependencies(project: str = "tiltsitl") -> list[metadata.Distribution]:
    """The installed distributions ``project`` requires (no extras), and theirs, to the end of the chain."""
    seen: dict[str, metadata.Distribution] = {}
    todo = [project]
    while todo:
        dist = metadata.distribution(todo.pop())
        for line in dist.requires or []:
            req = Requirement(line)
            if req.marker is not None and not req.marker.evaluate({"extra": ""}):
                continue   # an extra's requirement, or one for another Python
            key = req.name.lower().replace("_", "-")
            if key not in seen:
                seen[key] = metadata.distribution(req.name)
                todo.append(req.name)
    return list(seen.values())


def link_site(dists: list[metadata.Distribution], site: Path) -> None:
    """A folder holding links to every top-level file of ``dists`` (packages, modules, bundled libraries, the
    dist-info pip and importlib read): an importable site of those distributions only."""
    site.mkdir()
    for dist in dists:
        # not bin/ scripts (outside the site), nor the site's shared __pycache__ (the fresh venv writes its own)
        top = {Path(f).parts[0] for f in dist.files or [] if not str(f).startswith("..")} - {"__pycache__"}
        for name in top:
            target = Path(dist.locate_file(name))
            if target.exists() and not (site / name).exists():
                (site / name).symlink_to(target)


def pip_run(cmd: list[str]) -> None:
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S)
    assert p.returncode == 0, f"{' '.join(cmd)} -> {p.returncode}\n{p.stdout}\n{p.stderr}"


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    base = tmp_path_factory.mktemp("install")
    src = base / "src"
    shutil.copytree(ROOT, src, symlinks=True, ignore=NOT_SOURCE)
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=INSTALL_TIMEOUT_S)
    link_site(declared_dependencies(), base / "deps")
    (site,) = venv.glob("lib/python*/site-packages")
    (site / "declared-dependencies.pth").write_text(f"{base / 'deps'}\n")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    wheels = base / "wheels"
    pip_run([*pip, "wheel", "--quiet", "--no-deps", "--wheel-dir", str(wheels), str(src)])   # isolated build
    # the test venv's pip, installing into the fresh venv's interpreter (its own sys.path: the links above)
    (wheel,) = wheels.glob("tiltsitl-*.whl")
    pip_run([*pip, "--python", str(venv / "bin" / "python"), "install", "--quiet", "--no-index", str(wheel)])
    shutil.rmtree(src)  # nothing of the source tree is left to be found by accident
    empty = base / "empty"
    empty.mkdir()
    return Installed(venv, empty)


def test_the_package_is_installed_not_linked_and_holds_the_missions(installed):
    code = ("import json, tiltsitl, gcs; from tiltsitl.reference import mission; "
            "print(json.dumps([tiltsitl.__file__, gcs.__file__, {k: str(v) for k, v in mission.shipped().items()}]))")
    tiltsitl_file, gcs_file, shipped = json.loads(installed.python(code))
    site = Path(tiltsitl_file).parents[1]
    assert site.name == "site-packages" and Path(gcs_file).parents[1] == site
    assert sorted(shipped) == sorted(p.stem for p in (ROOT / "mission").glob("*.toml"))
    for name, path in shipped.items():
        path = Path(path)
        assert path.parent == site / "tiltsitl" / "missions" and not path.is_symlink()
        assert path.read_bytes() == (ROOT / "mission" / f"{name}.toml").read_bytes()
    assert (site / "tiltsitl" / "missions" / "README.md").is_file()
    # the venv holds the declared dependencies only: the test environment's own packages are not there
    p = installed.run("python", "-c", "import pytest", expect=1)
    assert "No module named 'pytest'" in p.stderr


@pytest.mark.timeout(RUN_TIMEOUT_S + 120)   # the fresh install's cold compile, beyond the suite's 300 s
def test_simulate_case_c_by_name_from_an_empty_folder(installed, tmp_path):
    out = installed.empty / "X"
    p = installed.run("tiltsitl", "simulate", "case_c", "--out", "X")
    assert "results in X/" in p.stdout
    # the first run of an install says that it compiles the core, once, and then a rate that means something
    assert p.stderr.count(runner.COMPILE_NOTE + " done in ") == 1, p.stderr
    assert re.search(r"eso: simulating 20 s \.\.\. [\d,.]+x real time", p.stderr) and " 0x real time" not in p.stderr, p.stderr
    # the same numbers as the checkout's own run of mission/case_c.toml: the same file, the same code
    here = {r.name: r.metrics for r in runner.execute(mission.load(ROOT / "mission" / "case_c.toml"), tmp_path,
                                                      plots=False, progress=None)}
    for run in ("eso", "pid"):
        assert (out / run / "flight.tlog").stat().st_size > 0 and list((out / run).glob("*.png"))
        metrics = json.loads((out / run / "metrics.json").read_text())
        for key in ("position_rms_m", "attitude_max_deg", "motor_speed_max_rad_s"):
            assert metrics[key] == pytest.approx(here[run][key], rel=1e-9, abs=1e-12), (run, key)
    assert list(out.glob("overlay_*.png"))


def test_a_misspelt_name_fails_with_the_shipped_names(installed):
    p = installed.run("tiltsitl", "simulate", "case_cc", "--out", "X", expect=EXIT_USAGE)
    assert "case_cc: no such mission file, nor a shipped mission; did you mean case_c" in p.stderr
    shipped = sorted(f.stem for f in (ROOT / "mission").glob("*.toml"))   # what the checkout ships
    assert f"shipped missions: {', '.join(shipped)})" in p.stderr


def test_the_demo_finds_its_missions_by_name_from_an_empty_folder(installed):
    code = ("from gcs import demo; from tiltsitl.reference import mission; "
            "print(*(mission.load(mission.resolve(n)).name for n in demo.PAPER_MISSIONS))")
    assert installed.python(code).split() == ["gain_k", "gain_kp", "gain_kd", "case_a", "case_b", "case_c", "case_d"]
    p = installed.run("python", "-m", "gcs.demo", "--headless-only", "--mission", "case_d", "--out", "D")
    report = installed.empty / "D" / "report.html"
    assert f"report: {Path('D') / 'report.html'}" in p.stdout and report.is_file()
    for run in ("j050", "j100", "j150"):
        assert json.loads((installed.empty / "D" / "headless" / "case_d" / run / "metrics.json").read_text())
        assert f"case_d/{run} headless" in p.stdout
    assert not (installed.empty / "D" / "flown").exists() and not (installed.empty / "D" / "sitl.log").exists()
