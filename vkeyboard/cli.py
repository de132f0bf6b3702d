"""The `vkeyboard` command line: argparse subcommands, one module each.

Errors that are the user's to fix (`UserError`, `ValueError` from a public
boundary, a missing file) become one line on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from .errors import UserError

# Subcommand modules under vkeyboard.commands, in the order `--help` lists them.
COMMANDS = [
    "demo",
    "render",
    "fit",
    "eval",
    "run",
    "check",
    "control",
    "layout",
    "devices",
    "record",
    "simulate",
    "preview",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vkeyboard",
        description="A depth camera as a keyboard: fit a 3D hand model to depth, detect key presses, type.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-v INFO, -vv DEBUG; DEBUG logs typed keys)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"vkeyboard.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING
    if args.verbose == 1:
        level = logging.INFO
    elif args.verbose >= 2:
        level = logging.DEBUG
    logging.basicConfig(level=level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (UserError, ValueError, FileNotFoundError, PermissionError) as exc:
        print(f"vkeyboard {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
