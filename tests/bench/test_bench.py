"""``python -m bench --quick`` runs from any folder and writes a well-formed bench.json, and every figure in
it agrees with an independent count: the vehicle-steps the core itself ran and the wall time the whole bench
took, measured from outside; the serve ladders with their own trials and the server's own summaries. No
speed is asserted (speed is what ``make bench`` measures); a figure that is wrong, not slow, fails."""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.slow(60)  # about 60 s on an idle machine: started early in a parallel run

EXPECTED_KEYS = {
    "single_steps_per_s", "single_realtime_factor", "batch_steps_per_s_n1", "batch_steps_per_s_n64",
    "batch_steps_per_s_n64_nodist",
    "alloc_ns_linear", "alloc_ns_constrained_fit", "alloc_ns_constrained_sat", "alloc_ns_constrained_worst",
    "single_steps_per_s_alloc1",
    "bytes_per_vehicle", "bytes_per_vehicle_with_out", "start_warm_total_s", "start_warm_compile_s",
    "runner_rtf_no_log", "runner_rtf_with_tlog", "runner_rtf_execute",
    "serve_max_speed", "serve_setpoints_per_s", "serve_latency_median_periods", "serve_latency_p95_periods",
    "serve_latency_max_periods", "serve_latency_lost", "serve_cores_x1", "serve_cpu_per_sim_s",
    "sweep_core_steps_per_s_n64", "sweep_e2e_steps_per_s_n64", "sweep_e2e_over_core_n64", "sweep_rss_mb_n64",
    "sweep_bytes_in_flight_n64", "sweep_cores_n64",
    "swarm_1_speed", "swarm_1_cores", "swarm_1_telemetry_hz", "swarm_1_lost",
    "swarm_4_speed", "swarm_4_cores", "swarm_4_telemetry_hz", "swarm_4_lost",   # quick: 2 processes of 2
    *(f"swarm_4_flying_{asks}_{figure}" for asks in ("per_vehicle", "broadcast")   # half of them on a mission
      for figure in ("speed", "cores", "telemetry_hz", "lost")),
    "swarm_2_latency_max_periods", "swarm_2_latency_lost",                      # quick: 3 setpoints, a swarm of 2
}
FIELDS = {"key", "label", "value", "unit", "samples", "target", "direction", "note", "trials", "best", "ratio", "met"}
CONTROL_HZ = 1000.0
STEPS_PER_S_SANE = (1e3, 1e9)     # vehicle-steps per second: any machine that runs the bench at all, any machine there is
BENCH_TIMEOUT_S = 240.0


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> tuple[dict, str, float]:
    """(bench.json, its table, the wall seconds the whole run took, timed from outside)."""
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "bench", "--quick", "--out", str(out)],
                         cwd=tmp_path_factory.getbasetemp(), capture_output=True, text=True, timeout=BENCH_TIMEOUT_S)
    wall_s = time.monotonic() - t0
    assert res.returncode == 0, res.stderr
    return json.loads(out.read_text()), res.stdout, wall_s


def test_bench_json_holds_every_figure_with_its_target(bench):
    doc, _, _ = bench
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
            if fig["ratio"] is not None:
                assert fig["ratio"] == pytest.approx(fig["value"] / fig["target"])
            assert fig["met"] == (fig["value"] >= fig["target"] if fig["direction"] == "at_least"
                                  else fig["value"] <= fig["target"])


@pytest.mark.parametrize("key", ["single_steps_per_s", "batch_steps_per_s_n1", "batch_steps_per_s_n64",
                                 "batch_steps_per_s_n64_nodist"])
def test_steps_per_second_are_the_cores_own_steps_over_wall_time_that_fits_in_the_run(bench, key):
    doc, _, outside_wall_s = bench
    fig = doc["measurements"][key]
    trials = fig["trials"]
    assert len(trials) == len(fig["samples"]) >= 1
    sim_s = float(fig["note"].split(" s simulated")[0])
    for t, sample in zip(trials, fig["samples"]):
        # the steps the core ran, from the step times it wrote, are those the workload asked for
        assert t["steps"] == round(t["vehicles"] * sim_s * CONTROL_HZ)
        assert sample == pytest.approx(t["steps"] / t["wall_s"], rel=1e-12)
    assert fig["value"] == pytest.approx(statistics.median(fig["samples"]), rel=1e-12)
    # the timed calls happened inside the run: their wall time cannot exceed what the run took, seen from outside
    assert sum(t["wall_s"] for t in trials) < outside_wall_s
    assert STEPS_PER_S_SANE[0] < fig["value"] < STEPS_PER_S_SANE[1]
    if key == "single_steps_per_s":
        rtf = doc["measurements"]["single_realtime_factor"]
        assert rtf["value"] == pytest.approx(fig["value"] / CONTROL_HZ, rel=1e-12)


@pytest.mark.parametrize("key", ["runner_rtf_no_log", "runner_rtf_with_tlog", "runner_rtf_execute"])
def test_runner_factors_are_simulated_over_wall_seconds(bench, key):
    doc, _, outside_wall_s = bench
    fig = doc["measurements"][key]
    for t, sample in zip(fig["trials"], fig["samples"], strict=True):
        assert sample == pytest.approx(t["sim_s"] / t["wall_s"], rel=1e-12)
        # the core's log covers the simulated time (50 Hz rows, the last one 20 ms before the end)
        assert t["rows"] == round(t["sim_s"] * 50) and t["logged_s"] == pytest.approx(t["sim_s"] - 0.02, abs=1e-9)
        assert t["wall_s"] < outside_wall_s
    assert fig["value"] == pytest.approx(statistics.median(fig["samples"]), rel=1e-12) and fig["value"] > 0


def test_the_serve_ladders_report_the_highest_rung_their_trials_passed(bench):
    m = bench[0]["measurements"]
    speed = m["serve_max_speed"]
    trials = speed["trials"]
    assert trials and trials[0]["speed"] == 1
    passed = [t["speed"] for t in trials if t["sustained"]]
    assert speed["value"] == (max(passed) if passed and trials[0]["sustained"] else 0)
    for t in trials:
        assert t["sustained"] == (t["achieved"] >= 0.95 * t["speed"] and t["telemetry_hz"] >= 0.95 * 50)
        s = t["server"]   # the server's own clock, against its own wall clock: never ahead of what it was asked
        assert s["asked_speed"] == t["speed"] and 0 < s["achieved_speed"] <= 1.01 * t["speed"]
        assert 0 < t["achieved"] <= 1.25 * t["speed"]   # the client's measure: late arrivals only, over 0.5 s
    rate = m["serve_setpoints_per_s"]
    absorbed = [t["offered_hz"] for t in rate["trials"] if t["absorbed"]]
    assert rate["value"] == (max(absorbed) if absorbed and rate["trials"][0]["absorbed"] else 0)
    for t in rate["trials"]:
        assert t["loss"] == pytest.approx(1 - t["received"] / t["sent"])
        assert 0 < t["received"] <= t["sent"] + 10      # the server counted what came (a few commands besides)


def test_lost_setpoints_are_failures_of_the_latency_figures(bench):
    m = bench[0]["measurements"]
    (trial,) = m["serve_latency_lost"]["trials"]
    assert trial["echoed"] + trial["lost"] == trial["setpoints"] == 10
    assert m["serve_latency_lost"]["value"] == trial["lost"]
    assert m["serve_latency_lost"]["met"] == (trial["lost"] == 0)
    assert len(m["serve_latency_median_periods"]["samples"]) == trial["echoed"]
    if trial["lost"]:   # an infinite latency: no number, and not met
        assert m["serve_latency_max_periods"]["value"] is None and m["serve_latency_max_periods"]["met"] is False
    else:
        samples = m["serve_latency_median_periods"]["samples"]
        assert m["serve_latency_max_periods"]["value"] == max(samples)
        assert m["serve_latency_median_periods"]["value"] == pytest.approx(statistics.median(samples))
        # echoed within ECHO_TIMEOUT_S (1000 periods); on a loaded machine the estimate of when a setpoint was
        # sent on the vehicle's clock errs by a few periods either way (-2.9 was seen), never by the timeout
        assert all(abs(s) < 1000.0 for s in samples)


def test_memory_per_vehicle_is_the_layouts(bench):
    """An independent count: the bytes of one vehicle's rows in a real fleet (state, controller, parameters)."""
    from tiltsitl import core  # the core compiles only for this test
    from tiltsitl.base import airframe  # noqa: I001  (with the core)

    f = core.Fleet.create(airframe.load(), {}, n=3)
    m = bench[0]["measurements"]
    assert m["bytes_per_vehicle"]["value"] == (f.x.nbytes + f.c.nbytes + f.row.nbytes) // 3
    assert m["bytes_per_vehicle_with_out"]["value"] == (f.x.nbytes + f.c.nbytes + f.row.nbytes + f.out.nbytes) // 3


def test_the_table_names_every_figure_and_its_ratio(bench):
    doc, stdout, _ = bench
    for fig in doc["measurements"].values():
        assert fig["label"] in stdout
    assert "ratio" in stdout.splitlines()[0]


def test_the_swarm_figures_agree_with_their_trials(bench):
    """Quick stand-ins: two processes of two at 10 Hz (the fast streams asked by SET_MESSAGE_INTERVAL to
    every vehicle at once, or to each by its system id), on the ground and all flying, and three setpoints to
    vehicle 2 of a swarm of two; a lost setpoint leaves no maximum."""
    m = bench[0]["measurements"]
    for key, airborne in (("swarm_4", 0), ("swarm_4_flying_per_vehicle", 4), ("swarm_4_flying_broadcast", 4)):
        (fleet,) = m[f"{key}_telemetry_hz"]["trials"]
        assert fleet["processes"] == 2 and fleet["count"] == 4 and fleet["vehicles_seen"] == 4
        assert fleet["telemetry_hz"] == pytest.approx(10.0, rel=0.05)  # vehicle time: the rate asked, not the default 50
        assert m[f"{key}_lost"]["value"] == fleet["lost"]
        assert fleet["airborne"] == airborne                           # armed, taken off or on their mission: all up
    (lat,) = m["swarm_2_latency_max_periods"]["trials"]
    assert lat["vehicles"] == [2] and len(lat["samples"]) + lat["lost"] == 3
    assert m["swarm_2_latency_lost"]["value"] == lat["lost"]
    if lat["lost"]:
        assert m["swarm_2_latency_max_periods"]["value"] is None and m["swarm_2_latency_max_periods"]["met"] is False
    else:
        assert m["swarm_2_latency_max_periods"]["value"] == max(lat["samples"])


def test_the_sweeps_cores_are_its_cpu_over_its_wall_time_within_the_machine(bench):
    """CPU seconds over wall seconds of the ``tiltsitl sweep`` process: more than nothing, at most every core."""
    import os

    fig = bench[0]["measurements"]["sweep_cores_n64"]
    assert 0.0 < fig["value"] <= (os.cpu_count() or 1) * 1.05 and fig["target"] == 1.9
