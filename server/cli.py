"""The ``curiosom`` command. Each subcommand lives in its own module with ``register(sub)``.

A module's ``register`` adds one or more parsers to the subparsers object and sets
``func=callable(args) -> int`` on each. Bad input exits with status 2 and one clear line.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

# Modules that contribute subcommands, in the order they appear in --help.
COMMAND_MODULES = [
    "server.run",  # curiosom run
    "lab.train",  # curiosom train
    "lab.evaluate",  # curiosom evaluate
    "lab.unit",  # curiosom maze, curiosom manifold
    "lab.bench",  # curiosom bench brain|sim|experiment
    "lab.experiment",  # curiosom experiment, curiosom report
    "lab.reach",  # curiosom reach
    "hardware.calibrate",  # curiosom calibrate
]


class CliError(Exception):
    """Bad input on the command line: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="curiosom",
        description="Curiosity-based self-organisation of a humanoid robot (Loviken 2015).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # that command is not built yet
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    # websockets logs every handshake header at DEBUG, the 3D view's control secret among them
    # (server/view_bridge.py): never in the journal, even with -v.
    logging.getLogger("websockets").setLevel(max(logging.INFO, logging.getLogger("websockets").level))
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"curiosom: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    # Run the imported module, not this __main__ copy: subcommands raise server.cli.CliError,
    # which a second copy of the class here would not catch.
    from server.cli import main as _main

    sys.exit(_main())
