"""``tilt-gcs`` command line: one subcommand per module, each module registering its own parser.

Exit codes: 0 ok, 1 failure during a flight (no vehicle, link lost, a step the vehicle refused),
2 usage or input error (bad arguments, mission file, refused parameter), 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

EXIT_OK, EXIT_FLIGHT, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130

# Each module has add_parser(subparsers) that registers its subcommand and sets ``func(args) -> int``.
COMMAND_MODULES = ("gcs.fly", "gcs.report", "gcs.replay")


def build_parser() -> argparse.ArgumentParser:
    from tiltsitl import __version__

    parser = argparse.ArgumentParser(prog="tilt-gcs",
                     description="Ground station of tiltsitl: fly mission files over MAVLink, judge and replay logs.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    previous = _on_sigterm(_interrupt)  # SIGTERM ends a flight as Ctrl-C does (land, close the log)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("\ntilt-gcs: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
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
