"""The ``taskmon`` command line.

Each sub-command lives in its own module of this package and exposes
``add_parser(subparsers)`` and ``run(args) -> int``. Errors a user can cause
are :class:`~taskmon.errors.TaskmonError`: they are printed as clear
messages and the command exits 1, never with a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from taskmon.errors import TaskmonError
from taskmon.version import __version__

#: Sub-command modules, in the order ``taskmon --help`` lists them.
COMMANDS = (
    "demo",
    "simulate",
    "fit",
    "monitor",
    "eval",
    "validate",
    "schema",
    "info",
    "import_bag",
    "plugins",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="taskmon",
        description="Watch a robot execute a task; detect, explain and localise failures.",
    )
    parser.add_argument("--version", action="version", version=f"taskmon {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"taskmon.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"taskmon.cli.{name}":
                continue  # a command not built yet
            raise
        command = module.add_parser(sub)
        command.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except TaskmonError as exc:
        print(f"taskmon {args.command}: error:", file=sys.stderr)
        for line in str(exc).splitlines() or ["(no details)"]:
            print(f"  {line}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
