"""The ground side given a bad log: ``tilt-gcs report`` and ``tilt-gcs replay`` of a missing file, of random
bytes, of text and of an empty file say what is wrong and exit 2 (no traceback); a truncated log and one
corrupted in the middle still read, up to and around the damage."""

import dataclasses
import random
from pathlib import Path

import numpy as np
import pytest

from gcs import cli
from tiltsitl import runner
from tiltsitl.analysis import flightlog
from tiltsitl.base import airframe
from tiltsitl.base.exitcodes import EXIT_OK, EXIT_USAGE
from tiltsitl.reference import mission
from tiltsitl.telemetry import tlog

CASE_D = Path(__file__).resolve().parents[2] / "mission" / "case_d.toml"
DURATION_S = 2.0
LOG_HZ = 50.0   # LOCAL_POSITION_NED of a headless log


@pytest.fixture(scope="module")
def good_log(tmp_path_factory) -> Path:
    m = mission.load(CASE_D)
    rows, _, _ = runner.simulate_run(dataclasses.replace(m.runs[0], duration_s=DURATION_S),
                                     airframe.load(m.airframe_path))
    path = tmp_path_factory.mktemp("logs") / "flight.tlog"
    tlog.write_headless(path, rows)
    return path


def _bad_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, what the error must say)."""
    noise = tmp_path / "noise.tlog"
    noise.write_bytes(random.Random(4).randbytes(18000))   # pymavlink's own file reader (mmap) fails on these
    text = tmp_path / "notes.tlog"                          # bytes with an AttributeError
    text.write_text("not a log at all\n" * 20)
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    return {"missing": (tmp_path / "missing.tlog", "no such tlog"), "random bytes": (noise, "is not a .tlog"),
            "text": (text, "is not a .tlog"), "empty": (empty, "is empty")}


@pytest.mark.parametrize("command", ["report", "replay"])
def test_a_missing_or_foreign_file_is_named_with_what_is_wrong_and_exits_2(tmp_path, capsys, command):
    for name, (path, why) in _bad_files(tmp_path).items():
        extra = ["--out", str(tmp_path / "out"), "--no-plots"] if command == "report" else ["--to", "udpout:127.0.0.1:9"]
        assert cli.main([command, str(path), *extra]) == EXIT_USAGE, name   # an exception fails the test here
        err = capsys.readouterr().err
        assert f"tilt-gcs {command}: error: " in err and str(path) in err and why in err, (name, err)


def test_a_truncated_log_reads_up_to_the_cut(tmp_path, good_log):
    whole = flightlog.read_tlog(good_log)
    assert len(whole) == DURATION_S * LOG_HZ
    data = good_log.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[:len(data) * 3 // 5 + 7])     # mid-record
    flight = flightlog.read_tlog(cut)
    assert 0.5 * len(whole) < len(flight) < 0.7 * len(whole)
    np.testing.assert_array_equal(flight.pos_ned_m, whole.pos_ned_m[:len(flight)])
    assert cli.main(["report", str(cut), "--out", str(tmp_path / "out"), "--no-plots"]) == EXIT_OK


def test_a_log_corrupted_in_the_middle_reads_around_the_damage(tmp_path, good_log):
    whole = flightlog.read_tlog(good_log)
    data = bytearray(good_log.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 500] = random.Random(1).randbytes(500)
    bad = tmp_path / "damaged.tlog"
    bad.write_bytes(bytes(data))
    flight = flightlog.read_tlog(bad)
    assert len(whole) - 5 <= len(flight) < len(whole)     # what the 500 bytes held is lost, nothing more
    assert flight.time_s[0] == whole.time_s[0] and flight.time_s[-1] == whole.time_s[-1]
    assert cli.main(["report", str(bad), "--out", str(tmp_path / "out"), "--no-plots"]) == EXIT_OK
    assert cli.main(["replay", str(bad), "--to", "udpout:127.0.0.1:9", "--speed", "100"]) == EXIT_OK
