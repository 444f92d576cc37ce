"""The MAVLink log microservice (LOG_REQUEST_LIST, LOG_REQUEST_DATA, LOG_REQUEST_END, LOG_ERASE), as PX4's
``src/modules/mavlink/mavlink_log_handler.cpp`` answers it; MAVSDK's LogFiles and QGroundControl's log
download speak it.

The vehicle keeps no logs yet (``LogService.files`` is empty; the ULog issue puts its files there), so:

* LOG_REQUEST_LIST is answered by one LOG_ENTRY with id 0, num_logs 0, last_log_num 0, size 0 and
  time_utc 0, as PX4 does with an empty log directory (its LogListHelper has log_count 0 and sends the
  entry at next_entry = last_entry = 0 once). MAVSDK's ``get_entries()`` reads that as an empty list.
  With files: the entries ``start``..``end`` clamped to the last log, each with num_logs and last_log_num.
* LOG_REQUEST_DATA for an id that does not exist gets no answer (PX4 returns without sending: its
  ``_log_request_data`` checks ``request.id >= log_count``); for a file, LOG_DATA of up to 90 bytes from
  ``ofs`` for ``count`` bytes, the last one shorter (an offset past the end: one LOG_DATA of count 0).
* LOG_REQUEST_END and LOG_ERASE end a transfer (there is nothing to erase).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

LOG_DATA_BYTES = 90   # LOG_DATA.data is uint8_t[90]


@dataclass(frozen=True)
class LogFile:
    """One log the vehicle can serve: its bytes and its time (UTC, s since 1970; 0 unknown)."""

    data: bytes
    time_utc_s: int = 0


def entries(files: list[LogFile], start: int, end: int) -> list:
    """LOG_ENTRY answers to LOG_REQUEST_LIST(start, end), as PX4's ``_log_request_list`` and
    ``_log_send_listing`` make them."""
    count = len(files)
    if count == 0:
        return [mavlink.MAVLink_log_entry_message(0, 0, 0, 0, 0)]
    first, last = min(start, count - 1), min(end, count - 1)
    return [mavlink.MAVLink_log_entry_message(i, count, last, files[i].time_utc_s, len(files[i].data))
            for i in range(first, last + 1)]


def data(files: list[LogFile], log_id: int, offset: int, count: int) -> list:
    """LOG_DATA answers to LOG_REQUEST_DATA(id, ofs, count); none for an id with no file (PX4's)."""
    if not 0 <= log_id < len(files):
        return []
    blob = files[log_id].data
    end = min(len(blob), offset + count)
    out, ofs = [], offset
    while True:
        chunk = blob[ofs:min(ofs + LOG_DATA_BYTES, end)] if ofs < end else b""
        out.append(mavlink.MAVLink_log_data_message(log_id, ofs, len(chunk), chunk.ljust(LOG_DATA_BYTES, b"\0")))
        ofs += len(chunk)
        if len(chunk) < LOG_DATA_BYTES or ofs >= end:
            return out


class LogService:
    """The log messages' handlers (``handlers``: message type -> handler(msg, channel))."""

    def __init__(self):
        self.files: list[LogFile] = []
        self.handlers = {
            "LOG_REQUEST_LIST": self._on_request_list,
            "LOG_REQUEST_DATA": self._on_request_data,
            "LOG_REQUEST_END": lambda msg, ch: None,
            "LOG_ERASE": lambda msg, ch: None,
        }

    def _on_request_list(self, msg, ch) -> None:
        for m in entries(self.files, int(msg.start), int(msg.end)):
            ch.send(m)

    def _on_request_data(self, msg, ch) -> None:
        for m in data(self.files, int(msg.id), int(msg.ofs), int(msg.count)):
            ch.send(m)
