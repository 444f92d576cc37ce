"""Facts of the wire that more than one side relies on, each written once.

Where pymavlink's ``mavutil`` or its dialect already has a fact (message ids, enum values, PX4 mode
numbers), that is the source and this module names it; what is ours (the run marker, the reset
command) is defined here.
"""

from __future__ import annotations

import re

from pymavlink.dialects.v20 import common as mavlink

STATUSTEXT_CHARS = 50   # STATUSTEXT.text is char[50]; longer texts go out as chunks (id, chunk_seq)

# tilt-gcs marks in its log when a run's reference started: a STATUSTEXT of its own, ignored by the vehicle
MARKER_PATTERN = re.compile(r"tilt-gcs t0 (\d+) ms run (\S*)$")


def statustext_text(value) -> str:
    """A MAVLink char[] field as text: bytes decoded as UTF-8 ('replace'), cut at the first NUL."""
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    return value.split("\0", 1)[0]


def marker(run_name: str, t0_ms: int):
    """A STATUSTEXT from the ground station that records in its log when the run's reference started
    (the vehicle ignores it; ``report`` reads it back with ``read_marker``)."""
    text = f"tilt-gcs t0 {int(t0_ms)} ms run {run_name}"[:STATUSTEXT_CHARS]
    return mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, text.encode(), 0, 0)


def read_marker(text: str) -> tuple[int, str, bool] | None:
    """(t0_ms, run name, whether the name was cut short) of a ``marker`` text, else None."""
    m = MARKER_PATTERN.match(text)
    return (int(m.group(1)), m.group(2), len(text) >= STATUSTEXT_CHARS) if m else None
