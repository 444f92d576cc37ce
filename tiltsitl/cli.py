"""``tiltsitl`` command line: one subcommand per module, each module registering its own parser.

``command_parser`` and ``dispatch`` serve ``tilt-gcs`` (gcs/cli.py) as well. Exit codes: ``base.exitcodes``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tiltsitl import __version__
from tiltsitl.base.exitcodes import EXIT_INTERRUPTED, EXIT_USAGE

# Each module has add_parser(subparsers) that registers its subcommand and sets ``func(args) -> int``.
COMMAND_MODULES = ("tiltsitl.runner", "tiltsitl.sitl.cli", "tiltsitl.sweep.cli", "tiltsitl.mavlink.cli")


def command_parser(prog: str, description: str, modules: tuple[str, ...]) -> argparse.ArgumentParser:
    """A parser with --version and one subcommand from each of ``modules``."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in modules:
        importlib.import_module(name).add_parser(sub)
    return parser


def dispatch(parser: argparse.ArgumentParser, argv: list[str] | None) -> int:
    """Parse ``argv`` and run the chosen subcommand; help and exit 2 without one, 130 on Ctrl-C."""
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"\n{parser.prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def build_parser() -> argparse.ArgumentParser:
    return command_parser(
        "tiltsitl",
        "Simulator of an omnidirectional quadrotor with tiltable rotors, flown by the paper's ESO-PD controller.",
        COMMAND_MODULES)


def main(argv: list[str] | None = None) -> int:
    return dispatch(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
