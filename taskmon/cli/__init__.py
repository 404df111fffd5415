"""The ``taskmon`` command line.

Each sub-command lives in its own module of this package and exposes
``add_parser(subparsers)`` and ``run(args) -> int``. Errors a user can cause
are :class:`~taskmon.errors.TaskmonError`: they are printed as clear
messages and the command exits 1, never with a traceback.

Diagnostics go through :mod:`logging` (loggers under ``taskmon``) to
stderr: notes as ``note: ...``, warnings as ``warning: ...``. The global
flags, given before the sub-command (``taskmon -q fit ...``), set the
level: ``-q/--quiet`` shows warnings only (and no progress bars),
``-v/--verbose`` adds ``debug: ...`` lines. Results stay on stdout. Output
into a closed pipe (``taskmon schema | head -1``) ends quietly.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
from collections.abc import Iterator, Sequence
from typing import TextIO

from taskmon.errors import TaskmonError
from taskmon.version import __version__

#: Sub-command modules, in the order ``taskmon --help`` lists them.
COMMANDS = (
    "demo",
    "simulate",
    "fit",
    "monitor",
    "eval",
    "report",
    "init",
    "validate",
    "schema",
    "info",
    "import_bag",
    "replay",
    "live",
    "plugins",
    "cache",
)


#: Exit status after stdout was closed by its reader (128 + SIGPIPE, what a shell tool killed by it gives).
BROKEN_PIPE_EXIT = 141

_PREFIX = {logging.DEBUG: "debug", logging.INFO: "note", logging.WARNING: "warning", logging.ERROR: "error",
           logging.CRITICAL: "error"}


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is when a record comes (tests and callers may swap it)."""

    @property  # type: ignore[override]
    def stream(self) -> TextIO:
        return sys.stderr

    @stream.setter
    def stream(self, value: TextIO) -> None:
        pass


class _PrefixFormatter(logging.Formatter):
    """``note: <message>`` for INFO, ``warning: <message>`` for WARNING, ``debug: <logger>: <message>``."""

    def format(self, record: logging.LogRecord) -> str:
        prefix = _PREFIX.get(record.levelno, record.levelname.lower())
        message = record.getMessage()
        if record.levelno <= logging.DEBUG:
            message = f"{record.name}: {message}"
        return f"{prefix}: {message}"


@contextlib.contextmanager
def cli_logging(verbosity: int = 0) -> Iterator[logging.Logger]:
    """Send the ``taskmon`` loggers to stderr while a command runs: -1 warnings only, 0 notes and warnings,
    1 debug too. The logger's level, handlers and propagation are put back afterwards."""
    logger = logging.getLogger("taskmon")
    saved = (logger.level, logger.propagate)
    handler = _StderrHandler()
    handler.setFormatter(_PrefixFormatter())
    level = logging.WARNING if verbosity < 0 else logging.INFO if verbosity == 0 else logging.DEBUG
    handler.setLevel(level)
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False  # the command line owns stderr; no second copy through the root logger
    try:
        yield logger
    finally:
        logger.removeHandler(handler)
        logger.setLevel(saved[0])
        logger.propagate = saved[1]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="taskmon",
        description="Watch a robot execute a task; detect, explain and localise failures.",
        epilog="-v / -q go before the command: taskmon -q fit ...",
    )
    parser.add_argument("--version", action="version", version=f"taskmon {__version__}")
    loudness = parser.add_mutually_exclusive_group()
    loudness.add_argument("-v", "--verbose", action="store_const", const=1, default=0, dest="verbosity",
                          help="also print debug messages on stderr")
    loudness.add_argument("-q", "--quiet", action="store_const", const=-1, dest="verbosity",
                          help="print only warnings and errors on stderr (no notes, no progress bars)")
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
    if args.verbosity < 0 and hasattr(args, "quiet"):
        args.quiet = True  # the sub-command's own --quiet: no progress bars
    try:
        with cli_logging(args.verbosity):
            code = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except BrokenPipeError:
        _silence_stdout()
        return BROKEN_PIPE_EXIT
    except TaskmonError as exc:
        print(f"taskmon {args.command}: error:", file=sys.stderr)
        for line in str(exc).splitlines() or ["(no details)"]:
            print(f"  {line}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _silence_stdout() -> None:
    """After the reader of stdout went away: point stdout at devnull so the exit flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # stdout without a file descriptor (a test's capture)
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
