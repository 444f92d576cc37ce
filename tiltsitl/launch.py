"""``tiltsitl serve`` as a real process, started and stopped the one way the tests, the demo and the
bench all use: ``Sitl(*serve_args)``. It sits beside ``cli`` (it runs ``tiltsitl.cli``), above ``sitl``.

It runs ``python -m tiltsitl.cli serve ARGS`` (this interpreter, any working directory), reads its
console on a thread (kept in ``lines``, and copied line by line to ``console_path`` if given), waits
until the banner's last line says the sockets are open (``READY_LINE``, within ``start_timeout_s``),
and on ``stop()`` sends SIGTERM, waits ``stop_timeout_s``, kills it if it hangs, and returns its exit
code. Leaving the ``with`` block stops it and *checks* that code against ``expect_exit`` (0: a clean
stop after SIGTERM): a SITL that crashed, or printed a traceback on its way out, fails loudly instead
of passing unnoticed.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from tiltsitl.base.exitcodes import EXIT_OK
from tiltsitl.sitl.lifecycle import READY_LINE

START_TIMEOUT_S = 60.0   # the first start compiles the core (numba caches it on disk afterwards)
STOP_TIMEOUT_S = 10.0    # SIGTERM to exit: one loop turn, closing the log, the summary line
KILL_TIMEOUT_S = 30.0    # SIGKILL to gone, and the console's last lines read (only a loaded machine takes long)
POLL_S = 0.02
HOST = "127.0.0.1"
_SUMMARY = re.compile(r"stopped at t = ([\d.]+) s after ([\d.]+) s wall, speed x([\d.]+) \(asked x([\d.]+)\); "
                      r"(\d+) packets received")


class SitlError(RuntimeError):
    """The SITL did not start, did not stop, or exited with another code than expected."""


def free_udp_port(host: str = HOST) -> int:
    """A UDP port that nobody on ``host`` uses right now (the kernel's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class Sitl:
    """One ``tiltsitl serve`` process; a context manager (see the module's docstring)."""

    def __init__(self, *args: str, console_path: str | Path | None = None, expect_exit: int = EXIT_OK,
                 start_timeout_s: float = START_TIMEOUT_S, stop_timeout_s: float = STOP_TIMEOUT_S):
        self.args = ["serve", *args]
        self.console_path = None if console_path is None else Path(console_path)
        self.expect_exit = expect_exit
        self.start_timeout_s = start_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.lines: list[str] = []
        self.returncode: int | None = None
        self.killed = False      # stop() had to SIGKILL it
        self.proc: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None

    @property
    def ports(self) -> list[int]:
        """The UDP ports of its ``--endpoint`` arguments, in order."""
        return [int(a.rsplit(":", 1)[1]) for flag, a in zip(self.args, self.args[1:]) if flag == "--endpoint"]

    # --- start ------------------------------------------------------------------------------------

    def start(self) -> "Sitl":
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}   # every console line as it is printed
        self.proc = subprocess.Popen([sys.executable, "-m", "tiltsitl.cli", *self.args], stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1, env=env)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + self.start_timeout_s
        while not any(READY_LINE in line for line in self.lines):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                why = (f"exited with {self.proc.returncode}" if self.proc.poll() is not None
                       else f"was not ready within {self.start_timeout_s:g} s")
                self._halt()
                raise SitlError(f"tiltsitl {' '.join(self.args)} {why}:\n{self.console()}")
            time.sleep(POLL_S)
        return self

    def _read(self) -> None:
        out = open(self.console_path, "w") if self.console_path else None
        try:
            for line in self.proc.stdout:
                self.lines.append(line)
                if out:
                    out.write(line)
                    out.flush()
        finally:
            if out:
                out.close()

    # --- while it runs ----------------------------------------------------------------------------

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def console(self) -> str:
        return "".join(self.lines)

    def kill(self) -> int:
        """SIGKILL, as a crash or ``kill -9`` would end it (no handler runs); its exit code."""
        self.proc.kill()
        return self.stop()

    # --- stop -------------------------------------------------------------------------------------

    def stop(self) -> int:
        """SIGTERM (the SITL stops cleanly and prints its summary), SIGKILL if it has not exited within
        ``stop_timeout_s``; its exit code (negative: the signal that ended it). Again: the same code."""
        if self.returncode is None:
            self._halt()
        return self.returncode

    def _halt(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.killed = True
                self.proc.kill()
                self.proc.wait(timeout=KILL_TIMEOUT_S)
        self._reader.join(timeout=KILL_TIMEOUT_S)
        self.returncode = self.proc.returncode

    def check(self) -> None:
        """Raise SitlError unless it has stopped with ``expect_exit``, without needing SIGKILL."""
        if self.returncode is None:
            raise SitlError("check() before stop()")
        if self.killed:
            raise SitlError(f"tiltsitl serve did not stop within {self.stop_timeout_s:g} s of SIGTERM:\n"
                            + self.console())
        if self.returncode != self.expect_exit:
            raise SitlError(f"tiltsitl serve exited with {self.returncode}, expected {self.expect_exit}:\n"
                            + self.console())

    def __enter__(self) -> "Sitl":
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()
        if exc_type is None:   # an error already on its way out says more than the exit code
            self.check()

    # --- what it said when it stopped ---------------------------------------------------------------

    def summary(self) -> dict | None:
        """The closing summary line, parsed: sim_s, wall_s, achieved and asked speed, packets received."""
        m = _SUMMARY.search(self.console())
        if m is None:
            return None
        sim_s, wall_s, achieved, asked, packets = m.groups()
        return {"sim_s": float(sim_s), "wall_s": float(wall_s), "achieved_speed": float(achieved),
                "asked_speed": float(asked), "received_packets": int(packets)}
