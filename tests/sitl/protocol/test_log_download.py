"""Log download from the real ``tiltsitl serve --log-dir`` over UDP, one server for the module: MAVSDK's LogFiles
lists the logs and downloads them byte-identical to the files on disk; pymavlink reads every log whole (the
last packet short) and meets PX4's answers to what a client gets wrong: an id that does not exist and an
offset past the end get nothing, LOG_REQUEST_END stops a download under way, a request while a download
runs replaces it, a log being written is served as far as it was when listed, and LOG_ERASE (pymavlink's,
MAVSDK's erase_all_log_files) empties the log directory. Silences are judged on the vehicle's clock (half a simulated second: 25 runs of its logic)."""

from __future__ import annotations

import asyncio
import calendar
import time

import pytest
from log_support import BIG, HUGE, LOGS, assemble, make_log_dir
from mavsdk.asyncio.plugins.log_files import LogFilesAsync
from mavsdk.plugins.log_files import LogFilesError, LogFilesResult
from mavsdk_support import autopilot_on
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port

from tiltsitl.sitl.protocol.logs import LOG_DATA_BYTES

SPEED = "4"
WAIT_S = 15.0
QUIET_MS = 500    # vehicle time in which an answer that is not coming would have come
ALL = 0xFFFFFFFF


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    """(server, pymavlink's port, MAVSDK's port, the log directory, [(path, bytes)] in id order)."""
    root = tmp_path_factory.mktemp("rootfs") / "log"
    files = make_log_dir(root)
    gcs_port, sdk_port = free_udp_port(), free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{gcs_port}", "--endpoint", f"udpout:127.0.0.1:{sdk_port}",
                "--speed", SPEED, "--log-dir", str(root)) as srv:
        yield srv, gcs_port, sdk_port, root, files


@pytest.fixture
def gcs(vehicle):
    g = Gcs(vehicle[1])
    try:
        g.connect()
        yield g
    finally:
        g.close()


def vehicle_ms(gcs) -> int:
    """The vehicle's clock as its latest message says (time_boot_ms)."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        m = gcs.pump(0.05)
        if m is not None and hasattr(m, "time_boot_ms"):
            return m.time_boot_ms
    raise AssertionError("no timed message from the vehicle")


def gather(gcs, until_ms: int, done=lambda got: False) -> list:
    """The LOG_ENTRY, LOG_DATA and PING that come, in order, until the vehicle's clock reads ``until_ms``
    (or ``done(got)``)."""
    got, deadline = [], time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        m = gcs.pump(0.05)
        if m is None:
            continue
        if m.get_type() in ("LOG_ENTRY", "LOG_DATA", "PING"):
            got.append(m)
            if done(got):
                return got
        elif getattr(m, "time_boot_ms", -1) >= until_ms:
            return got
    raise AssertionError(f"the vehicle's clock did not reach {until_ms} ms within {WAIT_S} s")


def ask(gcs, *msgs) -> int:
    """Send ``msgs`` in one datagram (handled in that order); the vehicle's clock just before."""
    t = vehicle_ms(gcs)
    packed = []
    for m in msgs:
        packed.append(m.pack(gcs.mav))
        gcs.mav.seq = (gcs.mav.seq + 1) % 256
    gcs.link.write(b"".join(packed))
    return t


def list_logs(gcs) -> list:
    t = ask(gcs, mavlink.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF))
    got = gather(gcs, t + QUIET_MS, lambda got: len(got) == got[0].num_logs or got[0].num_logs == 0)
    return [m for m in got if m.get_type() == "LOG_ENTRY"]


def download(gcs, log_id: int, size: int) -> list:
    t = ask(gcs, mavlink.MAVLink_log_request_data_message(1, 1, log_id, 0, ALL))
    return gather(gcs, t + QUIET_MS * 4, lambda got: sum(m.count for m in got) >= size)


async def mavsdk_download(port: int, entries_wanted: tuple[int, ...], into):
    async with autopilot_on(port) as system:
        plugin = LogFilesAsync(system)
        entries = await plugin.get_entries()
        for entry in entries:
            if entry.id in entries_wanted:
                async for _result, _progress in plugin.download_log_file(entry, str(into / f"{entry.id}.ulg")):
                    pass
        return entries


def test_mavsdk_lists_the_logs_and_downloads_them_byte_identical(vehicle, tmp_path):
    _srv, _gcs_port, sdk_port, _root, files = vehicle
    wanted = (0, 1, 3, BIG)   # 3 chunks of MAVSDK's 11 520 bytes, the last short; 91 bytes; 90; more than a burst
    entries = asyncio.run(mavsdk_download(sdk_port, wanted, tmp_path))
    assert [(e.id, e.size_bytes) for e in entries] == [(i, size) for i, (_n, size, _t) in enumerate(LOGS)]
    assert [calendar.timegm(time.strptime(e.date, "%Y-%m-%dT%H:%M:%SZ")) for e in entries] == [t for *_x, t in LOGS]
    for log_id in wanted:
        assert (tmp_path / f"{log_id}.ulg").read_bytes() == files[log_id][1]


def test_pymavlink_reads_every_log_whole_the_last_packet_short(vehicle, gcs):
    files = vehicle[4]
    entries = list_logs(gcs)
    assert [(e.id, e.num_logs, e.last_log_num, e.size) for e in entries] == [
        (i, len(LOGS), len(LOGS), size) for i, (_n, size, _t) in enumerate(LOGS)]
    for log_id, (_path, blob) in enumerate(files[:HUGE]):   # the huge one is longer than a socket's buffer
        if blob:
            got = download(gcs, log_id, len(blob))
            assert assemble(got) == blob and {m.id for m in got} == {log_id}
            assert got[-1].count == len(blob) - LOG_DATA_BYTES * (len(got) - 1)


def test_an_id_that_does_not_exist_and_an_offset_past_the_end_get_no_answer(vehicle, gcs):
    list_logs(gcs)
    size = LOGS[1][1]
    t = ask(gcs, mavlink.MAVLink_log_request_data_message(1, 1, len(LOGS), 0, ALL),
            mavlink.MAVLink_log_request_data_message(1, 1, 1, size, ALL),
            mavlink.MAVLink_log_request_data_message(1, 1, 1, 10 * size, ALL),
            mavlink.MAVLink_log_request_data_message(1, 1, 2, 0, ALL))    # the empty log
    assert gather(gcs, t + QUIET_MS) == []
    assert assemble(download(gcs, 1, size)) == vehicle[4][1][1]          # the link still serves


def first_packet(gcs, log_id: int):
    """Ask for the whole of ``log_id`` and wait for its first LOG_DATA (the vehicle is then sending it)."""
    ask(gcs, mavlink.MAVLink_log_request_data_message(1, 1, log_id, 0, ALL))
    return gcs.wait("LOG_DATA", lambda m: m.id == log_id and m.ofs == 0, WAIT_S)


def test_request_end_stops_a_download_under_way(vehicle, gcs):
    list_logs(gcs)
    first_packet(gcs, HUGE)   # then END and a PING: what the vehicle sends after the PING's answer came after END
    t = ask(gcs, mavlink.MAVLink_log_request_end_message(1, 1), mavlink.MAVLink_ping_message(0, 7, 0, 0))
    got = gather(gcs, t + QUIET_MS)
    pong = next(i for i, m in enumerate(got) if m.get_type() == "PING" and m.seq == 7)
    assert [m for m in got[pong:] if m.get_type() == "LOG_DATA"] == []
    assert sum(m.count for m in got[:pong] if m.get_type() == "LOG_DATA") < LOGS[HUGE][1] / 2   # it was under way


def test_a_request_while_a_download_runs_replaces_it(vehicle, gcs):
    files = vehicle[4]
    list_logs(gcs)
    first_packet(gcs, HUGE)
    t = ask(gcs, mavlink.MAVLink_log_request_data_message(1, 1, 0, 0, ALL))
    got = [m for m in gather(gcs, t + QUIET_MS * 4) if m.get_type() == "LOG_DATA"]
    first_of_0 = next(i for i, m in enumerate(got) if m.id == 0)
    assert [m for m in got[first_of_0:] if m.id == HUGE] == []   # the huge one stops where the new one starts
    assert assemble([m for m in got if m.id == 0]) == files[0][1]


def test_a_log_being_written_is_served_as_far_as_it_was_listed(vehicle, gcs):
    root = vehicle[3]
    path = root / "2026-01-05" / "08_00_00.ulg"
    path.parent.mkdir()
    try:
        path.write_bytes(b"a" * 1000)
        (entry,) = [e for e in list_logs(gcs) if e.id == len(LOGS)]
        with open(path, "ab") as f:   # the logger goes on writing
            f.write(b"b" * 500)
        assert entry.size == 1000 and assemble(download(gcs, entry.id, 1000)) == b"a" * 1000
        assert [e.size for e in list_logs(gcs)][-1] == 1500
        assert assemble(download(gcs, entry.id, 1500)) == b"a" * 1000 + b"b" * 500
    finally:
        path.unlink()
        path.parent.rmdir()


def test_log_erase_empties_the_log_directory(vehicle, gcs):
    srv, _gcs_port, _sdk_port, root, _files = vehicle
    try:
        assert len(list_logs(gcs)) == len(LOGS)
        t = ask(gcs, mavlink.MAVLink_log_erase_message(1, 1))
        gather(gcs, t + QUIET_MS)
        assert list(root.iterdir()) == []
        (entry,) = list_logs(gcs)
        assert (entry.id, entry.num_logs, entry.size) == (0, 0, 0)
        told = f"LOG_ERASE: {len(LOGS) + 2} log file(s) deleted"   # and the stray file and the link
        assert any(told in line for line in srv.lines), srv.console()
    finally:
        make_log_dir(root)   # as it was, for any test after this one


async def mavsdk_erase(port: int):
    async with autopilot_on(port) as system:
        plugin = LogFilesAsync(system)
        before = await plugin.get_entries()
        await plugin.erase_all_log_files()
        with pytest.raises(LogFilesError) as e:
            await plugin.get_entries()
        return before, e.value.result


def test_mavsdk_erases_all_log_files_and_then_hears_there_are_none(vehicle):
    _srv, _gcs_port, sdk_port, root, _files = vehicle
    try:
        before, after = asyncio.run(mavsdk_erase(sdk_port))
        assert len(before) == len(LOGS) and after == LogFilesResult.NO_LOGFILES
        assert list(root.iterdir()) == []
    finally:
        make_log_dir(root)
