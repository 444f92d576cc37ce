"""Hostile wire: what the SITL does with traffic it cannot use, and how it says so.

* ``kind_of(reason)``: the kind (one of KINDS) of a packet pymavlink could not decode, from its reason text.
* ``LinkHealth``: totals of good and bad packets sampled in simulation time -> SYS_STATUS
  ``drop_rate_comm`` (the share of bad packets over the last DROP_WINDOW_S, in 0.01 %) and a console
  summary at most once per SUMMARY_PERIOD_S while bad packets or refused setpoints keep arriving.
* ``Throttle``: at most one report per key and period and at most ``burst`` per period in all, counting
  what it held back, so that a flood of bad setpoints does not become a flood of STATUSTEXTs.

Counting rule (``link.Parser``): a stretch of bytes between two good packets of one datagram that
does not decode counts once, whatever pymavlink made of it (a corrupted packet whose remains look like
more junk is one bad packet, not three). Pure: totals and times in, numbers and texts out.
"""

from __future__ import annotations

import math
from collections import deque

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

DROP_WINDOW_S = 5.0       # drop_rate_comm: share of bad packets over this much simulation time
SAMPLE_PERIOD_S = 0.5     # totals are sampled this often (simulation time)
SUMMARY_PERIOD_S = 5.0    # the console summary at most this often (simulation time)
CENTI_PERCENT = 10_000    # drop_rate_comm of 100 %
MAX_THROTTLE_KEYS = 64    # keys a Throttle remembers; the longest quiet one is forgotten beyond this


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


class LinkHealth:
    """Good and bad packet totals of all links, sampled every SAMPLE_PERIOD_S of simulation time.
    Call ``due(t)`` every step and ``sample(...)`` when it is true (the totals are only summed then)."""

    def __init__(self):
        self._samples: deque[tuple[float, int, int]] = deque()   # (time_s, good total, bad total)
        self._next_sample_s = -math.inf
        self._last_summary: tuple[float, int, dict[str, int], int, int, int] | None = None
        self.drop_rate_comm = 0

    def due(self, time_s: float) -> bool:
        return time_s >= self._next_sample_s

    def sample(self, time_s: float, good: int, bad: int, bad_by_kind: dict[str, int],
               refused: int = 0, held: int = 0) -> str | None:
        """Record the totals at ``time_s`` (bad: what SYS_STATUS errors_comm reports; refused:
        setpoints refused; held: STATUSTEXTs held back); returns a console summary when one is due."""
        self._next_sample_s = time_s + SAMPLE_PERIOD_S
        samples = self._samples
        samples.append((time_s, good, bad))
        while len(samples) > 2 and samples[1][0] <= time_s - DROP_WINDOW_S:
            samples.popleft()
        _, good0, bad0 = samples[0]
        d_good, d_bad = good - good0, bad - bad0
        self.drop_rate_comm = round(CENTI_PERCENT * d_bad / (d_good + d_bad)) if d_bad > 0 else 0
        return self._summary(time_s, good, bad, dict(bad_by_kind), refused, held)

    def _summary(self, time_s: float, good: int, bad: int, by_kind: dict[str, int], refused: int,
                 held: int) -> str | None:
        last = self._last_summary
        if last is None:
            self._last_summary = (time_s, good, by_kind, bad, refused, held)
            return None
        t0, good0, kinds0, bad0, refused0, held0 = last
        if time_s - t0 < SUMMARY_PERIOD_S - 1e-9:
            return None
        self._last_summary = (time_s, good, by_kind, bad, refused, held)
        if bad == bad0 and refused == refused0 and held == held0:
            return None
        new = {k: by_kind.get(k, 0) - kinds0.get(k, 0) for k in KINDS}
        parts = []
        if bad > bad0:
            kinds = describe(new)
            parts.append(f"dropped {bad - bad0} bad packets" + (f" ({kinds})" if kinds else ""))
        if refused > refused0:
            parts.append(f"rejected {refused - refused0} setpoints")
        if held > held0:
            parts.append(f"held back {held - held0} repeated STATUSTEXTs")
        return (f"link: {'; '.join(parts)} in the last {time_s - t0:.1f} s, {good - good0} good packets; "
                f"{bad} bad in all (SYS_STATUS errors_comm), drop rate {self.drop_rate_comm / 100:.2f} %")


class Throttle:
    """``allow(key, t)`` -> None (hold this report back) or the number of reports of that key held
    back since the last one that went out. Per key at most one per ``period_s``; in all at most
    ``burst`` per ``period_s``."""

    def __init__(self, period_s: float, burst: int = 4):
        self.period_s = period_s
        self.burst = burst
        self._last: dict[object, float] = {}
        self._held: dict[object, int] = {}
        self._recent: deque[float] = deque()

    def allow(self, key, time_s: float) -> int | None:
        recent = self._recent
        while recent and recent[0] <= time_s - self.period_s:
            recent.popleft()
        last = self._last.get(key)
        if (last is not None and time_s - last < self.period_s) or len(recent) >= self.burst:
            if key in self._held or len(self._held) < MAX_THROTTLE_KEYS:
                self._held[key] = self._held.get(key, 0) + 1
            return None
        self._last.pop(key, None)
        self._last[key] = time_s          # most recent last
        if len(self._last) > MAX_THROTTLE_KEYS:
            self._last.pop(next(iter(self._last)))
        recent.append(time_s)
        return self._held.pop(key, 0)
