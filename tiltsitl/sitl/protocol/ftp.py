"""MAVFTP (FILE_TRANSFER_PROTOCOL) as PX4 serves it (src/modules/mavlink/mavlink_ftp.cpp), over a read-only
tree of files made on request: ``@PARAM/param.pck``, the parameters in the packed format
(``params.packed``). Pure request -> replies: ``FtpServer.handle(payload)`` takes the 251 payload bytes
of a request and returns the payloads of the answers.

PX4's rules: one session; a reply's sequence number is the request's + 1; OpenFileRO while a
session is open NAKs NoSessionsAvailable, a missing file FileNotFound; ReadFile and TerminateSession on
no session or another id NAK InvalidSession, a read at or beyond the end EOF; a request whose size
exceeds the 239 data bytes NAKs InvalidDataSize; an unknown opcode UnknownCommand; a request sent again
(its sequence number one below the last reply's, its session and opcode the same) gets that reply again. BurstReadFile streams the file
from the offset to its end in ACKs of 239 bytes, the last one with burst_complete. Writes are refused as
on a read-only file system (FileProtected).

The session's id is the one the OpenFileRO asked with (the server assigns it; the clients read it from
the ACK): 0 from QGroundControl and MAVSDK, as PX4 always assigns, and MAVProxy's own numbers, which it
routes its replies by (with PX4's 0 its download would time out and fall back to the PARAM protocol).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, replace
from typing import Callable

PAYLOAD_BYTES = 251
HEADER = struct.Struct("<HBBBBBBI")        # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
DATA_BYTES = PAYLOAD_BYTES - HEADER.size   # 239, PX4's kMaxDataLength
SEQ_MOD = 1 << 16

# opcodes (MAVLink FTP spec; PX4 mavlink_ftp.h)
NONE, TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE = 0, 1, 2, 3, 4, 5
CREATE_FILE, WRITE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY, OPEN_FILE_WO = 6, 7, 8, 9, 10, 11
TRUNCATE_FILE, RENAME, CALC_FILE_CRC32, BURST_READ_FILE = 12, 13, 14, 15
ACK, NAK = 128, 129
WRITES = frozenset({CREATE_FILE, WRITE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY, OPEN_FILE_WO,
                    TRUNCATE_FILE, RENAME})
# NAK error codes
ERR_FAIL, ERR_FAIL_ERRNO, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION, ERR_NO_SESSIONS = 1, 2, 3, 4, 5
ERR_EOF, ERR_UNKNOWN_COMMAND, ERR_FILE_EXISTS, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 6, 7, 8, 9, 10

PARAM_DIR, PARAM_FILE = "@PARAM", "param.pck"
SMALL_REPLY_BYTES = 4   # PX4 keeps replies this small for a request sent again


@dataclass(frozen=True)
class Payload:
    """The header and data of one MAVFTP payload."""
    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int = 0
    burst_complete: int = 0
    offset: int = 0
    data: bytes = b""

    @classmethod
    def decode(cls, raw: bytes) -> "Payload":
        raw = bytes(raw).ljust(PAYLOAD_BYTES, b"\0")
        seq, session, opcode, size, req_opcode, burst, _pad, offset = HEADER.unpack_from(raw)
        return cls(seq, session, opcode, size, req_opcode, burst, offset, raw[HEADER.size:])

    def encode(self) -> bytes:
        head = HEADER.pack(self.seq % SEQ_MOD, self.session, self.opcode, self.size, self.req_opcode,
                           self.burst_complete, 0, self.offset)
        return (head + self.data[:DATA_BYTES]).ljust(PAYLOAD_BYTES, b"\0")

    def text(self) -> str:
        """The data as a path (``size`` bytes, cut at a NUL)."""
        return self.data[:self.size].split(b"\0", 1)[0].decode("utf-8", "replace")


class FtpError(Exception):
    def __init__(self, code: int):
        super().__init__(code)
        self.code = code


@dataclass
class Session:
    id: int
    content: bytes


def split_path(path: str) -> tuple[str, dict[str, str]]:
    """(the path without leading or trailing slashes, its ?query as a dict): MAVProxy asks for
    ``@PARAM/param.pck?withdefaults=1``."""
    path, _, query = path.partition("?")
    options = dict(part.partition("=")[::2] for part in query.split("&") if part)
    return path.strip("/"), options


class FtpServer:
    """One vehicle's MAVFTP server. ``param_file(with_defaults)`` makes ``@PARAM/param.pck`` when it is
    opened (a snapshot of the values then)."""

    def __init__(self, param_file: Callable[[bool], bytes]):
        self._param_file = param_file
        self._session: Session | None = None
        # the last request answered by one small reply (seq, session, opcode) and that reply; PX4 matches the seq
        # alone, the session and opcode too keep a client that numbers each session from 0 (MAVProxy) apart
        self._last: tuple[tuple[int, int, int], bytes] | None = None

    def handle(self, raw: bytes) -> list[bytes]:
        """The payloads answering one request payload (none for an ACK or NAK sent to us)."""
        req = Payload.decode(raw)
        if req.opcode in (ACK, NAK):
            return []
        key = (req.seq, req.session, req.opcode)
        if self._last is not None and self._last[0] == key:   # sent again: its reply was lost
            return [self._last[1]]
        try:
            if req.size > DATA_BYTES:
                raise FtpError(ERR_INVALID_DATA_SIZE)
            answers = self._work(req)
        except FtpError as e:
            answers = [self._reply(req, NAK, bytes([e.code]))]
        if len(answers) == 1 and Payload.decode(answers[0]).size <= SMALL_REPLY_BYTES:
            self._last = (key, answers[0])
        else:
            self._last = None
        return answers

    # --- the operations -------------------------------------------------------------------------

    def _work(self, req: Payload) -> list[bytes]:
        if req.opcode == NONE:
            return [self._reply(req, ACK)]
        if req.opcode == TERMINATE_SESSION:
            self._check_session(req)
            self._session = None
            return [self._reply(req, ACK)]
        if req.opcode == RESET_SESSIONS:
            self._session = None
            return [self._reply(req, ACK)]
        if req.opcode == LIST_DIRECTORY:
            return [self._reply(req, ACK, self._list(req))]
        if req.opcode == OPEN_FILE_RO:
            if self._session is not None:
                raise FtpError(ERR_NO_SESSIONS)
            self._session = Session(req.session, self._open(req.text()))
            return [self._reply(req, ACK, struct.pack("<I", len(self._session.content)))]
        if req.opcode == READ_FILE:
            content = self._check_session(req)
            if req.offset >= len(content):
                raise FtpError(ERR_EOF)
            return [self._reply(req, ACK, content[req.offset:req.offset + DATA_BYTES], offset=req.offset)]
        if req.opcode == BURST_READ_FILE:
            return self._burst(req, self._check_session(req))
        if req.opcode == CALC_FILE_CRC32:
            return [self._reply(req, ACK, struct.pack("<I", zlib.crc32(self._open(req.text()))))]
        if req.opcode in WRITES:
            raise FtpError(ERR_FILE_PROTECTED)
        raise FtpError(ERR_UNKNOWN_COMMAND)

    def _check_session(self, req: Payload) -> bytes:
        if self._session is None or req.session != self._session.id:
            raise FtpError(ERR_INVALID_SESSION)
        return self._session.content

    def _open(self, path: str) -> bytes:
        name, options = split_path(path)
        if name != f"{PARAM_DIR}/{PARAM_FILE}":
            raise FtpError(ERR_FILE_NOT_FOUND)
        return self._param_file(options.get("withdefaults") == "1")

    def _list(self, req: Payload) -> bytes:
        """PX4's entries: "D<name>" or "F<name>\\t<size>", each NUL-terminated; ``offset`` entries skipped;
        an offset past the last entry is EOF."""
        name, _ = split_path(req.text())
        if name == "":
            entries = [f"D{PARAM_DIR}"]
        elif name == PARAM_DIR:
            entries = [f"F{PARAM_FILE}\t{len(self._param_file(False))}"]
        else:
            raise FtpError(ERR_FILE_NOT_FOUND)
        if req.offset >= len(entries):
            raise FtpError(ERR_EOF)
        return b"".join(e.encode() + b"\0" for e in entries[req.offset:])

    def _burst(self, req: Payload, content: bytes) -> list[bytes]:
        if req.offset >= len(content):
            raise FtpError(ERR_EOF)
        starts = range(req.offset, len(content), DATA_BYTES)
        return [Payload(req.seq + 1 + k, req.session, ACK, len(chunk := content[start:start + DATA_BYTES]),
                        BURST_READ_FILE,
                        int(start + DATA_BYTES >= len(content)), start, chunk).encode()
                for k, start in enumerate(starts)]

    @staticmethod
    def _reply(req: Payload, opcode: int, data: bytes = b"", **fields) -> bytes:
        return replace(req, seq=req.seq + 1, opcode=opcode, size=len(data), req_opcode=req.opcode,
                       burst_complete=0, data=data, **fields).encode()
