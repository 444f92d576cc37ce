"""``tilt-gcs report FILE.ulg``: the same flight as its .tlog (every FlightData channel, so the same figures;
every metric) within float32, the report says which file it read, and a ULog cut short or damaged is
read as far as it goes with the problem said."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs import cli
from tests.ulog_support import headless_pair
from tiltsitl.analysis import flightlog
from tiltsitl.base.exitcodes import EXIT_OK, EXIT_USAGE


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    return headless_pair(tmp_path_factory.mktemp("report_ulog"))


def numbers(x, prefix=""):
    """Every number in a JSON tree, by its path."""
    if isinstance(x, dict):
        return {k: v for key, val in x.items() for k, v in numbers(val, f"{prefix}{key}.").items()}
    if isinstance(x, list):
        return {k: v for i, val in enumerate(x) for k, v in numbers(val, f"{prefix}{i}.").items()}
    return {prefix: float(x)} if isinstance(x, (int, float)) and not isinstance(x, bool) else {}


def test_the_ulog_holds_the_same_flight_as_the_tlog_channel_by_channel(pair):
    from_tlog, from_ulog = flightlog.read_tlog(pair[2]), flightlog.read_log(pair[3])
    np.testing.assert_allclose(from_ulog.time_s, from_tlog.time_s, atol=1e-6)
    for name, value in from_tlog.channels().items():
        other = getattr(from_ulog, name)
        assert (value is None) == (other is None), name
        if value is not None:
            np.testing.assert_allclose(other, value, rtol=1e-6, atol=1e-6, err_msg=name)


def test_report_of_the_ulog_gives_the_tlogs_metrics_and_names_the_file(pair, tmp_path, capsys):
    out = {}
    for kind, path in (("tlog", pair[2]), ("ulog", pair[3])):
        assert cli.main(["report", str(path), "--out", str(tmp_path / kind), "--no-plots"]) == EXIT_OK
        printed = capsys.readouterr().out
        assert f"read {'ULog' if kind == 'ulog' else '.tlog'} {path}" in printed
        metrics = json.loads((tmp_path / kind / "metrics.json").read_text())
        assert metrics["run_info"][kind] == str(path) and metrics["run_info"]["metrics_source"] == kind
        out[kind] = numbers({k: v for k, v in metrics.items() if k != "run_info"})
        assert "read " + ("ULog" if kind == "ulog" else ".tlog") in (tmp_path / kind / "report.html").read_text()
    assert out["tlog"].keys() == out["ulog"].keys() and len(out["tlog"]) > 20
    for key, value in out["tlog"].items():
        assert out["ulog"][key] == pytest.approx(value, rel=1e-5, abs=1e-6), key


def test_report_of_a_cut_ulog_uses_what_it_holds_and_says_so(pair, tmp_path, capsys):
    raw = pair[3].read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(raw[:int(len(raw) * 0.6) + 5])
    assert cli.main(["report", str(cut), "--out", str(tmp_path / "out"), "--no-plots"]) == EXIT_OK
    err = capsys.readouterr().err
    assert f"warning: {cut}: cut short" in err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert "cut short" in metrics["run_info"]["log_problems"][0]
    assert "cut short" in (tmp_path / "out" / "report.html").read_text()


def test_report_of_a_ulog_of_another_system_is_refused(pair, tmp_path, capsys):
    assert cli.main(["report", str(pair[3]), "--sysid", "7", "--out", str(tmp_path / "o"), "--no-plots"]) != EXIT_OK
    assert "is the log of system 1, not 7" in capsys.readouterr().err


def test_a_ulog_without_data_or_not_a_ulog_at_all_is_named_with_what_is_wrong(pair, tmp_path, capsys):
    raw = pair[3].read_bytes()
    cases = {"header.ulg": (raw[:16], "no vehicle_local_position in it"),
             "definitions.ulg": (raw[:3000], "no vehicle_local_position in it"),
             "empty.ulg": (b"", "is not a ULog"), "text.ulg": (b"not a log\n" * 40, "is not a ULog")}
    for name, (data, why) in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        assert cli.main(["report", str(path), "--out", str(tmp_path / "o"), "--no-plots"]) == EXIT_USAGE, name
        err = capsys.readouterr().err
        assert f"tilt-gcs report: error: {path}" in err and why in err, (name, err)
