"""``tilt-gcs`` command line: one subcommand per module, each module registering its own parser.

Exit codes: 0 ok, 1 failure during a flight (no vehicle, link lost, a step the vehicle refused),
2 usage or input error (bad arguments, mission file, refused parameter), 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import signal
import sys

from tiltsitl.base.exitcodes import EXIT_INTERRUPTED
from tiltsitl.cli import command_parser, dispatch

__all__ = ["main"]

# Each module has add_parser(subparsers) that registers its subcommand and sets ``func(args) -> int``
# (gcs.fleet registers fly: gcs.fly's parser with the options for several vehicles).
COMMAND_MODULES = ("gcs.fleet", "gcs.report", "gcs.replay", "gcs.plan")


def build_parser() -> argparse.ArgumentParser:
    return command_parser("tilt-gcs",
                          "Ground station of tiltsitl: fly mission files over MAVLink, judge and replay logs.",
                          COMMAND_MODULES)


def main(argv: list[str] | None = None) -> int:
    previous = _install(INTERRUPTS)
    try:
        return dispatch(build_parser(), argv)
    except KeyboardInterrupt:   # while the commands' modules load (once a command runs, dispatch answers it)
        print("\ntilt-gcs: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        _install(previous)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


# Ctrl-C (SIGINT) and SIGTERM end a flight alike: KeyboardInterrupt, so the vehicle lands, the log is closed and
# the exit code is 130. SIGINT's handler is installed here and not left to the interpreter: a process started as
# a background job of a non-interactive shell (a script's `&`, a CI runner, `make test` started so) inherits
# SIGINT ignored, Python then installs none, and a SIGINT sent to the flight did nothing (it flew on to the end
# and exited 0). ``tiltsitl serve`` installs its own handlers as well (tiltsitl/sitl/lifecycle.py).
INTERRUPTS = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: _interrupt}


def _install(handlers: dict) -> dict:
    """Install ``handlers`` (signal -> handler) where possible (only the main thread can); returns the
    previous handlers of those installed."""
    previous = {}
    for signum, handler in handlers.items():
        try:
            old = signal.signal(signum, handler)
        except ValueError:  # not the main thread: leave it
            continue
        if old is not None:   # (None: a handler not set from Python, which cannot be put back)
            previous[signum] = old
    return previous


if __name__ == "__main__":
    sys.exit(main())
