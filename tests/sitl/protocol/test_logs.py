"""The log microservice's logic without sockets (Bench), against PX4's mavlink_log_handler.cpp (v1.15 on):
what is listed and how (ids from 0, every log from ``start`` on, last_log_num, mtime and size), LOG_DATA of
90 bytes that put the files together again byte for byte, PX4's silences (an id not listed, an offset at or
past the end, no listing yet), its bursts of 256 KiB and the rest on later ticks, a request replacing the
one under way, LOG_REQUEST_END, LOG_ERASE, a log being written, and links that do not disturb each other."""

from __future__ import annotations

import os
import time

import pytest
from log_support import BIG, BURST_PACKETS, LOGS, assemble, make_log_dir
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench

from tiltsitl.mavlink.framing import Packer, Parser
from tiltsitl.sitl.protocol.channel import Channel
from tiltsitl.sitl.protocol.logs import LOG_DATA_BYTES, LogStore, prepare_log_dir, px4_log_path, store_from

C = mavlink
ALL = 0xFFFFFFFF


def of_type(msgs, name):
    return [m for m in msgs if m.get_type() == name]


def listing(b, start=0, end=0xFFFF):
    return of_type(b.send(C.MAVLink_log_request_list_message(1, 1, start, end)), "LOG_ENTRY")


def data(b, log_id, ofs=0, count=ALL):
    return of_type(b.send(C.MAVLink_log_request_data_message(1, 1, log_id, ofs, count)), "LOG_DATA")


@pytest.fixture
def logs(tmp_path):
    """(Bench serving a PX4-like log directory, [(path, bytes)] in id order, the log directory)."""
    root = tmp_path / "log"
    files = make_log_dir(root)
    b = Bench()
    b.autopilot.logs.store = LogStore(log_dir=str(root))
    return b, files, root


def test_no_logs_one_entry_of_num_logs_0_and_no_data():
    b = Bench()
    (entry,) = listing(b)
    assert (entry.id, entry.num_logs, entry.last_log_num, entry.size, entry.time_utc) == (0, 0, 0, 0, 0)
    assert data(b, 0) == []
    assert of_type(b.send(C.MAVLink_log_request_end_message(1, 1)), "LOG_ENTRY") == []
    assert b.autopilot.handler_errors == 0


def test_the_day_directories_files_are_listed_from_id_0_with_their_size_and_mtime(logs):
    b, files, _root = logs
    listed = listing(b)
    n = len(LOGS)   # the stray file in log/ itself and the symbolic link are not listed, as by PX4
    assert [(e.id, e.num_logs, e.last_log_num) for e in listed] == [(i, n, n) for i in range(n)]
    assert [(e.size, e.time_utc) for e in listed] == [(size, mtime) for _name, size, mtime in LOGS]
    # from start to the last whatever end says; last_log_num is end when it is not 0xFFFF (PX4's)
    assert [(e.id, e.last_log_num) for e in listing(b, 2, 3)] == [(i, 3) for i in range(2, len(LOGS))]
    assert listing(b, n, 0xFFFF) == []
    assert b.autopilot.handler_errors == 0


def test_every_log_reads_back_byte_for_byte_in_90_byte_packets_the_last_one_shorter(logs):
    b, files, _root = logs
    listing(b)
    for log_id in (0, 1, 3):
        got = data(b, log_id)
        size = len(files[log_id][1])
        assert [m.ofs for m in got] == list(range(0, size, LOG_DATA_BYTES))
        assert [m.count for m in got][-1] == size - LOG_DATA_BYTES * (len(got) - 1)   # 31, 1, 90
        assert {m.id for m in got} == {log_id} and assemble(got) == files[log_id][1]


def test_a_count_ending_inside_a_packet_gets_the_whole_packet_and_a_count_of_0_one(logs):
    b, files, _root = logs
    listing(b)
    (part,) = data(b, 0, 100, 20)   # PX4 reads 90 bytes a packet, whatever is left of the count
    assert (part.ofs, part.count, bytes(part.data)) == (100, 90, files[0][1][100:190])
    assert [(m.ofs, m.count) for m in data(b, 0, 100, 91)] == [(100, 90), (190, 90)]
    assert [(m.ofs, m.count) for m in data(b, 0, 29_990, 0)] == [(29_990, 11)]


def test_silences_an_id_not_listed_an_offset_at_or_past_the_end_and_data_before_a_listing(logs):
    b, files, _root = logs
    assert data(b, 0) == []                        # not listed yet: PX4's "Logs not yet listed"
    listing(b)
    assert data(b, len(LOGS)) == [] and data(b, 0xFFFF) == []
    assert data(b, 1, 91) == [] and data(b, 1, 10_000) == []    # at and past the end: no LOG_DATA of count 0
    assert data(b, 2) == []                        # the empty log has no byte to send
    assert b.autopilot.handler_errors == 0


def test_a_request_larger_than_a_burst_goes_on_at_the_next_ticks_and_keeps_the_vehicle_awake(logs):
    b, files, _root = logs
    listing(b)
    first = data(b, BIG)
    assert len(first) == BURST_PACKETS and not b.autopilot.logs.idle and not b.autopilot.at_rest
    b.step()
    rest = of_type(b.read(), "LOG_DATA")
    assert assemble(first + rest) == files[BIG][1] and b.autopilot.logs.idle


def test_a_new_request_replaces_the_one_under_way_and_an_id_not_listed_stops_it(logs):
    b, files, _root = logs
    listing(b)
    assert len(data(b, BIG)) == BURST_PACKETS
    assert assemble(data(b, 1)) == files[1][1]
    b.step()
    assert of_type(b.read(), "LOG_DATA") == []     # the big one is not taken up again
    data(b, BIG)
    assert data(b, 99) == []
    b.step()
    assert of_type(b.read(), "LOG_DATA") == [] and b.autopilot.logs.idle


def test_request_end_stops_sending_and_keeps_the_listing(logs):
    b, files, _root = logs
    listing(b)
    data(b, BIG)
    b.send(C.MAVLink_log_request_end_message(1, 1))
    b.step()
    assert of_type(b.read(), "LOG_DATA") == [] and b.autopilot.logs.idle
    assert assemble(data(b, 0)) == files[0][1]


def test_erase_deletes_every_log_and_the_current_flights_file_and_the_listing_with_them(logs, tmp_path):
    b, files, root = logs
    current = tmp_path / "flight.ulg"
    current.write_bytes(b"the current flight")
    told = []
    b.autopilot.logs.store = LogStore(files=(str(current),), log_dir=str(root))
    b.autopilot.logs.console = told.append
    assert [e.size for e in listing(b)][-1] == len(b"the current flight")   # listed last
    b.send(C.MAVLink_log_erase_message(1, 1))
    assert os.listdir(root) == [] and not current.exists()
    assert told == [f"LOG_ERASE: {len(LOGS) + 3} log file(s) deleted"]   # the stray file, the link, the flight
    assert data(b, 0) == []
    (entry,) = listing(b)
    assert entry.num_logs == 0 and b.autopilot.handler_errors == 0


def test_a_log_being_written_is_served_as_far_as_it_was_when_listed(tmp_path):
    path = tmp_path / "flight.ulg"
    path.write_bytes(b"A" * 100)
    b = Bench()
    b.autopilot.logs.store = LogStore(files=(str(path),))
    assert [e.size for e in listing(b)] == [100]
    with open(path, "ab") as f:
        f.write(b"B" * 50)
    assert assemble(data(b, 0)) == b"A" * 100
    assert [e.size for e in listing(b)] == [150]
    assert assemble(data(b, 0)) == b"A" * 100 + b"B" * 50


def test_a_log_gone_or_cut_since_the_listing_stops_the_transfer_without_an_error(logs):
    b, files, _root = logs
    listing(b)
    files[0][0].unlink()
    assert data(b, 0) == []
    files[1][0].write_bytes(b"x" * 10)             # shorter than listed: what there is, then stop
    assert [(m.ofs, m.count) for m in data(b, 1)] == [(0, 10)]
    assert b.autopilot.handler_errors == 0 and b.autopilot.logs.idle


def test_each_link_has_its_own_transfer(logs):
    b, files, _root = logs
    other = Channel("other", {}, 1)
    b.autopilot.channels.append(other)
    gcs = Packer(255, 190)

    def on_other(msg):
        (decoded,) = Parser().parse(gcs.encode(msg))
        b.autopilot.handle(decoded, other)
        return [m for p in other.take() for m in Parser().parse(p)]

    listing(b)
    first = data(b, BIG)
    assert of_type(on_other(C.MAVLink_log_request_data_message(1, 1, 1, 0, ALL)), "LOG_DATA") == []   # not listed there
    assert len(of_type(on_other(C.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF)), "LOG_ENTRY")) == len(LOGS)
    assert assemble(of_type(on_other(C.MAVLink_log_request_data_message(1, 1, 3, 0, ALL)), "LOG_DATA")) == files[3][1]
    b.step()   # the first link's transfer went on undisturbed
    assert assemble(first + of_type(b.read(), "LOG_DATA")) == files[BIG][1]


def test_the_log_directory_option_and_px4s_log_names(tmp_path):
    assert px4_log_path("log", 0.0) == os.path.join("log", "1970-01-01", "00_00_00.ulg")
    assert px4_log_path("log", 1_767_323_045.9) == os.path.join(
        "log", time.strftime("%Y-%m-%d", time.gmtime(1_767_323_045)), time.strftime("%H_%M_%S.ulg", time.gmtime(1_767_323_045)))
    made = tmp_path / "a" / "log"
    assert prepare_log_dir(str(made)) == str(made) and made.is_dir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        prepare_log_dir(str(tmp_path / "file"))
    with pytest.raises(ValueError, match="cannot make it"):
        prepare_log_dir(str(tmp_path / "file" / "log"))

    class Args:
        log_dir, ulog = str(made), "now.ulg"
    assert store_from(Args()) == LogStore(files=("now.ulg",), log_dir=str(made))
