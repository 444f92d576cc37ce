"""What a serving process does around its loop (``server.Shell``): run until a signal asks it to stop,
then close its sockets and its log."""

from __future__ import annotations

import signal
import sys
from typing import Callable, Protocol

from tiltsitl.mavlink.endpoint import Endpoint
from tiltsitl.telemetry.tlog import TlogError, TlogWriter

READY_LINE = "Ctrl-C or SIGTERM stops"   # a banner's last line, printed once every socket is open


class Loop(Protocol):
    def run(self) -> None: ...
    def request_stop(self, *_signal) -> None: ...
    def close(self) -> None: ...
    def summary(self) -> str: ...


def run_until_signal(loop: Loop, ready: Callable[[], None] = lambda: None) -> None:
    """``loop.run()`` until SIGINT or SIGTERM asks it to stop (the handlers are put back after), then
    ``loop.close()`` and its summary on the console, however it ended. ``ready()`` (the banner, whose last
    line is READY_LINE) runs once the handlers are in place: a launcher signals as soon as it reads that line,
    and a SIGTERM before them ended the process by the default action (exit -15, no summary)."""
    previous = {s: signal.signal(s, loop.request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        ready()
        loop.run()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        loop.close()
        print(loop.summary(), flush=True)


def close_links(endpoints: list[Endpoint], tlog: TlogWriter | None) -> None:
    """Close every socket, then the log (a log that cannot be finished says so on stderr)."""
    for ep in endpoints:
        ep.close()
    if tlog is not None:
        try:
            tlog.close()
        except TlogError as e:
            print(f"tiltsitl serve: error: {e}; the log ends before it", file=sys.stderr)
