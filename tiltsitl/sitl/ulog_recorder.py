"""The vehicle's own ULog in ``tiltsitl serve --ulog FILE.ulg``: what PX4's logger writes on the vehicle.

``UlogRecorder`` is a channel of the Autopilot (it is told what every link is told: STATUSTEXT becomes a
logged string with its severity as the log level, a PARAM_VALUE whose value changed a parameter change)
that sends nothing, plus ``sample(autopilot)``, which the serve loop calls after each step: the OUT row
and the vehicle's state are kept at the log's rate and framed in one vectorised pass
(``ulog.encode_samples``) at each flush (every FLUSH_INTERVAL_S of wall time: the file is whole and
readable after each). A write that fails stops the log, never the flight: the console and a STATUSTEXT
say so once, and the file keeps every message written before.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import OUT
from tiltsitl.base.params import PARAMS
from tiltsitl.mavlink.wire import STATUSTEXT_CHARS, statustext_text
from tiltsitl.sitl.protocol.channel import Channel
from tiltsitl.telemetry import ulog

ROWS_AT_ONCE = 64        # the buffer of samples grows by this many rows


def path_for(path: str | Path, system_id: int, count: int) -> Path:
    """The file of vehicle ``system_id``: ``path`` itself for one vehicle, FILE-<system id>.ulg in a swarm."""
    p = Path(path)
    return p if count <= 1 else p.with_name(f"{p.stem}-{system_id}{p.suffix or '.ulg'}")


class UlogRecorder(Channel):
    """One vehicle's .ulg (see the module). ``failed``: why it stopped (None while it records)."""

    def __init__(self, path: str | Path, store, fleet):
        system_id = int(store.get("MAV_SYS_ID"))
        super().__init__(f"ulog {path}", {}, system_id)
        self.path = Path(path)
        self.store = store
        af = fleet.airframe
        battery = bool(store.get("SIM_BAT_ENABLE"))
        self.ctx = ulog.Context.of(af, system_id=system_id, battery=battery,
                                   sensors=bool(store.get("SIM_SENS_PRESET")))
        self.topics = ulog.topics_of(self.ctx)
        self._next_due_s = [0.0] * len(self.topics)
        self._rows = np.empty((ROWS_AT_ONCE, OUT.size))
        self._status = np.empty((ROWS_AT_ONCE, ulog.STATUS.size))
        self._n = 0
        self._next_sample_s = 0.0
        self._params = {p.name: float(store.get(p.name)) for p in PARAMS}
        self._autopilot = None
        self._open: tuple[int, int, list[str]] | None = None   # a long STATUSTEXT's chunks so far: id, severity, texts
        self.failed: str | None = None
        self.writer: ulog.UlogWriter | None = None
        try:
            self.writer = ulog.UlogWriter(self.path)
            infos = ulog.default_infos(self.ctx, af.name, time.time())   # the wall clock at the start, as PX4's GPS time
            self.writer.write(ulog.definitions(self.topics, infos, self._params, round(fleet.t * 1e6)))
            self.writer.flush()
        except ulog.UlogError as e:
            self._fail(e)

    # --- what every link is told -------------------------------------------------------------------------

    def send(self, msg) -> None:
        if self.failed is not None:
            return
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            self._statustext(msg)
        elif kind == "PARAM_VALUE":
            name = statustext_text(msg.param_id)
            if name in self._params and float(self.store.get(name)) != self._params[name]:
                self._params[name] = float(self.store.get(name))
                self._encode()   # the rows before it: the change carries the time of the last of them (pyulog)
                self.writer.write(ulog.parameter(name, self._params[name]))

    def _statustext(self, msg) -> None:
        """One logged string per text: the chunks of a long one (MAVLink 2: one id, sent one after the
        other) joined, the last being the one shorter than a STATUSTEXT (or the next text, or a flush)."""
        text = statustext_text(msg.text)
        if msg.id and self._open is not None and self._open[0] == msg.id:
            self._open[2].append(text)
        else:
            self._close_text()
            self._open = (msg.id, msg.severity, [text])
        if not msg.id or len(text) < STATUSTEXT_CHARS:
            self._close_text()

    def _close_text(self) -> None:
        if self._open is not None:
            _, severity, parts = self._open
            self._open = None
            self.writer.write(ulog.logged_string(severity, self._now_us(), "".join(parts)))

    def _now_us(self) -> int:
        return round(self._autopilot.time_s * 1e6) if self._autopilot is not None else 0

    # --- the serve loop's hook ---------------------------------------------------------------------------

    @property
    def next_sample_s(self) -> float:
        """The OUT-row time of the next row the log keeps (the serve loop steps no further before it;
        inf once the log stopped)."""
        return math.inf if self.failed is not None else self._next_sample_s

    def sample(self, autopilot) -> None:
        """Keep the OUT row of ``autopilot``'s vehicle if the log's rate is due; flush when due."""
        if self.failed is not None:
            if self._autopilot is None:   # it failed before the vehicle could say so: now it can
                self._autopilot = autopilot
                self._tell()
            return
        self._autopilot = autopilot
        out = autopilot.fleet.out[0]
        t = float(out[OUT.time_s])
        if t + 1e-9 >= self._next_sample_s:
            self._next_sample_s = (np.floor(t * ulog.LOG_RATE_HZ + 1e-6) + 1.0) / ulog.LOG_RATE_HZ
            if self._n == len(self._rows):
                self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
                self._status = np.concatenate([self._status, np.empty_like(self._status)])
            self._rows[self._n] = out
            self._status[self._n] = self._state(autopilot)
            self._n += 1
        try:
            if self.writer.due():
                self._encode()
                self.writer.write(ulog.sync())
                self.writer.flush()
        except ulog.UlogError as e:
            self._fail(e)

    def _state(self, autopilot) -> np.ndarray:
        v = autopilot.vehicle
        s = np.full(ulog.STATUS.size, np.nan)
        s[ulog.STATUS.armed] = 1.0 if v.armed else 0.0
        s[ulog.STATUS.nav_state] = ulog.NAV_STATE.get(v.mode, ulog.NAV_STATE_UNKNOWN)
        s[ulog.STATUS.landed] = 1.0 if v.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND else 0.0
        b = v.battery.state
        s[ulog.STATUS.battery_voltage_v] = b.voltage_v
        s[ulog.STATUS.battery_current_a] = np.nan if b.current_a is None else b.current_a
        s[ulog.STATUS.battery_remaining] = b.soc
        s[ulog.STATUS.battery_discharged_mah] = np.nan if b.consumed_mah is None else b.consumed_mah
        return s

    def _encode(self) -> None:
        self._close_text()
        if self._n:
            ctx = dataclasses.replace(self.ctx, home=self._autopilot.home)   # the home of now (SIM_HOME_*)
            self.writer.write(ulog.encode_samples(self.topics, self._rows[:self._n], self._status[:self._n], ctx,
                                                  self._next_due_s))
            self._n = 0

    def _fail(self, e: ulog.UlogError) -> None:
        """Stop logging, fly on, say so once (console and STATUSTEXT: the cause in the 50 characters of one)."""
        error = self.failed = str(e)
        self._reason = getattr(e.__cause__, "strerror", None) or error   # the system's words: "No space left on device"
        if self.writer is not None:
            try:
                self.writer.close()   # what is pending is dropped with the failed flush; the file is whole
            except ulog.UlogError:
                pass
        print(f"tiltsitl serve: error: {error}; flying on without the ULog", file=sys.stderr, flush=True)
        if self._autopilot is not None:
            self._tell()

    def _tell(self) -> None:
        self._autopilot.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"ULog stopped: {self._reason}")

    def close(self) -> None:
        if self.failed is not None or self.writer is None:
            return
        try:
            self._encode()
            self.writer.close()
        except ulog.UlogError as e:
            self._fail(e)
