"""The log microservice as PX4's mavlink_log_handler.cpp answers it: with no logs one LOG_ENTRY of num_logs 0;
with logs (as the ULog issue will keep them) the requested range clamped to the last, and LOG_DATA in chunks
of 90 bytes that put the file together again; a missing id gets no answer, as from PX4."""

from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench

from tiltsitl.sitl.protocol.logs import LOG_DATA_BYTES, LogFile

C = mavlink


def of_type(msgs, name):
    return [m for m in msgs if m.get_type() == name]


def test_no_logs_one_entry_of_num_logs_0_and_no_data():
    b = Bench()
    (entry,) = of_type(b.send(C.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF)), "LOG_ENTRY")
    assert (entry.id, entry.num_logs, entry.last_log_num, entry.size, entry.time_utc) == (0, 0, 0, 0, 0)
    assert of_type(b.send(C.MAVLink_log_request_data_message(1, 1, 0, 0, 0xFFFFFFFF)), "LOG_DATA") == []
    assert of_type(b.send(C.MAVLink_log_request_end_message(1, 1)), "LOG_ENTRY") == []
    assert b.autopilot.handler_errors == 0


def test_logs_are_listed_in_range_and_read_back_in_90_byte_chunks():
    b = Bench()
    blob = bytes(range(256)) * 2                        # 512 bytes: 5 full chunks and one of 62
    b.autopilot.logs.files = [LogFile(b"x" * 10, 1_700_000_000), LogFile(blob, 1_700_000_100)]
    listed = of_type(b.send(C.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF)), "LOG_ENTRY")
    assert [(e.id, e.num_logs, e.last_log_num, e.size) for e in listed] == [(0, 2, 1, 10), (1, 2, 1, 512)]
    assert listed[1].time_utc == 1_700_000_100
    got = of_type(b.send(C.MAVLink_log_request_data_message(1, 1, 1, 0, 0xFFFFFFFF)), "LOG_DATA")
    assert [m.count for m in got] == [LOG_DATA_BYTES] * 5 + [512 - 5 * LOG_DATA_BYTES]
    assert b"".join(bytes(m.data[:m.count]) for m in got) == blob and [m.ofs for m in got][-1] == 450
    part = of_type(b.send(C.MAVLink_log_request_data_message(1, 1, 1, 100, 20)), "LOG_DATA")
    assert len(part) == 1 and bytes(part[0].data[:part[0].count]) == blob[100:120]
    past = of_type(b.send(C.MAVLink_log_request_data_message(1, 1, 1, 600, 90)), "LOG_DATA")
    assert [(m.ofs, m.count) for m in past] == [(600, 0)]   # PX4: one empty LOG_DATA past the end
    assert of_type(b.send(C.MAVLink_log_request_data_message(1, 1, 7, 0, 90)), "LOG_DATA") == []
