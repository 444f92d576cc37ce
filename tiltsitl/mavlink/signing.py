"""MAVLink 2 message signing, over pymavlink's implementation, for ``tiltsitl serve`` and ``tilt-gcs``.

The key: a key file holds a passphrase (one line); the 32-byte secret key is SHA-256(passphrase),
exactly as MAVProxy's signing module makes it (``signing key PASSPHRASE``), so one passphrase serves
the vehicle, tilt-gcs and MAVProxy. ``tiltsitl signing-key FILE`` (``mavlink/cli.py``) writes a new one (mode 0600) and
prints how to hand it to each.

``Signing`` is one signing state (pymavlink's ``MAVLinkSigning``) shared by every link of a program:
``attach(mav)`` gives it to a pymavlink ``MAVLink`` object, which then signs everything it packs (one
link id; one timestamp, in 10 us since 2015, that never goes backwards and that ``tick`` keeps up
with the wall clock) and checks what it parses. A packet that is not correctly signed is dropped by
the parser (pymavlink's "Invalid signature") and counted here by why:

* ``unsigned``: no signature (MAVLink 1 included);
* ``bad signature``: the signature does not match the key;
* ``replayed``: correctly signed, but its timestamp is not newer than the last one accepted from
  that (link id, system, component), or it opens a new stream more than NEW_STREAM_WINDOW_S older
  than our clock (the MAVLink signing rule). The record is shared by all links, so a packet replayed
  to another endpoint or from another port is still a replay.

pymavlink records a packet's timestamp before it compares the signature, so one forged packet with a
far-future timestamp would lock the genuine sender out; ``attach`` wraps the check so that the
record is only kept for packets whose signature is right. A program restarted forgets its record:
packets up to NEW_STREAM_WINDOW_S old can be replayed to it once (inherent in MAVLink signing).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.mavlink.wire import SIGNATURE_BYTES

UNSIGNED, BAD_SIGNATURE, REPLAYED = "unsigned", "bad signature", "replayed"
REASONS = (UNSIGNED, BAD_SIGNATURE, REPLAYED)
EPOCH_2015_UNIX_S = 1420070400      # signing timestamps count from 2015-01-01 ...
TIMESTAMP_PER_S = 100_000           # ... in units of 10 us
NEW_STREAM_WINDOW_S = 60.0          # pymavlink's (and the MAVLink spec's) acceptance of a new stream
REPORT_PERIOD_S = 5.0               # dropped packets are reported at most this often (simulation time)
PASSPHRASE_BYTES = 16               # of randomness in a new passphrase (32 hex digits)
MIN_PASSPHRASE_CHARS = 8


class SigningError(ValueError):
    """A key file that cannot be used; the text says why."""


def passphrase_to_key(passphrase: str) -> bytes:
    """The 32-byte secret key of a passphrase: SHA-256 of its ASCII bytes (MAVProxy's passphrase_to_key)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def check_passphrase(passphrase: str, where: str = "passphrase") -> str:
    """``passphrase`` if MAVProxy can take it as one word (printable ASCII, no blanks), else SigningError."""
    if not passphrase:
        raise SigningError(f"{where}: empty; expected one line with the passphrase")
    if not (passphrase.isascii() and passphrase.isprintable()) or any(c.isspace() for c in passphrase):
        raise SigningError(f"{where}: the passphrase must be printable ASCII without blanks "
                           "(MAVProxy's `signing key` takes one word)")
    if len(passphrase) < MIN_PASSPHRASE_CHARS:
        raise SigningError(f"{where}: the passphrase needs at least {MIN_PASSPHRASE_CHARS} characters")
    return passphrase


def read_passphrase(path: str | Path) -> str:
    """The passphrase in key file ``path`` (its first line, blanks around it ignored). SigningError."""
    try:
        text = Path(path).read_text(encoding="ascii")
    except UnicodeDecodeError:
        raise SigningError(f"signing key {path}: not ASCII text; expected one line with the passphrase") from None
    except OSError as e:
        raise SigningError(f"signing key {path}: {e.strerror}") from None
    lines = text.strip().splitlines()
    return check_passphrase(lines[0].strip() if lines else "", f"signing key {path}")


def write_key_file(path: str | Path, passphrase: str, overwrite: bool = False) -> None:
    """Write ``passphrase`` to ``path``, readable by its owner only. OSError (FileExistsError unless
    ``overwrite``)."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    fd = os.open(path, flags, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(passphrase + "\n")
    os.chmod(path, 0o600)


def timestamp_of(unix_s: float) -> int:
    """The signing timestamp of a Unix time."""
    return int((max(unix_s, EPOCH_2015_UNIX_S) - EPOCH_2015_UNIX_S) * TIMESTAMP_PER_S)


class Signing:
    """The signing state of one program: sign what is sent, check what arrives, count what is dropped."""

    def __init__(self, passphrase: str, unix_s: float, link_id: int = 0):
        self.state = mavlink.MAVLinkSigning()
        self.state.secret_key = passphrase_to_key(check_passphrase(passphrase))
        self.state.sign_outgoing = True
        self.state.link_id = link_id
        self.state.timestamp = timestamp_of(unix_s)
        self.state.allow_unsigned_callback = self._refuse
        self.dropped = {reason: 0 for reason in REASONS}
        self.peer = None                    # the sender of what is being parsed (the shell sets it)
        self.last_peer = None               # ... of the latest dropped packet
        self._why: str | None = None        # the reason of the check that just failed
        self._reported_total = 0
        self._reported_s = -math.inf

    @classmethod
    def from_file(cls, path: str | Path, unix_s: float, link_id: int = 0) -> "Signing":
        return cls(read_passphrase(path), unix_s, link_id)

    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    def attach(self, mav) -> None:
        """Sign what ``mav`` (a pymavlink MAVLink object) packs; drop what it parses unless correctly signed."""
        mav.signing = self.state
        mav.check_signature = functools.partial(self._check, mav)

    def tick(self, unix_s: float) -> None:
        """Keep the timestamp at least the wall clock's (receivers accept a new stream only if it is
        at most a minute behind theirs)."""
        self.state.timestamp = max(self.state.timestamp, timestamp_of(unix_s))

    def _check(self, mav, msgbuf, src_system: int, src_component: int) -> bool:
        """pymavlink's check, classified, the replay record kept only for a right signature."""
        records = self.state.stream_timestamps
        key = (msgbuf[-SIGNATURE_BYTES], src_system, src_component)
        before = records.get(key)
        timestamp = int.from_bytes(bytes(msgbuf[-SIGNATURE_BYTES + 1:-6]), "little")
        if type(mav).check_signature(mav, msgbuf, src_system, src_component):
            return True
        if before is None:
            records.pop(key, None)
            stale = timestamp + NEW_STREAM_WINDOW_S * TIMESTAMP_PER_S < self.state.timestamp
        else:
            records[key] = before
            stale = timestamp <= before
        self._why = REPLAYED if stale else BAD_SIGNATURE
        return False

    def _refuse(self, mav, msg_id: int) -> bool:
        """pymavlink asks whether to take a packet that is not correctly signed: never; count why."""
        why, self._why = self._why or UNSIGNED, None
        self.dropped[why] += 1
        self.last_peer = self.peer
        return False

    def report(self, time_s: float) -> str | None:
        """A summary of the packets dropped since the last one, when there are new ones and the last
        summary is REPORT_PERIOD_S old (the first drop is reported at once)."""
        total = self.total_dropped
        if total == self._reported_total or time_s - self._reported_s < REPORT_PERIOD_S:
            return None
        new = total - self._reported_total
        self._reported_total, self._reported_s = total, time_s
        peer = f"; latest from {self.last_peer[0]}:{self.last_peer[1]}" if isinstance(self.last_peer, tuple) else ""
        return f"Signing: dropped {new} packets not correctly signed ({total} in all: {self.describe()}){peer}"

    def describe(self) -> str:
        """'unsigned 3, replayed 1': the drops by reason, reasons without any left out."""
        return ", ".join(f"{reason} {n}" for reason, n in self.dropped.items() if n) or "none"
