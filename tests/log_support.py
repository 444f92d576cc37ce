"""Log files for the log-download tests: a log directory laid out as PX4 SITL's rootfs ``log/`` holding
known bytes (sizes that are and are not multiples of LOG_DATA's 90 bytes, an empty file, one larger than
PX4's burst and one of many bursts), and LOG_DATA put together again."""

from __future__ import annotations

import os
import random
from pathlib import Path

from tiltsitl.sitl.protocol.logs import LOG_DATA_BYTES, LOG_DATA_COUNTED, MAX_BYTES_BURST

BURST_PACKETS = -(-MAX_BYTES_BURST // LOG_DATA_COUNTED)   # LOG_DATA in one of PX4's bursts: 2149

# (path under the log directory, size in bytes, mtime in s since 1970), in the order the logs are listed
LOGS = (
    ("2026-01-02/03_04_05.ulg", 30_001, 1_767_323_045),   # three of MAVSDK's 11 520-byte chunks, the last short
    ("2026-01-02/04_00_00.ulg", 91, 1_767_326_400),       # one packet and one byte
    ("2026-01-03/05_00_00.ulg", 0, 1_767_416_400),        # empty
    ("2026-01-03/06_00_00.ulg", 90, 1_767_420_000),       # one whole packet
    ("2026-01-04/07_00_00.ulg", BURST_PACKETS * LOG_DATA_BYTES + 1234, 1_767_510_000),   # more than a burst
    ("2026-01-04/08_00_00.ulg", 8 * BURST_PACKETS * LOG_DATA_BYTES + 17, 1_767_513_600),  # eight bursts and more
)
BIG, HUGE = 4, 5   # the ids of the logs of one burst and more, and of eight
STRAY = "stray.ulg"   # directly in the log directory: PX4 does not list it


def content(index: int, size: int) -> bytes:
    return random.Random(index).randbytes(size)


def make_log_dir(root: Path) -> list[tuple[Path, bytes]]:
    """The LOGS under ``root`` (plus a stray file and a symbolic link, neither listed): [(path, bytes)]
    in id order."""
    out = []
    for i, (name, size, mtime) in enumerate(LOGS):
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content(i, size))
        os.utime(path, (mtime, mtime))
        out.append((path, content(i, size)))
    (root / STRAY).write_bytes(b"not in a day's directory")
    link = root / "2026-01-04" / "link.ulg"
    if not link.is_symlink():
        link.symlink_to(out[0][0])
    return out


def assemble(msgs) -> bytes:
    """The bytes of LOG_DATA messages, put at their offsets (all of one log)."""
    data = bytearray()
    for m in msgs:
        end = m.ofs + m.count
        data.extend(b"\0" * max(0, end - len(data)))
        data[m.ofs:end] = bytes(m.data[:m.count])
    return bytes(data)
