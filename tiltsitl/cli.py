"""``tiltsitl`` command line: one subcommand per module, each module registering its own parser."""

from __future__ import annotations

import argparse
import importlib
import sys

# Each module has add_parser(subparsers) that registers its subcommand and sets ``func(args) -> int``.
COMMAND_MODULES = ("tiltsitl.runner", "tiltsitl.sitl.server", "tiltsitl.sweep", "tiltsitl.sitl.signing")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="tiltsitl",
        description="Simulator of an omnidirectional quadrotor with tiltable rotors, flown by the paper's ESO-PD controller.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise
            continue
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
