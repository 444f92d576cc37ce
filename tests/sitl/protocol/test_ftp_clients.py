"""MAVFTP through real clients against the real server, one server for the module: a pymavlink client
downloads ``@PARAM/param.pck`` by burst and decodes it to the values of PARAM_REQUEST_LIST; MAVSDK's Ftp
plugin downloads it (burst and plain reads) and lists ``@PARAM``; a missing file is its FILE_DOES_NOT_EXIST."""

from __future__ import annotations

import asyncio
import struct
import time

import pytest
from mavsdk.asyncio.plugins.ftp import FtpAsync
from mavsdk.plugins.ftp import FtpError, FtpResult
from mavsdk_support import autopilot_on
from pymavlink import mavutil
from sitl_support import Server, free_udp_port, read_param_pck

from tiltsitl.base.params import PARAMS
from tiltsitl.mavlink import wire
from tiltsitl.sitl.protocol import ftp
from tiltsitl.sitl.protocol.ftp import Payload

SPEED = "4"
WAIT_S = 10.0


@pytest.fixture(scope="module")
def vehicle():
    """(server, the UDP port it sends to); each test connects its own client to that port."""
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED) as srv:
        yield srv, port


def ftp_exchange(c, seq: int, opcode: int, data: bytes = b"", offset: int = 0, size=None) -> list[Payload]:
    """Send one request; the answers up to the last of a burst (or the one reply)."""
    raw = Payload(seq, 0, opcode, len(data) if size is None else size, offset=offset, data=data).encode()
    c.mav.file_transfer_protocol_send(0, 1, 1, list(raw))
    out, deadline = [], time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        m = c.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.5)
        if m is None:
            continue
        p = Payload.decode(bytes(m.payload))
        if p.req_opcode != opcode:
            continue
        out.append(p)
        if opcode != ftp.BURST_READ_FILE or p.burst_complete or p.opcode == ftp.NAK:
            return out
    raise AssertionError(f"no answer to MAVFTP opcode {opcode} within {WAIT_S} s")


@pytest.mark.slow(13)   # seconds on an idle machine: make test-slow
def test_pymavlink_downloads_param_pck_by_burst_and_it_decodes_to_the_parameter_list(vehicle):
    srv, port = vehicle
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        assert c.wait_heartbeat(timeout=WAIT_S) is not None, srv.console()
        (opened,) = ftp_exchange(c, 1, ftp.OPEN_FILE_RO, b"@PARAM/param.pck")
        assert opened.opcode == ftp.ACK
        (size,) = struct.unpack("<I", opened.data[:4])
        chunks = ftp_exchange(c, 3, ftp.BURST_READ_FILE, size=ftp.DATA_BYTES)
        data = bytearray(size)
        for p in chunks:
            data[p.offset:p.offset + p.size] = p.data[:p.size]
        assert sum(p.size for p in chunks) == size
        (nak,) = ftp_exchange(c, 20, ftp.OPEN_FILE_RO, b"@PARAM/param.pck")
        assert (nak.opcode, nak.data[0]) == (ftp.NAK, ftp.ERR_NO_SESSIONS)
        (closed,) = ftp_exchange(c, 22, ftp.TERMINATE_SESSION)
        assert closed.opcode == ftp.ACK
        (missing,) = ftp_exchange(c, 24, ftp.OPEN_FILE_RO, b"/fs/microsd/nope")
        assert (missing.opcode, missing.data[0]) == (ftp.NAK, ftp.ERR_FILE_NOT_FOUND)
        c.mav.param_request_list_send(1, 1)
        listed, deadline = {}, time.monotonic() + WAIT_S
        while len(listed) < len(PARAMS) and time.monotonic() < deadline:
            v = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if v is not None and wire.is_parameter(v):
                listed[wire.statustext_text(v.param_id)] = wire.param_value_of(v)
        assert read_param_pck(bytes(data)) == pytest.approx(listed, rel=1e-7)
    finally:
        c.close()


async def mavsdk_ftp(port: int, tmp_path):
    async with autopilot_on(port) as system:
        client = FtpAsync(system)
        for use_burst, folder in ((True, tmp_path / "burst"), (False, tmp_path / "read")):
            folder.mkdir()
            async for result, _progress in client.download("@PARAM/param.pck", str(folder), use_burst):
                last = result
            assert last == FtpResult.SUCCESS
        listing = await client.list_directory("@PARAM")
        failed = None
        try:
            async for _ in client.download("/fs/microsd/nope.txt", str(tmp_path), False):
                pass
        except FtpError as e:
            failed = e.result
        return listing, failed


def test_mavsdk_ftp_plugin_downloads_param_pck_by_burst_and_by_reads(vehicle, tmp_path):
    srv, port = vehicle
    listing, failed = asyncio.run(mavsdk_ftp(port, tmp_path))
    burst, read = (tmp_path / "burst" / "param.pck").read_bytes(), (tmp_path / "read" / "param.pck").read_bytes()
    assert burst == read and list(read_param_pck(burst)) == [p.name for p in PARAMS]
    assert [(e.name, e.size_bytes) for e in listing.entries] == [("param.pck", len(burst))]
    assert failed == FtpResult.FILE_DOES_NOT_EXIST, failed
