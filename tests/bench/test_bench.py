"""The benchmark runs (quick mode) and writes a well-formed bench.json; no timing is asserted."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXPECTED_KEYS = {
    "single_steps_per_s", "single_realtime_factor", "batch_steps_per_s_n1", "batch_steps_per_s_n64",
    "batch_steps_per_s_n64_nodist",
    "bytes_per_vehicle", "bytes_per_vehicle_with_out", "start_warm_total_s", "start_warm_compile_s",
    "runner_rtf_no_log", "runner_rtf_with_tlog", "runner_rtf_execute",
    "serve_max_speed", "serve_setpoints_per_s", "serve_latency_median_periods", "serve_latency_p95_periods",
    "serve_latency_max_periods", "serve_cores_x1", "serve_cpu_per_sim_s",
    "swarm_1_speed", "swarm_1_cores", "swarm_1_telemetry_hz",
}
FIELDS = {"key", "label", "value", "unit", "samples", "target", "direction", "note", "best", "ratio", "met"}


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> tuple[dict, str]:
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    res = subprocess.run([sys.executable, str(ROOT / "bench" / "run.py"), "--quick", "--out", str(out)],
                         cwd=tmp_path_factory.getbasetemp(), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(out.read_text()), res.stdout


def test_bench_json_holds_every_figure_with_its_target(bench):
    doc, _ = bench
    assert doc["quick"] is True
    assert doc["machine"]["cpus"] >= 1
    m = doc["measurements"]
    assert EXPECTED_KEYS <= set(m)
    for key, fig in m.items():
        assert set(fig) == FIELDS and fig["key"] == key
        assert fig["direction"] in ("at_least", "at_most")
        if fig["value"] is not None:
            assert isinstance(fig["value"], (int, float)) and math.isfinite(fig["value"]), key
        if fig["target"] is not None and fig["value"] is not None:
            assert fig["ratio"] == pytest.approx(fig["value"] / fig["target"])
            assert fig["met"] == (fig["ratio"] >= 1 if fig["direction"] == "at_least" else fig["ratio"] <= 1)


def test_memory_per_vehicle_is_the_layouts(bench):
    """An independent count: the bytes of one vehicle's rows in a real fleet (state, controller, parameters)."""
    from tiltsitl import core
    from tiltsitl.base import airframe

    f = core.Fleet.create(airframe.load(), {}, n=3)
    m = bench[0]["measurements"]
    assert m["bytes_per_vehicle"]["value"] == (f.x.nbytes + f.c.nbytes + f.row.nbytes) // 3
    assert m["bytes_per_vehicle_with_out"]["value"] == (f.x.nbytes + f.c.nbytes + f.row.nbytes + f.out.nbytes) // 3


def test_the_table_names_every_figure_and_its_ratio(bench):
    doc, stdout = bench
    for fig in doc["measurements"].values():
        assert fig["label"] in stdout
    assert "ratio" in stdout.splitlines()[0]
