"""Bad packets: the kinds the wire's parser (``framing.Parser``) drops and counts, and how they are told.

* ``kind_of(reason)``: the kind (one of KINDS) of a packet pymavlink could not decode, from its reason text.
* ``describe(by_kind)``: the counts by kind as one line, in KINDS order.
* ``is_whole(x)``: a float field that must carry an integer (a command's item index, a mode number) does.

Counting rule (``framing.Parser``): a stretch of bytes between two good packets of one datagram that
does not decode counts once, whatever pymavlink made of it (a corrupted packet whose remains look like
more junk is one bad packet, not three). Pure: reasons and counts in, kinds and texts out.
"""

from __future__ import annotations

import math

# Kinds of bad packets, as counted and reported
JUNK = "junk"                  # bytes that start no packet (no MAVLink start marker)
BAD_CRC = "bad CRC"
BAD_LENGTH = "bad length"      # payload longer than the message, or a MAVLink 1 payload shorter than it
TRUNCATED = "truncated"        # the datagram ends inside a packet
UNKNOWN_ID = "unknown id"      # a message id outside the common dialect (its CRC cannot be checked)
BAD_FLAGS = "bad flags"        # MAVLink 2 incompat_flags other than SIGNED
BAD_SIGNATURE = "bad signature"
MALFORMED = "malformed"        # any other decoding failure
HANDLER_ERROR = "handler error"  # decoded, but answering it failed (a bug: the console shows the traceback)
KINDS = (JUNK, BAD_CRC, BAD_LENGTH, TRUNCATED, UNKNOWN_ID, BAD_FLAGS, BAD_SIGNATURE, MALFORMED, HANDLER_ERROR)


def kind_of(reason: str) -> str:
    """The kind of a ``MAVLink_bad_data`` from pymavlink's reason text."""
    text = reason.lower()
    if "prefix" in text:
        return JUNK
    if "crc" in text:
        return BAD_CRC
    if "signature" in text:
        return BAD_SIGNATURE
    if "incompat" in text:
        return BAD_FLAGS
    if "length" in text:
        return BAD_LENGTH
    return MALFORMED


def describe(by_kind: dict[str, int]) -> str:
    """'bad CRC 3, junk 2' in KINDS order, kinds with zero left out."""
    return ", ".join(f"{k} {by_kind[k]}" for k in KINDS if by_kind.get(k))


def is_whole(x: float) -> bool:
    """``x`` is a finite float holding an integer (a command's float param that stands for an index or a
    number: NaN and infinity are not, and ``round`` of them would raise)."""
    return math.isfinite(x) and x == round(x)
