"""The MAVLink log microservice (LOG_REQUEST_LIST, LOG_ENTRY, LOG_REQUEST_DATA, LOG_DATA, LOG_ERASE,
LOG_REQUEST_END) over the vehicle's log files on disk, as PX4 answers it: its
``src/modules/mavlink/mavlink_log_handler.cpp`` as rewritten in 2024 (PX4 PR #23421, PX4 v1.15 on; the
"PX4" below). MAVSDK's LogFiles and QGroundControl's Log Download speak it.

What is listed (``LogStore``): the files of ``log_dir`` as PX4 keeps its ``log/`` directory (every regular
file in every subdirectory, ``log/YYYY-MM-DD/HH_MM_SS.ulg``; PX4 skips the files directly in ``log/`` and
so does this), then the current flight's files (``serve --ulog``) that are not among them. PX4 lists in
``readdir`` order (the file system's, unsorted); here by path (PX4's names sort by date and time), the
current flight last, so that ids do not move between two listings of the same files.

* LOG_REQUEST_LIST(start, end) takes a snapshot of the files (size and mtime as ``stat`` gives them now:
  a log being written is listed with the size flushed so far, and served that far) and sends a LOG_ENTRY
  for every log from ``start`` to the last, whatever ``end`` says (PX4's ``state_listing`` does not look
  at it): ids from 0, ``num_logs`` the count, ``last_log_num`` the count when ``end`` is 0xFFFF and ``end``
  otherwise (PX4's ``handle_log_request_list``), ``time_utc`` the file's mtime (s), ``size`` its bytes.
  With no logs at all: one LOG_ENTRY of id 0, num_logs 0 (the MAVLink spec's answer, PX4's up to v1.14;
  PX4 v1.15 sends nothing, which a client can only tell from a lost answer by its time-out).
* LOG_REQUEST_DATA(id, ofs, count): nothing before a listing, for an id not listed, or for an offset at or
  past the listed size (PX4 goes idle without a word: no LOG_DATA of count 0); otherwise LOG_DATA of 90
  bytes from ``ofs`` until ``ofs + count`` is reached (a whole packet even where the count ends inside it,
  and one packet for a count of 0, as PX4) or the listed size (the last one shorter).
* A new request replaces the one under way on the same link (PX4 keeps one state per MAVLink instance);
  links are independent. LOG_REQUEST_END stops sending (the listing is kept: data can still be asked for).
* LOG_ERASE deletes every log: everything under ``log_dir`` (its subdirectories removed too, as PX4's
  ``delete_all_logs``) and the current flight's file, which its writer goes on writing unlinked, as PX4's
  logger does; every link's listing is gone with it.
* Rate: what a request asks is sent at once up to PX4's burst, 256 KiB counted as PX4 counts it (122 bytes
  a LOG_DATA, 14 a LOG_ENTRY: 2149 LOG_DATA, 193 410 bytes of log); the rest one burst per ``tick``, at
  each run of the vehicle's logic, every 20 ms of simulated time while a download goes on (PX4's receiver
  thread calls ``send()`` once more than 10 ms passed since the last, ``mavlink_receiver.cpp``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink

LOG_DATA_BYTES = 90                   # LOG_DATA.data is uint8_t[90]
MAX_BYTES_BURST = 256 * 1024          # PX4's MAX_BYTES_BURST: bytes one send() call may count
LOG_DATA_COUNTED = 25 + 97            # PX4 counts MAVLINK_NUM_NON_PAYLOAD_BYTES + MAVLINK_MSG_ID_LOG_DATA_LEN
LOG_ENTRY_COUNTED = 14                # and sizeof(mavlink_log_entry_t) per LOG_ENTRY
LIST_TO_LAST = 0xFFFF                 # LOG_REQUEST_LIST.end: up to the last log
MAX_LOGS = 0xFFFF                     # LOG_ENTRY.id is a uint16
UINT32 = 0xFFFFFFFF                   # PX4 writes size and mtime as unsigned (32 bits)


@dataclass(frozen=True)
class LogEntry:
    """One listed log: its path, and its size (bytes) and mtime (UTC, s since 1970) when it was listed."""

    path: str
    size_bytes: int
    time_utc_s: int


def px4_log_path(log_dir: str, unix_s: float) -> str:
    """Where PX4's logger puts a log started at ``unix_s`` (UTC): ``log_dir/YYYY-MM-DD/HH_MM_SS.ulg``
    (``src/modules/logger/logger.cpp``, ``get_log_file_name`` with a valid time, SDLOG_UTC_OFFSET 0)."""
    t = time.gmtime(unix_s)
    return os.path.join(log_dir, time.strftime("%Y-%m-%d", t), time.strftime("%H_%M_%S", t) + ".ulg")


def _entry(path: str) -> LogEntry | None:
    try:
        st = os.stat(path)
    except OSError:
        return None   # gone (erased, not yet created): not listed
    return LogEntry(path, st.st_size & UINT32, int(st.st_mtime) & UINT32)


@dataclass(frozen=True)
class LogStore:
    """The vehicle's logs: ``files``, the current flight's (``serve --ulog``), and ``log_dir``, a directory
    kept as PX4's ``log/`` (None: none)."""

    files: tuple[str, ...] = ()
    log_dir: str | None = None

    def _dir_files(self) -> list[str]:
        """PX4's ``create_log_list_file``: the regular files (no symbolic links: ``d_type`` DT_REG) of the
        subdirectories (DT_DIR) of the log directory."""
        if self.log_dir is None:
            return []
        out = []
        for sub in _scan(self.log_dir):
            if sub.is_dir(follow_symlinks=False):
                out += [f.path for f in _scan(sub.path) if f.is_file(follow_symlinks=False)]
        return sorted(out)

    def scan(self) -> list[LogEntry]:
        """The logs as they are on disk now, ids in list order (at most MAX_LOGS)."""
        paths = self._dir_files()
        known = {os.path.realpath(p) for p in paths}
        paths += [p for p in dict.fromkeys(self.files) if os.path.realpath(p) not in known]
        entries = [e for e in map(_entry, paths) if e is not None]
        return entries[:MAX_LOGS]

    def erase(self) -> tuple[list[str], list[str]]:
        """Delete every log (PX4's ``delete_all_logs`` on ``log/``: every file, every subdirectory; here
        also the current flight's files). Returns (deleted, errors), one line each."""
        deleted, errors = [], []
        if self.log_dir is not None:
            for e in _scan(self.log_dir):
                if e.is_dir(follow_symlinks=False) and not e.name.startswith("."):
                    deleted += [os.path.join(r, f) for r, _d, fs in os.walk(e.path) for f in fs]
                    shutil.rmtree(e.path, onerror=lambda _f, p, exc: errors.append(f"{p}: {exc[1]}"))
                elif e.is_file(follow_symlinks=False):
                    _unlink(e.path, deleted, errors)
        for path in self.files:
            if os.path.lexists(path):
                _unlink(path, deleted, errors)
        return [p for p in deleted if not os.path.lexists(p)], errors


def _scan(path: str) -> list[os.DirEntry]:
    try:
        with os.scandir(path) as it:
            return list(it)
    except OSError:
        return []   # no log directory (yet): no logs, as PX4's opendir failing


def _unlink(path: str, deleted: list[str], errors: list[str]) -> None:
    try:
        os.unlink(path)
        deleted.append(path)
    except OSError as e:
        errors.append(f"{path}: {e.strerror}")


def prepare_log_dir(path: str | None) -> str | None:
    """The ``--log-dir`` given, made if missing (PX4's logger makes its ``log/``); ValueError if it is not a
    directory or cannot be made."""
    if path is None:
        return None
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"--log-dir {path}: not a directory")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise ValueError(f"--log-dir {path}: cannot make it ({e.strerror})") from None
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--log-dir`` for ``tiltsitl serve``."""
    parser.add_argument("--log-dir", metavar="DIR",
                        help="serve the logs in DIR over MAVLink's log protocol (LOG_REQUEST_LIST/DATA, QGroundControl's "
                             "Log Download, MAVSDK's LogFiles), kept as PX4 SITL keeps its rootfs log/: "
                             "DIR/YYYY-MM-DD/*.ulg, every file of its subdirectories; made if missing; LOG_ERASE "
                             "empties it (the current flight's --ulog file is served too, and erased with it)")


def store_from(args: argparse.Namespace) -> LogStore:
    """The LogStore of ``serve``'s arguments: ``--ulog FILE`` (the current flight's, if that option exists)
    and ``--log-dir DIR`` (made if missing; ValueError says what is wrong)."""
    ulog = getattr(args, "ulog", None)
    return LogStore(files=(ulog,) if ulog else (), log_dir=prepare_log_dir(getattr(args, "log_dir", None)))


# --- one link's transfers: PX4's MavlinkLogHandler, one per MAVLink instance ----------------------------

IDLE, LISTING, SENDING = "idle", "listing", "sending"


@dataclass
class LogSession:
    """One link's state (PX4's ``LogHandlerState`` and its list and entry requests)."""

    state: str = IDLE
    listed: list[LogEntry] | None = None   # the last listing's snapshot (None: never listed)
    last_log_num: int = 0
    next_id: int = 0                        # listing: the next id to send
    entry: LogEntry | None = None           # sending: the log, its id, offset and the request's end
    log_id: int = 0
    offset: int = 0
    end: int = 0
    out: list = field(default_factory=list)

    def request_list(self, entries: list[LogEntry], start: int, end: int) -> None:
        self.listed, self.entry = entries, None
        if not entries:   # the MAVLink spec's "no logs" (see the module's docstring)
            self.state = IDLE
            self.out.append(mavlink.MAVLink_log_entry_message(0, 0, 0, 0, 0))
            return
        self.last_log_num = len(entries) if end == LIST_TO_LAST else end
        self.next_id, self.state = start, LISTING

    def request_data(self, log_id: int, ofs: int, count: int) -> None:
        self.state = IDLE   # every refusal below leaves PX4 idle, the transfer under way stopped
        if self.listed is None or log_id >= len(self.listed) or ofs >= self.listed[log_id].size_bytes:
            return
        self.entry, self.log_id, self.offset, self.end = self.listed[log_id], log_id, ofs, ofs + count
        self.state = SENDING

    def forget(self) -> None:
        """The logs are erased: PX4's list file is gone, so nothing listed can be asked for."""
        self.state, self.entry = IDLE, None
        if self.listed is not None:
            self.listed = []

    def burst(self) -> list:
        """What PX4's ``send()`` sends in one call: up to MAX_BYTES_BURST counted bytes."""
        if self.state == LISTING:
            self._list_burst()
        elif self.state == SENDING:
            self._data_burst()
        out, self.out = self.out, []
        return out

    def _list_burst(self) -> None:
        counted, n = 0, len(self.listed)
        while self.next_id < n and counted < MAX_BYTES_BURST:
            e = self.listed[self.next_id]
            self.out.append(mavlink.MAVLink_log_entry_message(self.next_id, n, self.last_log_num, e.time_utc_s,
                                                              e.size_bytes))
            counted += LOG_ENTRY_COUNTED
            self.next_id += 1
        if self.next_id >= n:
            self.state = IDLE

    def _data_burst(self) -> None:
        entry, counted = self.entry, 0
        try:
            with open(entry.path, "rb") as f:
                f.seek(self.offset)
                while counted < MAX_BYTES_BURST:
                    want = min(entry.size_bytes - self.offset, LOG_DATA_BYTES)
                    chunk = f.read(want)
                    self.out.append(mavlink.MAVLink_log_data_message(
                        self.log_id, self.offset, len(chunk), chunk.ljust(LOG_DATA_BYTES, b"\0")))
                    counted += LOG_DATA_COUNTED
                    self.offset += len(chunk)
                    # a file cut since the listing: what there is, then stop (PX4 would go on with count 0)
                    if self.offset >= min(self.end, entry.size_bytes) or len(chunk) < want:
                        self.state = IDLE
                        return
        except OSError:   # gone since the listing (PX4: fopen fails, nothing sent)
            self.state = IDLE


class LogService:
    """The log messages' handlers (``handlers``: message type -> handler(msg, channel)) over ``store``, one
    LogSession per channel; ``tick()`` sends what is still to go; ``idle`` when nothing is."""

    def __init__(self, store: LogStore | None = None, console: Callable[[str], None] = lambda text: None):
        self.store = store or LogStore()
        self.console = console
        self.sessions: dict[object, LogSession] = {}
        self.handlers = {
            "LOG_REQUEST_LIST": self._on_request_list,
            "LOG_REQUEST_DATA": self._on_request_data,
            "LOG_REQUEST_END": self._on_request_end,
            "LOG_ERASE": self._on_erase,
        }

    @property
    def idle(self) -> bool:
        return all(s.state == IDLE for s in self.sessions.values())

    def tick(self) -> None:
        for ch, session in self.sessions.items():
            if session.state != IDLE:
                _send(ch, session.burst())

    def _session(self, ch) -> LogSession:
        return self.sessions.setdefault(ch, LogSession())

    def _on_request_list(self, msg, ch) -> None:
        session = self._session(ch)
        session.request_list(self.store.scan(), int(msg.start), int(msg.end))
        _send(ch, session.burst())

    def _on_request_data(self, msg, ch) -> None:
        session = self._session(ch)
        session.request_data(int(msg.id), int(msg.ofs), int(msg.count))
        _send(ch, session.burst())

    def _on_request_end(self, msg, ch) -> None:
        self._session(ch).state = IDLE

    def _on_erase(self, msg, ch) -> None:
        deleted, errors = self.store.erase()
        for session in self.sessions.values():
            session.forget()
        self.console(f"LOG_ERASE: {len(deleted)} log file(s) deleted"
                     + (f"; could not delete {'; '.join(errors)}" if errors else ""))


def _send(ch, messages: Iterable) -> None:
    for m in messages:
        ch.send(m)
