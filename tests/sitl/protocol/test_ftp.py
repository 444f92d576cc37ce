"""MAVFTP as PX4 serves it (tiltsitl/sitl/protocol/ftp.py): ``@PARAM/param.pck`` downloaded by
OpenFileRO, BurstReadFile, ReadFile and TerminateSession decodes (by QGroundControl's reader, written out
here) to the values PARAM_REQUEST_LIST gives; every bad request gets PX4's NAK and changes nothing."""

from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, read_param_pck

from tiltsitl.base.params import PARAMS
from tiltsitl.mavlink import wire
from tiltsitl.sitl.protocol import ftp
from tiltsitl.sitl.protocol.ftp import Payload

PARAM_PCK = b"@PARAM/param.pck"


class Client:
    """A MAVFTP client over a Bench: one request, the payloads that answered it."""

    def __init__(self, bench: Bench):
        self.bench, self.seq = bench, 0

    def request(self, opcode: int, data: bytes = b"", session: int = 0, offset: int = 0, size=None) -> list[Payload]:
        self.seq += 1
        raw = Payload(self.seq, session, opcode, len(data) if size is None else size, offset=offset, data=data).encode()
        replies = self.bench.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(raw)))
        out = [Payload.decode(bytes(m.payload)) for m in replies if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
        assert all(m.target_system == 255 for m in replies if m.get_type() == "FILE_TRANSFER_PROTOCOL")
        self.seq = max([self.seq] + [p.seq for p in out])
        return out

    def nak(self, *args, **kw) -> int:
        (reply,) = self.request(*args, **kw)
        assert reply.opcode == ftp.NAK and reply.size == 1, reply
        return reply.data[0]


def listed_values(bench: Bench) -> dict[str, float]:
    return {v.param_id: wire.param_value_of(v) for v in bench.send(mavlink.MAVLink_param_request_list_message(1, 1))
            if wire.is_parameter(v)}


def test_param_pck_by_burst_read_is_the_parameter_list():
    b = Bench()
    b.send(wire.param_set(1, 1, "NAV_DLL_ACT", 2))          # a changed value travels too
    c = Client(b)
    (opened,) = c.request(ftp.OPEN_FILE_RO, PARAM_PCK)
    assert (opened.opcode, opened.req_opcode, opened.session, opened.size) == (ftp.ACK, ftp.OPEN_FILE_RO, 0, 4)
    (size,) = struct.unpack("<I", opened.data[:4])
    chunks = c.request(ftp.BURST_READ_FILE, session=0, offset=0, size=ftp.DATA_BYTES)
    assert [p.burst_complete for p in chunks] == [0] * (len(chunks) - 1) + [1]
    assert [p.offset for p in chunks] == list(range(0, size, ftp.DATA_BYTES))
    assert all(p.opcode == ftp.ACK and p.req_opcode == ftp.BURST_READ_FILE for p in chunks)
    assert [p.seq for p in chunks] == list(range(chunks[0].seq, chunks[0].seq + len(chunks)))
    data = b"".join(p.data[:p.size] for p in chunks)
    assert len(data) == size
    values = read_param_pck(data)
    assert list(values) == [p.name for p in PARAMS]
    assert values == pytest.approx(listed_values(b), rel=1e-7) and values["NAV_DLL_ACT"] == 2
    assert c.nak(ftp.READ_FILE, session=0, offset=size) == ftp.ERR_EOF
    assert c.nak(ftp.BURST_READ_FILE, session=0, offset=size) == ftp.ERR_EOF
    (done,) = c.request(ftp.TERMINATE_SESSION, session=0)
    assert done.opcode == ftp.ACK
    assert c.nak(ftp.READ_FILE, session=0) == ftp.ERR_INVALID_SESSION     # closed


def test_param_pck_by_read_file_and_with_defaults():
    b = Bench()
    b.send(wire.param_set(1, 1, "MPC_XY_CRUISE", 3.5))
    c = Client(b)
    (opened,) = c.request(ftp.OPEN_FILE_RO, PARAM_PCK + b"?withdefaults=1")   # MAVProxy's request
    (size,) = struct.unpack("<I", opened.data[:4])
    data = b""
    while len(data) < size:
        (chunk,) = c.request(ftp.READ_FILE, session=0, offset=len(data), size=ftp.DATA_BYTES)
        assert chunk.opcode == ftp.ACK and chunk.offset == len(data)
        data += chunk.data[:chunk.size]
    assert struct.unpack_from("<H", data) == (0x671C,)
    values = read_param_pck(data)
    assert values["MPC_XY_CRUISE"] == 3.5 and values == pytest.approx(listed_values(b), rel=1e-7)
    # the only entry with a default after its value: the one changed
    at = data.index(b"_CRUISE") + len(b"_CRUISE")
    assert struct.unpack_from("<ff", data, at) == (3.5, 5.0)


def test_list_directory_shows_the_param_file_with_its_size():
    c = Client(Bench())
    (root,) = c.request(ftp.LIST_DIRECTORY, b"/")
    assert root.data[:root.size] == b"D@PARAM\0"
    (param_dir,) = c.request(ftp.LIST_DIRECTORY, b"@PARAM")
    entry = param_dir.data[:param_dir.size].rstrip(b"\0").decode()
    (opened,) = c.request(ftp.OPEN_FILE_RO, PARAM_PCK)
    assert entry == f"Fparam.pck\t{struct.unpack('<I', opened.data[:4])[0]}"
    assert c.nak(ftp.LIST_DIRECTORY, b"@PARAM", offset=1) == ftp.ERR_EOF
    assert c.nak(ftp.LIST_DIRECTORY, b"/fs/microsd") == ftp.ERR_FILE_NOT_FOUND


def test_bad_requests_get_px4s_naks_and_change_nothing():
    b = Bench()
    c = Client(b)
    assert c.nak(ftp.OPEN_FILE_RO, b"/fs/microsd/params") == ftp.ERR_FILE_NOT_FOUND
    assert c.nak(ftp.READ_FILE, session=0) == ftp.ERR_INVALID_SESSION                  # nothing open
    assert c.nak(ftp.TERMINATE_SESSION, session=0) == ftp.ERR_INVALID_SESSION
    c.request(ftp.OPEN_FILE_RO, PARAM_PCK)
    assert c.nak(ftp.OPEN_FILE_RO, PARAM_PCK) == ftp.ERR_NO_SESSIONS                    # PX4 has one session
    assert c.nak(ftp.READ_FILE, session=3) == ftp.ERR_INVALID_SESSION                   # a wrong session
    assert c.nak(ftp.BURST_READ_FILE, session=0, size=ftp.DATA_BYTES + 1) == ftp.ERR_INVALID_DATA_SIZE
    assert c.nak(99) == ftp.ERR_UNKNOWN_COMMAND
    assert c.nak(ftp.CREATE_FILE, b"x.txt") == ftp.ERR_FILE_PROTECTED
    (still,) = c.request(ftp.READ_FILE, session=0, offset=0)                              # the session is intact
    assert still.opcode == ftp.ACK and struct.unpack_from("<H", still.data) == (0x671B,)
    (reset,) = c.request(ftp.RESET_SESSIONS)
    assert reset.opcode == ftp.ACK and c.nak(ftp.READ_FILE, session=0) == ftp.ERR_INVALID_SESSION
    assert b.autopilot.handler_errors == 0


def test_a_request_sent_again_gets_its_reply_again_and_acks_get_no_answer():
    c = Client(Bench())
    (opened,) = c.request(ftp.OPEN_FILE_RO, PARAM_PCK)
    c.seq = opened.seq - 2                            # the same request (its seq) again: its ACK was lost
    (again,) = c.request(ftp.OPEN_FILE_RO, PARAM_PCK)
    assert again == opened
    (closed,) = c.request(ftp.TERMINATE_SESSION)
    c.seq = closed.seq - 2          # that seq again with another opcode: a new request (MAVProxy numbers each
    (reopened,) = c.request(ftp.OPEN_FILE_RO, PARAM_PCK)   # session from 0), answered afresh
    assert (reopened.opcode, reopened.req_opcode) == (ftp.ACK, ftp.OPEN_FILE_RO)
    assert c.request(ftp.ACK) == [] and c.request(ftp.NAK) == []
