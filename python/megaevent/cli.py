"""``megaevent`` command line: one subcommand per module in ``megaevent.commands``."""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import List, Optional

# Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``;
# modules are imported lazily so ``megaevent demo`` never imports torch or Ray.
COMMANDS = {
    "convert": "megaevent.commands.convert",
    "demo": "megaevent.commands.demo",
    "eval": "megaevent.commands.eval",
    "export": "megaevent.commands.export",
    "frames": "megaevent.commands.frames",
    "latency": "megaevent.commands.latency",
    "train": "megaevent.commands.train",
}


def _version() -> str:
    from . import __version__

    return __version__


def main(argv: Optional[List[str]] = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="megaevent", description="Event-camera visual place recognition (MegaEvent).")
    parser.add_argument("--version", action="version", version=f"megaevent {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = argv[0] if argv and argv[0] in COMMANDS else None
    for name, module in COMMANDS.items():
        if chosen is None or name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(sub.add_parser(name, help=mod.HELP, description=mod.HELP))
        else:
            sub.add_parser(name, help="")
    args, extra = parser.parse_known_args(argv)
    # argparse matches positionals in one run, so `eval DATA --dataset X OUT` leaves OUT over;
    # a command that declares TAIL_POSITIONALS takes such leftovers into that list.
    tail = getattr(importlib.import_module(COMMANDS[args.command]), "TAIL_POSITIONALS", None) if args.command else None
    if extra and tail and not any(e.startswith("-") for e in extra):
        getattr(args, tail).extend(extra)
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(COMMANDS[args.command]).run(args) or 0)
    except KeyboardInterrupt:
        print("megaevent: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
