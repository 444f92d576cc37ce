"""``tilt-gcs`` command line: one subcommand per module, each module registering its own parser.

Exit codes: 0 ok, 1 failure during a flight (no vehicle, link lost, a step the vehicle refused),
2 usage or input error (bad arguments, mission file, refused parameter), 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import signal
import sys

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
    previous = _on_sigterm(_interrupt)  # SIGTERM ends a flight as Ctrl-C does (land, close the log)
    try:
        return dispatch(build_parser(), argv)
    finally:
        if previous is not None:
            _on_sigterm(previous)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _on_sigterm(handler):
    """Install ``handler`` for SIGTERM (only the main thread can); returns the previous one."""
    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave it
        return None


if __name__ == "__main__":
    sys.exit(main())
