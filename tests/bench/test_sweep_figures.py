"""The bench's sweep section on an install without the cluster extra (a plain ``pip install .``): it leaves
the dask rows out, says so in one line and finishes. dask is made unimportable in a fresh interpreter
(``sys.modules[name] = None``, which is what Python does for a module that is not there: ImportError)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bench import sweep_figures

HIDE_DASK = "import sys\nfor m in ('dask', 'distributed'): sys.modules[m] = None\n"
TIMEOUT_S = 120.0
CLUSTER_KEYS = ("sweep_cluster_speedup_n4096", "sweep_cluster_task_overhead_ms", "sweep_large_s_n100000")


def _without_dask(code: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", HIDE_DASK + code], cwd=cwd, capture_output=True, text=True,
                          timeout=TIMEOUT_S)


def test_the_test_environment_has_dask_so_that_hiding_it_means_something():
    assert sweep_figures.cluster_installed()


@pytest.mark.slow(10)   # seconds on an idle machine: make test-slow
def test_the_sweep_section_without_dask_leaves_the_cluster_rows_out_and_says_so(tmp_path):
    out = tmp_path / "bench.json"
    skip = [a for s in ("core", "runner", "sitl", "swarm") for a in ("--skip", s)]
    res = _without_dask(f"from bench.run import main\nsys.exit(main({['--quick', '--out', str(out), *skip]!r}))",
                        tmp_path)
    assert res.returncode == 0, res.stderr
    lines = [line for line in res.stderr.splitlines() if "no cluster rows" in line]
    assert lines == ["bench: sweep: no cluster rows: dask and distributed are not installed "
                     "(pip install 'tiltsitl[cluster]' (from a checkout: pip install '.[cluster]'))"]
    keys = set(json.loads(out.read_text())["measurements"])
    assert {"sweep_e2e_over_core_n64", "sweep_bytes_in_flight_n64"} <= keys   # the local rows are there
    assert not keys & set(CLUSTER_KEYS)


def test_the_full_sections_cluster_part_without_dask_starts_nothing_and_returns_no_rows(tmp_path):
    """The path that crashed: the full (not --quick) section asked ``tiltsitl sweep --cluster local:1``."""
    res = _without_dask("from bench import sweep_figures\nprint(len(sweep_figures.cluster_figures(quick=False)))",
                        tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "0" and "no cluster rows" in res.stderr
